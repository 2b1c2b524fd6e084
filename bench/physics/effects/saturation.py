"""The output stage: the amplifier compressing the signal near its rails, and the supply rails clipping it.

The one effect that acts on the whole predicted output (``Effect.on_output``): its columns are
computed about the prediction of the rest of the model. Its forms are a hard clip, a soft limiter,
a soft limiter followed by absolute supply rails, and a knee with quadratic and cubic compression
followed by the rails.
"""

from __future__ import annotations

import numpy as np
from scipy import special

from bench.physics.effects.base import T_REF_C, Effect, Form, Param
from bench.physics.model import ideal_mean_mv

HARD_SHARPNESS = 100.0  # saturation: a sharpness at or above this is a hard clip


def _softclip(x: np.ndarray, rail: float, sharp: float) -> np.ndarray:
    """Smooth limiter: ≈x well inside the rail, → ±rail beyond it; a hard clip at HARD_SHARPNESS."""
    x = np.asarray(x, dtype=float)
    if sharp >= HARD_SHARPNESS:
        return np.clip(x, -rail, rail)
    ax = np.abs(x)
    u = ax / rail
    inside = u <= 1.0
    mag = np.empty_like(u)  # each branch computed where it applies only (the powers are the cost)
    mag[inside] = ax[inside] * (1.0 + u[inside] ** sharp) ** (-1.0 / sharp)
    mag[~inside] = rail * (1.0 + u[~inside] ** (-sharp)) ** (-1.0 / sharp)
    return np.sign(x) * mag


def _norm_pdf(z: np.ndarray) -> np.ndarray:
    """The standard normal density (scipy.stats.norm.pdf's formula, without its per-call overhead)."""
    return np.exp(-(z**2) / 2.0) / np.sqrt(2 * np.pi)


def _hard_clip_mean(x: np.ndarray, rail: float, sigma: float) -> np.ndarray:
    """Mean of clip(x + n, ±rail) for white noise n of std σ: what a block mean of a hard clip shows."""
    s = max(sigma, 1e-6)
    x = np.asarray(x, dtype=float)
    out = x.copy()
    for sign in (1.0, -1.0):
        over = sign * x - rail
        near = over > -40.0 * s  # 40 σ inside the rail, the density and the tail are exactly 0 in doubles
        z = over[near] / s
        out[near] -= sign * (s * _norm_pdf(z) + over[near] * special.ndtr(z))
    return out


# --- saturation: soft compression or hard rails --------------------------------------------------

SAT_RAIL_FACTORS = (0.8, 0.9, 1.0, 1.1, 1.25, 1.5, 2.0)
SAT_SHARPNESS = (2.0, 4.0, 8.0, 16.0)


def _sat_apply(v, ctx, p, g):
    x = v - g.v0_mv
    if p.get("knee_mv", 1e9) < 1e8:
        d = np.maximum(np.abs(x) - p["knee_mv"], 0.0) / 100.0
        dt = (np.asarray(ctx.temp_c, dtype=float) - T_REF_C) / 10.0
        out = v - np.sign(x) * (
            p.get("knee_quadratic_mv", 0.0) * d * d
            + p.get("knee_cubic_mv", 0.0) * d**3
            + p.get("knee_tc_per_10c", 0.0) * d * d * dt
        )
        return np.clip(out, p.get("rail_low_mv", -np.inf), p.get("rail_high_mv", np.inf))
    out = g.v0_mv + _softclip(x, p["rail_mv"], p["sharpness"])
    return np.clip(out, p.get("rail_low_mv", -np.inf), p.get("rail_high_mv", np.inf))


def _baseline_excess(ctx, g) -> np.ndarray:
    """The paper model's output above V0 (no effects) at the context: what a compression acts on. The
    same for every shape, so kept in the context's cache (the diagnosis' blocks) for this baseline."""
    cache = getattr(ctx, "cache", None)
    key = ("baseline_excess", np.asarray(g.d, dtype=float).tobytes(), float(g.v0_mv))
    if cache is not None and key in cache:
        return cache[key]
    x = ideal_mean_mv(g, ctx) - g.v0_mv
    if cache is not None:
        x.flags.writeable = False
        cache[key] = x
    return x


def _output_x(ctx, g) -> np.ndarray:
    """V − V0 at the blocks as the output stage sees it: the prediction of the rest of the model (the
    baseline and every other term: the amplifier compresses the whole signal), or else the baseline's."""
    pred = getattr(ctx, "prediction_mv", None)
    if pred is not None:
        return np.asarray(pred, dtype=float) - g.v0_mv
    return _baseline_excess(ctx, g)


def _sat_cols(ctx, p, g):
    if "knee_mv" in p:
        return _sat_knee_cols(ctx, p, g)
    x = _output_x(ctx, g)
    if p["sharpness"] >= HARD_SHARPNESS:  # the limiter's own output clipped, as ``_sat_apply`` does; the
        # supply rails of the form with rails clip the noisy output (the noise is before them)
        return {"_compression": np.clip(x, -p["rail_mv"], p["rail_mv"]) - x}
    soft = _softclip(x, p["rail_mv"], p["sharpness"])
    if "rail_high_mv" in p:  # supply rails, absolute and not symmetric about V0, after the soft compression
        mid = 0.5 * (p["rail_high_mv"] + p["rail_low_mv"])
        half = 0.5 * (p["rail_high_mv"] - p["rail_low_mv"])
        soft = _hard_clip_mean(soft + g.v0_mv - mid, half, ctx.white_sigma_mv) + mid - g.v0_mv
    return {"_compression": soft - x}


