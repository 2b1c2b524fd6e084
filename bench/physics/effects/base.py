"""What every effect is made of: its parameters, its forms, and the quantities several effects share.

``Param``, ``Form`` and ``Effect`` are the vocabulary's types (the package docstring says what each
field means to the diagnosis); ``k_nominal`` and ``geom`` are the paper model's scale factor at a
point and the geometric search grids that effects of different kinds use alike.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from bench.physics.model import scale_factor

if TYPE_CHECKING:
    from bench.diagnosis.data import BlockContext
    from bench.physics.model import GyroContext, GyroParams

T_REF_C = 25.0
HOUR_S = 3600.0


@dataclass(frozen=True)
class Param:
    """One parameter of an effect, with its unit and default."""

    name: str
    unit: str
    default: float
    linear: bool = True  # linear amplitude (fitted by least squares) or shape (searched, then refined)
    nonnegative: bool = False  # a linear amplitude its physics keeps ≥ 0 (an output stage compresses, never expands)


@dataclass(frozen=True)
class Form:
    """One shape of an effect: its amplitudes, its shape parameters and their search grid."""

    name: str
    amplitudes: tuple[str, ...]
    shapes: tuple[str, ...] = ()
    grid: Callable[[BlockContext], list[dict[str, float]]] | None = None
    subsets: bool = True  # try every non-empty subset of the amplitudes
    fixed: dict[str, float] = field(default_factory=dict)  # shape values this form holds fixed
    extends: str | None = None  # search the new shapes from the best of this (simpler) form
    refine: str = "log"  # "log": continuous refinement in log shape; "first": of the first shape only; "none";
    # or "steps" (the time of a change, scanned)


@dataclass(frozen=True)
class Effect:
    """One effect of the vocabulary: its physics, its parameters, its forms and how to fit and report it."""

    name: str
    physics: str
    params: tuple[Param, ...]
    apply: Callable[[np.ndarray, GyroContext, dict, GyroParams], np.ndarray]
    columns: Callable[[BlockContext, dict, GyroParams], dict[str, np.ndarray]] | None = None
    variable: str = ""
    forms: tuple[Form, ...] = ()
    report: Callable[[np.ndarray, np.ndarray, tuple[str, ...]], dict[str, tuple[float, float | None]]] | None = None
    on_output: bool = False  # acts on the whole predicted output (an output stage): its columns are computed
    # about the prediction of the rest of the model (``BlockContext.prediction_mv``), not the baseline alone

    def defaults(self) -> dict[str, float]:
        return {p.name: p.default for p in self.params}

    def nonnegative(self, name: str) -> bool:
        return any(p.name == name and p.nonnegative for p in self.params)

    def unit(self, name: str) -> str:
        return next((p.unit for p in self.params if p.name == name), "1")

    def form(self, name: str) -> Form:
        return next(f for f in self.forms if f.name == name)

    @property
    def richest(self) -> Form:
        """The most flexible form (forms are listed from the simplest to the richest): a later finding
        must survive this effect refitted in it."""
        return self.forms[-1]


def k_nominal(gyro: GyroParams, ctx) -> np.ndarray:
    """The paper model's scale factor at each point of ``ctx`` (its rate and temperature)."""
    return scale_factor(gyro.d, ctx.omega_dps, ctx.temp_c)


def geom(lo: float, hi: float, n: int) -> list[float]:
    """``n`` search-grid values spaced geometrically from ``lo`` to ``hi``."""
    return [float(v) for v in np.geomspace(lo, hi, n)]


def single_form(*amps: str) -> tuple[Form, ...]:
    """The forms of an effect with one unnamed form: these amplitudes, no shape."""
    return (Form("", amps),)
