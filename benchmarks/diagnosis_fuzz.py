"""Randomised proof of the mismatch diagnosis: recordings drawn at random, strictly scored.

Each recording (a "case") is drawn from its seed alone (the same seed gives the same case): 0–3
effects, each taken either from the high-fidelity plant (`bench/physics/plant/`, ``gyro.plant``) or from
the effect library's simulator forms (`bench/physics/effects/`, ``gyro.effects``), with a random form
(time constants, number of exponentials, knee, phase, signs, optional scale-factor parts…) inside
each parameter's documented range (docs/effects.md), and a random magnitude drawn log-uniformly over
the detectable range (lower and upper bound per effect, justified at ``SOURCES``). Then each
effect alone must leave, after the paper model, an RMS of at least ``FLOOR`` × the 10-s block
noise (with the case's correlated bias noise counted in the noise; else its magnitude is raised),
and the recording must keep the paper model's R² above 0.9999 (else every magnitude is scaled
down; if that puts an effect under the floor, the case is drawn again, deterministically). The
plant is on in every recording (nulls: its thermal network only), library effects apply on top of
it. Designs: three procedures (the paper's, the separating
one, and `procedures/paper-2014-short.yaml`: a shortened paper campaign with a quarter of the
data and the temperature still moving in-sweep), 10 or 25 Hz, DUTs of 8, 24 or 40 mV/(°/s).

A recording whose settled samples reach the ADC's span (0 or 5000 mV: an expanding scale factor on a
40 mV/(°/s) DUT at 60 °/s) is clipped by the bench itself: its truth holds ``saturation`` too.

Scoring is the matrix's (`benchmarks/diagnosis_matrix.py`, ``score``): right when the named set
equals the truth, or a reported confounded set holds the truth and nothing outside it is named;
a null is right only with no finding. The truth of a plant part is ``bench.physics.plant.truth_of``, that
of a library effect its own name; two effects with the same truth are never drawn together.
Goals (printed, not asserted): ≥ 95 % right overall, ≥ 90 % in every cell (number of effects ×
procedure), ≤ 1 % of the nulls with a finding.

Usage: python benchmarks/diagnosis_fuzz.py [--n N] [--workers N] [--only-seed S ...] [--json OUT]
                                           [--from-json OUT] [--write-readme]
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing import Pool
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # the cases run in parallel processes: one BLAS thread each (set before numpy)

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
if "diagnosis_matrix" in sys.modules:
    matrix = sys.modules["diagnosis_matrix"]
else:
    _spec = importlib.util.spec_from_file_location("diagnosis_matrix", ROOT / "benchmarks" / "diagnosis_matrix.py")
    matrix = importlib.util.module_from_spec(_spec)
    sys.modules["diagnosis_matrix"] = matrix
    _spec.loader.exec_module(matrix)

from bench.physics.plant import PARTS, truth_of  # noqa: E402

PAPER, SEPARATING, SHORT = matrix.PAPER, matrix.SEPARATING, "paper-2014-short"
PROCEDURES = (PAPER, SEPARATING, SHORT)
SCALE_FACTORS = (8.0, 24.0, 40.0)
MAX_EFFECTS = 3
# Seeds: every seed written in the tree's tests and benchmarks is below 10 000 (grep -rn seed: the
# matrix uses 101…~400 and 1000…1039, diagnosis_power 21…23 and 2000…, tests 0…~7919). The fuzz
# uses 19 000 000 + i (issue 19), far from all of them; ``check_seeds`` asserts it for the matrix.
SEED0 = 19_000_000
DEFAULT_N = 300
NOISE_MV = 2.0  # the sim's white noise (its default), σ of one sample
# An effect must leave at least FLOOR × the 10-s block noise (σ/√(10·rate)) in RMS after the paper
# model, over the recording (``matrix.unabsorbed_size``). The diagnosis asks a held-out gain of 2 %
# of the noise floor per block, i.e. an out-of-sample RMS ≥ 1/7 of the block noise (docs/effects.md,
# "Materiality"): at half the block noise an effect is 3.5× that, so it stays material after the
# baseline and the other findings absorb part of it and after the held-out split, and any method
# with the same data could see it. (The matrix's smallest found effects sit at 0.24–0.4 × the
# block noise: the floor is not at the edge of what the diagnosis finds today.)
# When the case also holds correlated bias noise (NOISE_SOURCES), that noise is part of what a
# deterministic effect must stand out from: its floor is FLOOR × √(block noise² + the noise
# sources' own unabsorbed RMS²). (A bias random walk wanders between the stages as much as a slow
# effect moves there; on one campaign no method tells a small temperature law from its realisation.)
FLOOR = 0.5
NOISE_SOURCES = frozenset({"plant:flicker", "plant:random_walk", "library:bias_instability"})
R2_FLOOR = matrix.R2_FLOOR
# on the samples with the raw temperature (agrees with the diagnosis JSON's baseline.r2 to ~1e-9): a small margin
R2_TARGET = 0.99991
MAX_ATTEMPTS = 8  # draws of a case's forms and magnitudes (from attempt 3 on its effects are chosen again too)
GOAL_RIGHT, GOAL_CELL, GOAL_NULL_FP = 0.95, 0.90, 0.01
README_START = "<!-- diagnosis-fuzz:start -->"
README_END = "<!-- diagnosis-fuzz:end -->"


@dataclass(frozen=True)
class FuzzCase(matrix.Case):
    """A matrix case with library effects (``gyro.effects``) on top of the plant parts."""

    effects: dict = field(default_factory=dict)
    clipped: bool = False  # settled samples reach the ADC's span: the bench itself clips the output

    @property
    def truth(self) -> frozenset[str]:
        """The drawn effects' names, and saturation when the recording is clipped by the ADC (an expanding
        scale factor can drive a 40 mV/(°/s) DUT past its 0…5000 mV span at 60 °/s: that clip is in the data)."""
        return (
            truth_of(list(self.parts))
            | frozenset(self.effects)
            | (frozenset({"saturation"}) if self.clipped else frozenset())
        )

    def sim_config(self) -> dict:
        cfg = super().sim_config()
        if self.effects:
            cfg["gyro"]["effects"] = {k: dict(v) for k, v in self.effects.items()}
        return cfg


@dataclass(frozen=True)
class Design:
    """What a draw may depend on: the procedure, rate, DUT, and the null recording's extent."""

    procedure: str
    rate_hz: int
    sf: float
    # the largest |V − V0| of a settled sample at the procedure's largest rate (48 or 60 °/s), on the null
    # (V0 = 2500 mV; white noise included)
    fs_mv: float
    campaign_h: float  # campaign length


