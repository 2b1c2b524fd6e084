"""The effects of the rate and of the table's angle beyond the paper's model.

A scale factor that differs between positive and negative rates, rate terms beyond the quadratic
scale-factor model, and a ripple once or twice per revolution of the table (fitted as sine/cosine
pairs, reported as an amplitude and a phase).
"""

from __future__ import annotations

import numpy as np

from bench.physics.effects.base import Effect, Form, Param, k_nominal, single_form

# --- sf_asymmetry -------------------------------------------------------------------------------


def _asym_apply(v, ctx, p, g):
    o = np.asarray(ctx.omega_dps, dtype=float)
    return v + 0.5 * p["asymmetry"] * np.abs(o) * k_nominal(g, ctx)


def _asym_cols(ctx, p, g):
    o = np.asarray(ctx.omega_dps, dtype=float)
    return {"asymmetry": 0.5 * np.abs(o) * k_nominal(g, ctx)}


SF_ASYMMETRY = Effect(
    "sf_asymmetry",
    "Asymmetric electrode gaps or drive make the scale factor differ between positive and negative rates.",
    (Param("asymmetry", "1", 0.0),),
    _asym_apply,
    _asym_cols,
    "rate_sign",
    single_form("asymmetry"),
)


# --- rate_high_order -------------------------------------------------------------------------------


def _rho_apply(v, ctx, p, g):
    o = np.asarray(ctx.omega_dps, dtype=float)
    return v + p.get("c3", 0.0) * o**4 + p.get("c4", 0.0) * o**5


def _rho_cols(ctx, p, g):
    o = np.asarray(ctx.omega_dps, dtype=float)
    return {"c3": o**4, "c4": o**5}


RATE_HIGH_ORDER = Effect(
    "rate_high_order",
    "Capacitive pick-off nonlinearity (paper eq. 8) leaves rate terms beyond the quadratic scale-factor model.",
    (Param("c3", "mV/(°/s)⁴", 0.0), Param("c4", "mV/(°/s)⁵", 0.0)),
    _rho_apply,
    _rho_cols,
    "rate",
    single_form("c3", "c4"),
)


# --- table_periodic: once and twice per revolution of the table ---------------------------------


def _periodic_apply(v, ctx, p, g):
    theta = getattr(ctx, "table_angle_deg", None)
    if theta is None:
        return v  # the simulator's context has no table angle: the plant models wobble itself
    th = np.radians(np.asarray(theta, dtype=float))
    return (
        v
        + p.get("once_mv", 0.0) * np.cos(th - np.radians(p.get("once_phase_deg", 0.0)))
        + p.get("twice_mv", 0.0) * np.cos(2 * th - np.radians(p.get("twice_phase_deg", 0.0)))
    )


def _periodic_cols(ctx, p, g):
    c1, s1 = ctx.block_periodic(1)
    c2, s2 = ctx.block_periodic(2)
    return {"once_cos_mv": c1, "once_sin_mv": s1, "twice_cos_mv": c2, "twice_sin_mv": s2}


def _periodic_report(
    coef: np.ndarray, cov: np.ndarray, names: tuple[str, ...]
) -> dict[str, tuple[float, float | None]]:
    """cos/sin amplitudes → amplitude and phase (A·cos(hθ − φ)), standard errors by the delta method."""
    out: dict[str, tuple[float, float | None]] = {}
    idx = {n: i for i, n in enumerate(names)}
    for h in ("once", "twice"):
        if f"{h}_cos_mv" not in idx:
            continue
        i, j = idx[f"{h}_cos_mv"], idx[f"{h}_sin_mv"]
        a, b = coef[i], coef[j]
        amp = float(np.hypot(a, b))
        phase = float(np.degrees(np.arctan2(b, a)))
        c = cov[np.ix_([i, j], [i, j])]
        if amp > 0:
            ga = np.array([a, b]) / amp
            gp = np.array([-b, a]) / amp**2
            se_a = float(np.sqrt(max(ga @ c @ ga, 0.0)))
            se_p = float(np.degrees(np.sqrt(max(gp @ c @ gp, 0.0))))
        else:
            se_a = se_p = None
        out[f"{h}_mv"] = (amp, se_a)
        out[f"{h}_phase_deg"] = (phase, se_p)
    return out


TABLE_PERIODIC = Effect(
    "table_periodic",
    "Table wobble, axis tilt with g-sensitivity or mount imbalance add a ripple "
    "once or twice per revolution of the table.",
    (
        Param("once_mv", "mV", 0.0),
        Param("once_phase_deg", "°", 0.0, False),
        Param("twice_mv", "mV", 0.0),
        Param("twice_phase_deg", "°", 0.0, False),
    ),
    _periodic_apply,
    _periodic_cols,
    "table_angle",
    (
        Form("once per revolution", ("once_cos_mv", "once_sin_mv"), subsets=False),
        Form("twice per revolution", ("twice_cos_mv", "twice_sin_mv"), subsets=False),
        Form("once and twice", ("once_cos_mv", "once_sin_mv", "twice_cos_mv", "twice_sin_mv"), subsets=False),
    ),
    _periodic_report,
)