def _span(ctx, g) -> float:
    return float(np.max(np.abs(np.asarray(g.d)[0, 0] * np.asarray(ctx.omega_dps, dtype=float)))) or 1.0


def _sat_soft_grid(ctx) -> list[dict[str, float]]:
    s = _span(ctx, ctx.gyro)
    return [{"rail_mv": f * s, "sharpness": k} for f in SAT_RAIL_FACTORS for k in SAT_SHARPNESS]


def _sat_knee_cols(ctx, p, g):
    """Linear up to a knee, then compressed by a quadratic and a cubic in the excess (the onset of any
    smooth limiter), then clipped at the supply rails when they are within reach."""
    x = _output_x(ctx, g)
    d = np.maximum(np.abs(x) - p["knee_mv"], 0.0) / 100.0
    dt = (np.asarray(ctx.temp_c, dtype=float) - T_REF_C) / 10.0
    out = {
        "knee_quadratic_mv": -np.sign(x) * d * d,
        "knee_cubic_mv": -np.sign(x) * d**3,
        "knee_tc_per_10c": -np.sign(x) * d * d * dt,
    }
    if "rail_high_mv" in p:
        mid = 0.5 * (p["rail_high_mv"] + p["rail_low_mv"])
        half = 0.5 * (p["rail_high_mv"] - p["rail_low_mv"])
        v = x + g.v0_mv + _knee_compression(ctx, x + g.v0_mv, out, mid, half)
        out["_rails"] = _hard_clip_mean(v - mid, half, ctx.white_sigma_mv) + mid - v
    return out


def _knee_compression(ctx, v: np.ndarray, cols: dict[str, np.ndarray], mid: float, half: float) -> np.ndarray:
    """The compression the rails act on: the supply clips the compressed output, not the linear one.
    Its amplitudes are estimated from the blocks that stay clear of the rails (the final fit refits
    them; the rails' offset only needs where the compressed signal meets the rails)."""
    data = getattr(ctx, "data", None)
    if data is None:
        return np.zeros_like(v)
    C = np.column_stack(list(cols.values()))
    clear = np.abs(v - mid) < half - 3.0 * ctx.white_sigma_mv
    if np.count_nonzero(clear) <= C.shape[1] or not np.any(C[clear]):
        return np.zeros_like(v)
    w = np.sqrt(data.block_n[clear])
    a, *_ = np.linalg.lstsq(C[clear] * w[:, None], (data.block_v()[clear] - v[clear]) * w, rcond=None)
    return C @ a


def _sat_knee_grid(ctx) -> list[dict[str, float]]:
    s = _span(ctx, ctx.gyro)
    y = ctx.data.block_v()
    hi, lo = float(np.max(y)), float(np.min(y))
    rails = [{"rail_high_mv": hi + a, "rail_low_mv": lo - 500.0} for a in (0.0, 1.5, 500.0)]
    return [{"knee_mv": f * s, **r} for f in (0.6, 0.7, 0.8, 0.87, 0.93) for r in rails]


def _sat_rails_grid(ctx) -> list[dict[str, float]]:
    """Rails at the extreme block means (a clipped dwell sits just inside its rail), or none."""
    y = ctx.data.block_v()
    hi, lo = float(np.max(y)), float(np.min(y))
    return [
        {"rail_high_mv": hi + a, "rail_low_mv": lo - b} for a in (0.0, 1.0, 2.0, 500.0) for b in (0.0, 1.0, 2.0, 500.0)
    ]


def _sat_hard_grid(ctx) -> list[dict[str, float]]:
    s = _span(ctx, ctx.gyro)
    return [{"rail_mv": f * s} for f in np.linspace(0.9, 1.1, 21)]


SATURATION = Effect(
    "saturation",
    "The output amplifier compresses the signal as it approaches its rails.",
    (
        Param("rail_mv", "mV", 1500.0, False),
        Param("sharpness", "1", 6.0, False),
        Param("rail_high_mv", "mV", 5000.0, False),
        Param("rail_low_mv", "mV", 0.0, False),
        Param("knee_mv", "mV", 1e9, False),
        Param("knee_quadratic_mv", "mV", 0.0, nonnegative=True),
        Param("knee_cubic_mv", "mV", 0.0, nonnegative=True),
        Param("knee_tc_per_10c", "mV/(10 °C)", 0.0),
    ),
    _sat_apply,
    _sat_cols,
    "near_full_scale",
    (
        Form("hard", (), ("rail_mv",), _sat_hard_grid, subsets=False, fixed={"sharpness": HARD_SHARPNESS}),
        Form("soft", (), ("rail_mv", "sharpness"), _sat_soft_grid, subsets=False),
        Form(
            "soft, with supply rails",
            (),
            ("rail_mv", "sharpness", "rail_high_mv", "rail_low_mv"),
            _sat_rails_grid,
            subsets=False,
            extends="soft",
            refine="none",
        ),
        Form(
            "knee, with supply rails",
            ("knee_quadratic_mv", "knee_cubic_mv", "knee_tc_per_10c"),
            ("knee_mv", "rail_high_mv", "rail_low_mv"),
            _sat_knee_grid,
            refine="first",
        ),
    ),
    on_output=True,
)