@dataclass(frozen=True)
class Source:
    """One effect that can be drawn: plant part or library effect, its magnitude range and its forms.

    ``shape(rng, design)`` draws the form (everything but the magnitude); ``build(s, shape, design)``
    gives the parameters for magnitude ``s`` (in the source's own unit, see SOURCES), which the
    unabsorbed RMS grows with about as ``s ** power``; ``cap`` bounds ``s`` (a parameter's range).
    """

    name: str
    kind: str  # "plant" or "library"
    lo: float
    hi: float
    shape: Callable[[np.random.Generator, Design], dict]
    build: Callable[[float, dict, Design], dict]
    cap: float = math.inf
    power: float = 1.0

    @property
    def key(self) -> str:
        return f"{self.kind}:{self.name}"

    @property
    def truth(self) -> frozenset[str]:
        return truth_of([self.name]) if self.kind == "plant" else frozenset({self.name})


def _logu(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _sign(rng: np.random.Generator) -> float:
    return 1.0 if rng.random() < 0.5 else -1.0


def _maybe(rng: np.random.Generator, p: float) -> bool:
    return bool(rng.random() < p)


def _sf_ratio(rng: np.random.Generator) -> float:
    """A scale-factor part tied to a bias part, in ppm per mV of the bias part (a third of the draws)."""
    return _sign(rng) * _logu(rng, 20.0, 200.0) if _maybe(rng, 1 / 3) else 0.0


def _tanh_deficit_span(x: float, deficit: float) -> float:
    """The span S with x − S·tanh(x/S) = deficit (the plant's soft compression ``deficit`` mV short at x mV past
    the knee)."""
    from scipy.optimize import brentq

    deficit = min(deficit, 0.9 * x)
    return float(brentq(lambda s: x - s * math.tanh(x / s) - deficit, x * 1e-3, 1e9))


def _output_stage(s: float, sh: dict, d: Design) -> dict:
    knee = sh["knee_frac"] * d.fs_mv
    span = _tanh_deficit_span(d.fs_mv - knee, s)
    return {"knee_mv": knee, "soft_limit_mv": min(knee + span, 5000.0)}


def _saturation(s: float, sh: dict, d: Design) -> dict:
    x = d.fs_mv
    if sh["form"] == "hard":
        return {"rail_mv": max(x - s, 1.0), "sharpness": 100.0}
    if sh["form"] == "soft":
        p = sh["sharpness"]
        frac = min(s / x, 0.5)
        return {"rail_mv": x / ((1.0 - frac) ** (-p) - 1.0) ** (1.0 / p), "sharpness": p}
    knee = sh["knee_frac"] * x
    e = (x - knee) / 100.0
    f = sh["quadratic_share"]
    return {"knee_mv": knee, "knee_quadratic_mv": s * f / e**2, "knee_cubic_mv": s * (1 - f) / e**3}


def _warmup_library(s: float, sh: dict, d: Design) -> dict:
    out = {}
    for i, (w, tau) in enumerate(zip(sh["weights"], sh["taus"], strict=True)):
        suffix = "" if i == 0 else str(i + 1)
        out[f"amplitude{suffix}_mv"] = s * w
        out[f"tau{suffix}_s"] = tau
    return out


def _warmup_library_shape(rng: np.random.Generator, d: Design) -> dict:
    n = int(rng.integers(1, 4))
    taus = [_logu(rng, 20.0, 300.0)]
    for _ in range(n - 1):
        taus.append(min(taus[-1] * _logu(rng, 3.0, 12.0), 5000.0))  # the library's grid ends at 5000 s
    weights = rng.dirichlet(np.ones(n))
    common = _sign(rng)
    signs = [common] * n if _maybe(rng, 0.75) else [_sign(rng) for _ in range(n)]
    return {"taus": taus, "weights": [float(w * g) for w, g in zip(weights, signs, strict=True)]}


def _poly_shape(rng: np.random.Generator, names: tuple[str, ...]) -> dict:
    """Which of a polynomial effect's terms are on (one, the other or both) and their signed weights."""
    pick = int(rng.integers(0, 3))
    on = [pick in (0, 2), pick in (1, 2)]
    w = rng.uniform(0.3, 1.0, 2) * np.array([_sign(rng), _sign(rng)])
    return {n: float(wi) if o else 0.0 for n, wi, o in zip(names, w, on, strict=True)}


# Magnitude ranges. Each lower bound is about the detection limit: below the matrix magnitude
# where that leaves less than FLOOR × the block noise (matrix README: 0.05–0.2 mV at 24 mV/(°/s)),
# so the floor check, not the bound, decides what is too small; each upper bound is where a
# 24 mV/(°/s) DUT on the paper procedure nears R² = 0.9999 (about 5 mV of unabsorbed RMS), so the
# R² check, not the bound, decides what is too large on an 8 mV/(°/s) DUT. Draws are log-uniform
# between them. Shapes stay inside docs/effects.md's ranges and physically sensible (comments).
SOURCES: dict[str, Source] = {
    s.key: s
    for s in [
        # --- the plant (gyro.plant) -------------------------------------------------------------
        # s = τ (s): the lag's error grows with τ; matrix 900 s; up to 6000 s (slower never settles in a soak)
        Source(
            "sense_lag",
            "plant",
            600.0,
            6000.0,
            lambda r, d: {"capacity_ratio": _logu(r, 0.05, 0.5)},
            lambda s, sh, d: {"tau_s": s, **sh},
            cap=20000.0,
        ),
        # s = |A| (mV) at 25 °C; Eₐ 0.1…0.5 eV (leakage; above, the exponential is no longer ≈ quadratic in T)
        Source(
            "bias_arrhenius",
            "plant",
            0.2,
            5.0,
            lambda r, d: {"sign": _sign(r), "activation_ev": r.uniform(0.1, 0.5)},
            lambda s, sh, d: {"amplitude_mv": sh["sign"] * s, "activation_ev": sh["activation_ev"]},
            cap=500.0,
        ),
        # s = |c/Δf| (1/°C); the T³… rest grows as s³; Δf 50…2000 Hz; cap keeps Δf + c·ΔT well positive
        Source(
            "sf_mode_split",
            "plant",
            2.5e-3,
            8e-3,
            lambda r, d: {"split_hz": _logu(r, 50.0, 2000.0), "sign": _sign(r)},
            lambda s, sh, d: {"split_hz": sh["split_hz"], "split_tc_hz_per_c": sh["sign"] * s * sh["split_hz"]},
            cap=8e-3,
            power=3.0,
        ),
        # s = |A_e| + |A_d| (mV); electrical τ 15…120 s, drive τ 200…1500 s, a quarter of opposite signs
        Source(
            "warmup",
            "plant",
            2.0,
            30.0,
            lambda r, d: {
                "f": r.uniform(0.2, 0.8),
                "te": _logu(r, 15.0, 120.0),
                "td": _logu(r, 200.0, 1500.0),
                "sign": _sign(r),
                "opposite": _maybe(r, 0.25),
            },
            lambda s, sh, d: {
                "electrical_mv": sh["sign"] * s * sh["f"],
                "electrical_tau_s": sh["te"],
                "drive_mv": sh["sign"] * (-1 if sh["opposite"] else 1) * s * (1 - sh["f"]),
                "drive_tau_s": sh["td"],
            },
            cap=500.0,
        ),
        # s = the compression's deficit at the largest output (mV); knee at 55…90 % of it
        Source(
            "output_stage",
            "plant",
            1.0,
            20.0,
            lambda r, d: {"knee_frac": r.uniform(0.55, 0.9)},
            _output_stage,
            cap=200.0,
        ),
        # s = the Allan floor σ (mV); corners τ_min 0.2…10 s, τ_max 300…10⁵ × τ_min
        Source(
            "flicker",
            "plant",
            0.08,
            1.0,
            lambda r, d: (lambda t: {"tau_min_s": t, "tau_max_s": min(t * _logu(r, 300.0, 1e5), 1e7)})(
                _logu(r, 0.2, 10.0)
            ),
            lambda s, sh, d: {"sigma_mv": s, **sh},
            cap=100.0,
        ),
        # s = K (mV/√h)
        Source("random_walk", "plant", 0.05, 1.0, lambda r, d: {}, lambda s, sh, d: {"mv_per_sqrt_h": s}, cap=1000.0),
        # s = |B| (mV per e-fold); τ 0.5…55 h; a third with a scale-factor part
        Source(
            "aging",
            "plant",
            0.2,
            4.0,
            lambda r, d: {"sign": _sign(r), "tau_s": _logu(r, 1800.0, 2e5), "ppm": _sf_ratio(r)},
            lambda s, sh, d: {"bias_mv": sh["sign"] * s, "tau_s": sh["tau_s"], "sf_ppm": s * sh["ppm"]},
            cap=500.0,
        ),
        # s = |a|; transition 0.3…10 °/s
        Source(
            "sf_asymmetry",
            "plant",
            2e-3,
            2e-2,
            lambda r, d: {"sign": _sign(r), "transition_dps": _logu(r, 0.3, 10.0)},
            lambda s, sh, d: {"asymmetry": sh["sign"] * s, "transition_dps": sh["transition_dps"]},
            cap=0.2,
        ),
        # s = (48 °/s / Ω_g)⁴, the Ω⁵ rest at the calibrated full scale; Ω_g ≥ 1.5 × the largest rate
        Source(
            "pickoff_gap",
            "plant",
            8e-4,
            2e-2,
            lambda r, d: {},
            lambda s, sh, d: {"gap_rate_dps": 48.0 * s**-0.25},
            cap=(48.0 / 90.0) ** 4,
        ),
        # s = |B| (mV); play width 0.5…8 °C; a third with a scale-factor part
        Source(
            "hysteresis",
            "plant",
            0.2,
            4.0,
            lambda r, d: {"sign": _sign(r), "width_c": _logu(r, 0.5, 8.0), "ppm": _sf_ratio(r)},
            lambda s, sh, d: {"bias_mv": sh["sign"] * s, "width_c": sh["width_c"], "sf_ppm": s * sh["ppm"]},
            cap=500.0,
        ),
        # s = |c| (mV/°C of die − package)
        Source(
            "gradient_stress",
            "plant",
            1.5,
            40.0,
            lambda r, d: {"sign": _sign(r)},
            lambda s, sh, d: {"mv_per_c": sh["sign"] * s},
            cap=1e4,
        ),
        # s = |A₁| (mV); any phase; half with a twice-per-rev term of 0.2…1 × A₁
        Source(
            "table_wobble",
            "plant",
            0.2,
            4.0,
            lambda r, d: {
                "sign": _sign(r),
                "phase_deg": r.uniform(-180, 180),
                "twice": _sign(r) * r.uniform(0.2, 1.0) if _maybe(r, 0.5) else 0.0,
            },
            lambda s, sh, d: {"once_mv": sh["sign"] * s, "twice_mv": s * sh["twice"], "phase_deg": sh["phase_deg"]},
            cap=500.0,
        ),
        # s = |B| (mV); at 10…90 % of the campaign; a third with a scale-factor step
        Source(
            "mount_slip",
            "plant",
            0.2,
            4.0,
            lambda r, d: {"sign": _sign(r), "at": r.uniform(0.1, 0.9), "ppm": _sf_ratio(r)},
            lambda s, sh, d: {"at_h": sh["at"] * d.campaign_h, "bias_mv": sh["sign"] * s, "sf_ppm": s * sh["ppm"]},
            cap=500.0,
        ),
        # --- the library (gyro.effects); table_periodic is left out: its simulator form is a no-op
        # (the simulator's context has no table angle; the plant's table_wobble stands for it) -------
        # s = the bias at ΔT = 25 °C (mV); b2 always, b3 in a third (the cubic form)
        Source(
            "bias_temperature",
            "library",
            0.2,
            5.0,
            lambda r, d: {
                "w1": _sign(r) * r.uniform(0.3, 1.0),
                "w2": _sign(r) * r.uniform(0.0, 1.0),
                "w3": _sign(r) * r.uniform(0.3, 1.0) if _maybe(r, 1 / 3) else 0.0,
            },
            lambda s, sh, d: {
                "b1_mv_per_c": s * sh["w1"] / 25,
                "b2_mv_per_c2": s * sh["w2"] / 25**2,
                "b3_mv_per_c3": s * sh["w3"] / 25**3,
            },
            cap=1e4,
        ),
        # s = Σ|A_i| (mV); 1–3 exponentials, τ₁ 20…300 s, each next 3…12 × slower (≤ 5000 s)
        Source("warmup_transient", "library", 2.0, 30.0, _warmup_library_shape, _warmup_library, cap=1e4),
        # s = τ (s); a power-on offset δ of ±1.5 °C in half the draws
        Source(
            "thermal_lag",
            "library",
            120.0,
            2400.0,
            lambda r, d: {"initial_offset_c": r.uniform(-1.5, 1.5) if _maybe(r, 0.5) else 0.0},
            lambda s, sh, d: {"tau_s": s, **sh},
            cap=3600.0,
        ),
        # s = |c| (mV per °C/min)
        Source(
            "temperature_rate_bias",
            "library",
            1.0,
            20.0,
            lambda r, d: {"sign": _sign(r)},
            lambda s, sh, d: {"coeff_mv_per_c_per_min": sh["sign"] * s},
            cap=1e4,
        ),
        # s = |a|
        Source(
            "sf_asymmetry",
            "library",
            2e-3,
            2e-2,
            lambda r, d: {"sign": _sign(r)},
            lambda s, sh, d: {"asymmetry": sh["sign"] * s},
            cap=0.2,
        ),
        # s = the deficit at the largest output (mV); hard rail, soft (sharpness 2…16) or knee (55…85 %)
        Source(
            "saturation",
            "library",
            1.0,
            20.0,
            lambda r, d: {
                "form": ["hard", "soft", "soft", "knee"][int(r.integers(0, 4))],
                "sharpness": _logu(r, 2.0, 16.0),
                "knee_frac": r.uniform(0.55, 0.85),
                "quadratic_share": r.uniform(0.0, 1.0) if _maybe(r, 0.5) else 1.0,
            },
            _saturation,
            cap=200.0,
        ),
        # s = σ (mV) of a Gauss–Markov bias, τ 10…3000 s
        Source(
            "bias_instability",
            "library",
            0.15,
            1.5,
            lambda r, d: {"tau_s": _logu(r, 10.0, 3000.0)},
            lambda s, sh, d: {"sigma_mv": s, **sh},
            cap=100.0,
        ),
        # linear: s = drift over the campaign (mV), a third with an sf drift; settling: s = A (mV), τ 2…40 h,
        # a third with a linear part
        Source(
            "time_drift",
            "library",
            0.3,
            5.0,
            lambda r, d: {
                "settling": _maybe(r, 0.5),
                "sign": _sign(r),
                "tau_h": _logu(r, 2.0, 40.0),
                "lin": _sign(r) * r.uniform(0.2, 0.8) if _maybe(r, 1 / 3) else 0.0,
                "ppm": _sf_ratio(r),
            },
            lambda s, sh, d: (
                {
                    "settle_mv": sh["sign"] * s,
                    "settle_tau_h": sh["tau_h"],
                    "bias_mv_per_h": s * sh["lin"] / d.campaign_h,
                }
                if sh["settling"]
                else {"bias_mv_per_h": sh["sign"] * s / d.campaign_h, "sf_ppm_per_h": s * sh["ppm"] / d.campaign_h}
            ),
            cap=1e4,
        ),
        # s = |B| (mV); branch, or step size (scale 2…20 °C); a third with a scale-factor part
        Source(
            "thermal_hysteresis",
            "library",
            0.2,
            4.0,
            lambda r, d: {
                "sign": _sign(r),
                "step": _logu(r, 2.0, 20.0) if _maybe(r, 0.5) else 0.0,
                "ppm": _sf_ratio(r),
            },
            lambda s, sh, d: {"bias_mv": sh["sign"] * s, "sf_ppm": s * sh["ppm"], "step_scale_c": sh["step"]},
            cap=1e4,
        ),
        # s = the term at 48 °/s as a fraction of k·48 °/s; Ω⁴, Ω⁵ or both
        Source(
            "rate_high_order",
            "library",
            3e-4,
            8e-3,
            lambda r, d: _poly_shape(r, ("c3", "c4")),
            lambda s, sh, d: {"c3": s * sh["c3"] * d.sf / 48.0**3, "c4": s * sh["c4"] * d.sf / 48.0**4},
            cap=0.1,
        ),
        # s = the term at ΔT = 25 °C as a fraction of k·Ω; ΔT³, ΔT⁴ or both
        Source(
            "temperature_high_order",
            "library",
            3e-4,
            8e-3,
            lambda r, d: _poly_shape(r, ("e3", "e4")),
            lambda s, sh, d: {"e3": s * sh["e3"] * d.sf / 25.0**3, "e4": s * sh["e4"] * d.sf / 25.0**4},
            cap=0.1,
        ),
        # s = |B| (mV); at 10…90 % of the campaign; a third with a scale-factor step
        Source(
            "step_change",
            "library",
            0.2,
            4.0,
            lambda r, d: {"sign": _sign(r), "at": r.uniform(0.1, 0.9), "ppm": _sf_ratio(r)},
            lambda s, sh, d: {"bias_mv": sh["sign"] * s, "sf_ppm": s * sh["ppm"], "t_h": sh["at"] * d.campaign_h},
            cap=1e4,
        ),
    ]
}

assert {s.name for s in SOURCES.values() if s.kind == "plant"} == set(PARTS), "every plant part is a source"


# ---------------------------------------------------------------------------------------------
# The layout of a case (cheap, from the seed) and its draw (synthesises to check the magnitudes)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Layout:
    """The design and the effects of a case, before magnitudes: what the seed fixes without synthesis."""

    seed: int
    n_effects: int
    procedure: str
    rate_hz: int
    sf: float


def seeds(n: int) -> list[int]:
    """The fuzz's first ``n`` seeds."""
    return [SEED0 + i for i in range(n)]


def layout(seed: int) -> Layout:
    """Number of effects and procedure cycle with the seed (every cell of the table equally often);
    rate (25 Hz in a quarter) and scale factor are drawn."""
    i = seed - SEED0
    rng = np.random.default_rng([seed, 19, 0])
    rate = 25 if rng.random() < 0.25 else 10
    sf = SCALE_FACTORS[int(rng.integers(0, len(SCALE_FACTORS)))]
    return Layout(seed, i % (MAX_EFFECTS + 1), PROCEDURES[(i // (MAX_EFFECTS + 1)) % len(PROCEDURES)], rate, sf)


def choose_sources(rng: np.random.Generator, n: int) -> list[Source]:
    """``n`` sources, each from the plant or the library (even odds), no two with the same truth."""
    out: list[Source] = []
    taken: set[str] = set()
    for _ in range(n):
        kind = "plant" if rng.random() < 0.5 else "library"
        pool = [s for s in SOURCES.values() if s.kind == kind and not (s.truth & taken)]
        if not pool:
            pool = [s for s in SOURCES.values() if not (s.truth & taken)]
        src = pool[int(rng.integers(0, len(pool)))]
        out.append(src)
        taken |= src.truth
    return out


def block_noise_mv(rate_hz: int) -> float:
    """σ of one 10-s block mean of white noise."""
    return NOISE_MV / math.sqrt(10.0 * rate_hz)


def paper_r2(rec) -> float:
    """The paper model's R² on the settled samples (least squares, V0 + Σ d_ij·Ω^(i+1)·T^j)."""
    keep = np.asarray(rec["in_dwell"]) > 0.5
    v = np.asarray(rec["gyro_mv"], dtype=float)[keep]
    om = np.asarray(rec["rate_cmd_dps"], dtype=float)[keep]
    temp = np.asarray(rec["gyro_temp_c"], dtype=float)[keep]
    x = np.column_stack([np.ones(len(v))] + [om ** (i + 1) * temp**j for i in range(3) for j in range(3)])
    norms = np.linalg.norm(x, axis=0)
    norms[norms == 0] = 1.0
    coef, *_ = np.linalg.lstsq(x / norms, v, rcond=None)
    resid = v - (x / norms) @ coef
    return float(1.0 - np.sum(resid**2) / np.sum((v - v.mean()) ** 2))


def _gauss_markov_block_rms(sigma: float, tau: float, block_s: float = 10.0) -> float:
    """RMS of the 10-s block means of a Gauss–Markov process (σ, τ): its size, which no deterministic model absorbs."""
    x = block_s / tau
    return sigma * math.sqrt(2.0 / x**2 * (x - 1.0 + math.exp(-x)))


@dataclass
class Drawn:
    """One drawn effect: its source, form, magnitude and parameters, and its size alone."""

    source: Source
    shape: dict
    s: float
    size: tuple[float, float] = (0.0, 0.0)
    floor: float = 0.0  # the RMS it must leave alone (mV)

    def params(self, design: Design) -> dict:
        return {k: float(v) for k, v in self.source.build(self.s, self.shape, design).items()}


def fuzz_case(lay: Layout, design: Design, drawn: list[Drawn], name: str | None = None) -> FuzzCase:
    """The case that simulates ``drawn`` (plant parts and library effects) on ``lay``'s bench."""
    parts = {e.source.name: e.params(design) for e in drawn if e.source.kind == "plant"}
    effects = {e.source.name: e.params(design) for e in drawn if e.source.kind == "library"}
    return FuzzCase(name or f"fuzz {lay.seed}", lay.procedure, parts, lay.seed, lay.rate_hz, lay.sf, effects)


def _single_size(lay: Layout, design: Design, e: Drawn, null) -> tuple[float, float]:
    if e.source.key == "library:bias_instability":  # it draws from the white noise's generator: no difference to take
        rms = _gauss_markov_block_rms(e.s, e.shape["tau_s"])
        return rms, 3.0 * rms
    rec = matrix.recording(fuzz_case(lay, design, [e], f"fuzz {lay.seed} ({e.source.name} alone)"))
    return matrix.unabsorbed_size(rec, null, lay.rate_hz)


def _design(lay: Layout, null) -> Design:
    keep = np.asarray(null["in_dwell"]) > 0.5
    om = np.asarray(null["rate_cmd_dps"])[keep]
    v = np.asarray(null["gyro_mv"])[keep]
    fs = float(np.max(np.abs(om)))
    top = np.abs(np.abs(om) - fs) < 1e-6
    return Design(
        lay.procedure,
        lay.rate_hz,
        lay.sf,
        float(np.max(np.abs(v[top] - 2500.0))) if top.any() else fs * lay.sf,
        float(np.asarray(null["time_s"])[-1]) / 3600.0,
    )


@dataclass
class Made:
    """A drawn case, its recording and what the draw checked."""

    case: FuzzCase
    rec: object
    null: object
    drawn: list[Drawn]
    r2: float
    attempts: int
    synth_s: float


def make_case(seed: int) -> Made:
    """Draw the case of ``seed`` and synthesise it: every effect above the floor, R² above the target.

    Deterministic: attempt k draws forms and magnitudes from its own generator; from attempt 3 on
    the effects are chosen again as well (a source that cannot reach the floor on this design).
    """
    t0 = time.perf_counter()
    lay = layout(seed)
    null_case = FuzzCase(f"fuzz {seed} (null)", lay.procedure, {}, seed, lay.rate_hz, lay.sf)
    null = matrix.recording(null_case)
    design = _design(lay, null)
    floor = FLOOR * block_noise_mv(lay.rate_hz)
    if lay.n_effects == 0:
        return Made(
            FuzzCase(f"fuzz {seed}", lay.procedure, {}, seed, lay.rate_hz, lay.sf),
            null,
            null,
            [],
            paper_r2(null),
            1,
            time.perf_counter() - t0,
        )
    sources = choose_sources(np.random.default_rng([seed, 19, 1]), lay.n_effects)
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([seed, 19, 2, attempt])
        if attempt >= 3:
            sources = choose_sources(rng, lay.n_effects)
        drawn = [Drawn(src, src.shape(rng, design), _logu(rng, src.lo, src.hi)) for src in sources]
        if not _raise_to_floor(lay, design, drawn, null, floor):
            continue
        for _ in range(4):
            case = fuzz_case(lay, design, drawn)
            rec = matrix.recording(case)
            r2 = paper_r2(rec)
            if r2 > R2_TARGET:
                if adc_clipped(rec):
                    case = dataclasses.replace(case, clipped=True)
                return Made(case, rec, null, drawn, r2, attempt + 1, time.perf_counter() - t0)
            # scale every magnitude down so that the effects' residual variance fits under the target
            null_res = 1.0 - paper_r2(null)
            excess = (1.0 - r2) - null_res
            allowed = (1.0 - R2_TARGET) - null_res
            f = 0.9 * math.sqrt(max(allowed, 0.0) / excess) if excess > 0 else 0.5
            for e in drawn:
                e.s *= f ** (1.0 / e.source.power)
                e.size = _single_size(lay, design, e, null)
            if any(e.size[0] < e.floor for e in drawn):
                break  # the R² leaves no room for this draw on this design: draw again
    raise RuntimeError(f"seed {seed}: no draw within the floor and the R² target in {MAX_ATTEMPTS} attempts")


def adc_clipped(rec) -> bool:
    """Whether a settled sample of the recording sits at either end of the ADC's span."""
    from bench.physics.model import AdcSpec

    adc = AdcSpec()
    r = rec.for_dut(rec.duts()[0])
    v = r["gyro_mv"]
    settled = r["in_dwell"] > 0.5 if "in_dwell" in r.columns else np.ones(len(v), dtype=bool)
    v = v[settled]
    return bool(len(v) and (v.min() <= 0.5 * adc.lsb_mv or v.max() >= adc.full_scale_mv - 0.5 * adc.lsb_mv))


def _raise_to_floor(lay: Layout, design: Design, drawn: list[Drawn], null, floor: float) -> bool:
    """Raise each effect's magnitude until, alone, it leaves its floor after the paper model (False if it cannot).

    Noise sources first, against ``floor`` (the white block noise's); then the deterministic effects,
    against the floor of the white and the noise sources' RMS together.
    """
    noise = [e for e in drawn if e.source.key in NOISE_SOURCES]
    rest = [e for e in drawn if e.source.key not in NOISE_SOURCES]
    for group in (noise, rest):
        for e in group:
            e.floor = floor if e in noise else math.hypot(floor, FLOOR * math.hypot(*[n.size[0] for n in noise], 0.0))
            for _ in range(5):
                e.size = _single_size(lay, design, e, null)
                if e.size[0] >= e.floor:
                    break
                if e.s >= e.source.cap:
                    return False
                e.s = min(
                    e.s * (1.3 * e.floor / max(e.size[0], 1e-6 * e.floor)) ** (1.0 / e.source.power), e.source.cap
                )
            else:
                return False
    return True


# ---------------------------------------------------------------------------------------------
# Run, score, print
# ---------------------------------------------------------------------------------------------


def run_seed(seed: int) -> dict:
    """Draw, synthesise, diagnose and score one seed's case (an exception is a wrong case that says what it was)."""
    lay = layout(seed)
    base = {
        "seed": seed,
        "procedure": lay.procedure,
        "rate_hz": lay.rate_hz,
        "sf_mv_per_dps": lay.sf,
        "n_effects": lay.n_effects,
    }
    try:
        made = make_case(seed)
        row = matrix.diagnose_row(
            made.case, made.rec, matrix.unabsorbed_size(made.rec, made.null, lay.rate_hz), made.synth_s
        )
    except Exception as exc:
        return {
            **base,
            "name": f"fuzz {seed}",
            "truth": [],
            "named": [],
            "confounded": [],
            "effects": [],
            "right": False,
            "null": lay.n_effects == 0,
            "r2": float("nan"),
            "r2_check": float("nan"),
            "attempts": 0,
            "synth_s": 0.0,
            "diagnose_s": 0.0,
            "error": f"{type(exc).__name__}: {exc}",
        }
    design = _design(lay, made.null)
    row.update(base)
    row.update(
        {
            "effects": [
                {
                    "source": e.source.kind,
                    "name": e.source.name,
                    "truth": sorted(e.source.truth),
                    "magnitude": e.s,
                    "params": e.params(design),
                    "alone_rms_mv": e.size[0],
                    "alone_peak_mv": e.size[1],
                    "floor_mv": e.floor,
                }
                for e in made.drawn
            ],
            "r2_check": made.r2,
            "attempts": made.attempts,
            "floor_mv": FLOOR * block_noise_mv(lay.rate_hz),
        }
    )
    return row


def cells(rows: list[dict]) -> dict[tuple[int, str], tuple[int, int]]:
    """(number of effects, procedure) → (right, total)."""
    out: dict[tuple[int, str], tuple[int, int]] = {}
    for r in rows:
        k = (r["n_effects"], r["procedure"])
        right, total = out.get(k, (0, 0))
        out[k] = (right + bool(r["right"]), total + 1)
    return out


def _pct(right: int, total: int) -> str:
    return f"{right}/{total} ({100.0 * right / total:.0f} %)" if total else "–"


def table(rows: list[dict]) -> str:
    """Right/total per cell (number of effects × procedure), with totals, as markdown."""
    c = cells(rows)
    procs = [p for p in PROCEDURES if any(k[1] == p for k in c)]
    lines = ["| effects | " + " | ".join(procs) + " | all |", "|---" * (len(procs) + 2) + "|"]
    for n in range(MAX_EFFECTS + 1):
        got = [c.get((n, p), (0, 0)) for p in procs]
        lines.append(
            f"| {n} | "
            + " | ".join(_pct(*g) for g in got)
            + f" | {_pct(sum(g[0] for g in got), sum(g[1] for g in got))} |"
        )
    tot = [(sum(v[0] for k, v in c.items() if k[1] == p), sum(v[1] for k, v in c.items() if k[1] == p)) for p in procs]
    lines.append(
        "| all | " + " | ".join(_pct(*t) for t in tot) + f" | {_pct(sum(r['right'] for r in rows), len(rows))} |"
    )
    return "\n".join(lines)


def summary(rows: list[dict], wall_s: float) -> str:
    """The score against the goals (printed, not asserted)."""
    n = len(rows)
    right = sum(r["right"] for r in rows)
    nulls = [r for r in rows if r["null"]]
    null_fp = sum(bool(r["named"]) for r in nulls)
    worst = min((rt / t, k) for k, (rt, t) in cells(rows).items()) if rows else (1.0, None)
    r2_bad = sum(not r["r2"] > R2_FLOOR for r in rows)
    errors = sum(bool(r.get("error")) for r in rows)
    goals = [right >= GOAL_RIGHT * n, worst[0] >= GOAL_CELL, null_fp <= GOAL_NULL_FP * max(len(nulls), 1)]
    diag = sorted(r["diagnose_s"] for r in rows)
    worst_text = f"; worst cell {100 * worst[0]:.0f} % ({worst[1][0]} effects, {worst[1][1]})" if worst[1] else ""
    return (
        f"**Score: {right}/{n} right ({100 * right / max(n, 1):.1f} %)**{worst_text}; nulls with a finding "
        f"{null_fp}/{len(nulls)}; cases with the diagnosis' R² ≤ {R2_FLOOR}: {r2_bad}; errors {errors}. "
        f"Goals: ≥ {100 * GOAL_RIGHT:.0f} % right **{'met' if goals[0] else 'not met'}**, "
        f"≥ {100 * GOAL_CELL:.0f} % in every cell **{'met' if goals[1] else 'not met'}**, "
        f"≤ {100 * GOAL_NULL_FP:.0f} % of nulls with a finding **{'met' if goals[2] else 'not met'}**. "
        f"Wall time {wall_s:.0f} s; diagnosis per case median {diag[n // 2] if n else 0:.1f} s."
    )


def wrong_list(rows: list[dict]) -> str:
    """The wrong cases: seed, procedure, rate, DUT, truth, named, confounded (and what was drawn)."""
    out = []
    for r in rows:
        if r["right"]:
            continue
        drawn = ", ".join(f"{e['source']} {e['name']}" for e in r.get("effects") or [])
        out.append(
            f"- seed {r['seed']}: {r['procedure']}, {r['rate_hz']} Hz, {r['sf_mv_per_dps']:g} mV/(°/s); "
            f"truth {r['truth'] or '(null)'}; named {r['named']}; confounded {r['confounded']}"
            + (f"; drawn {drawn}" if drawn else "")
            + (f"; error {r['error']}" if r.get("error") else "")
        )
    return "\n".join(out)


def check_seeds(todo: list[int]) -> None:
    """Assert that no fuzz seed is a seed of one of the diagnosis matrix's cases."""
    used = {c.seed for c in matrix.cases()}
    clash = used & set(todo)
    assert not clash, f"fuzz seeds reuse the matrix's: {sorted(clash)}"


def _write_rows(path: Path, rows: list[dict], wall_s: float) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"rows": rows, "wall_s": wall_s}, indent=1))
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=DEFAULT_N, help=f"number of cases (seeds {SEED0}…), default {DEFAULT_N}")
    ap.add_argument("--only-seed", type=int, nargs="*", help="run only these seeds")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", help="write the rows as JSON here")
    ap.add_argument("--from-json", help="print (and --write-readme) the rows of an earlier --json run, without running")
    ap.add_argument("--write-readme", action="store_true", help="replace the fuzz section of benchmarks/README.md")
    args = ap.parse_args(argv)
    todo = list(args.only_seed) if args.only_seed else seeds(args.n)
    check_seeds(todo)
    t0 = time.perf_counter()
    if args.from_json:
        saved = json.loads(Path(args.from_json).read_text())
        rows, wall = saved["rows"], saved["wall_s"]
    else:
        rows = []
        with Pool(max(args.workers, 1)) as pool:
            for row in pool.imap(run_seed, todo, chunksize=1):  # in order; progress on stderr
                rows.append(row)
                if args.json:  # after every case: a run stopped part-way keeps its rows (--from-json reads them)
                    _write_rows(Path(args.json), rows, time.perf_counter() - t0)
                print(
                    f"[{len(rows)}/{len(todo)}] {'right' if row['right'] else 'WRONG'}  seed {row['seed']} "
                    f"{row['procedure']}: truth {row['truth']}, named {row['named']}"
                    + (f", error {row['error']}" if row.get("error") else ""),
                    file=sys.stderr,
                    flush=True,
                )
        wall = time.perf_counter() - t0
    text = table(rows) + "\n\n" + summary(rows, wall)
    wrong = wrong_list(rows)
    print(text)
    if wrong:
        print("\nWrong:\n" + wrong)
    if args.json and not args.from_json:
        _write_rows(Path(args.json), rows, wall)
    if args.write_readme:
        stamp = time.strftime("%Y-%m-%d", time.gmtime())
        head = (
            f"## Randomised diagnosis proof (diagnosis_fuzz.py, {len(rows)} cases, {stamp})\n\n"
            f"Seeds {min(r['seed'] for r in rows)}…{max(r['seed'] for r in rows)}: 0–3 effects each, from the "
            "high-fidelity plant and the effect library, random forms and magnitudes (each effect alone ≥ "
            f"{FLOOR:g} × the 10-s block noise, with the case's correlated bias noise, after the paper model; "
            f"R² > {R2_FLOOR}); procedures paper-2014, "
            "paper-2014-separating, paper-2014-short; 10 and 25 Hz; 8, 24, 40 mV/(°/s). Strict scoring (the "
            "matrix's). Per cell: right/total.\n"
        )
        matrix.write_readme(
            head + "\n" + text + ("\n\nWrong:\n" + wrong if wrong else ""), start=README_START, end=README_END
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
