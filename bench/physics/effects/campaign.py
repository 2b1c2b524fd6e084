"""The effects of campaign time: slow drift, an abrupt step, and correlated bias noise.

Bias and scale factor drifting linearly, logarithmically (aging) or settling over the campaign; a step of either at one
moment; and bias instability, a Gauss–Markov noise that the simulator draws (``correlated_noise``)
and the diagnosis reads from the noise spectrum, not from a column.
"""

from __future__ import annotations

import numpy as np

from bench.physics.effects.base import HOUR_S, Effect, Form, Param, geom, k_nominal

# --- time_drift: linear, logarithmic aging, or exponential settling ---------------------------

DRIFT_TAU_H = geom(0.5, 40.0, 9)


def _drift_apply(v, ctx, p, g):
    th = np.asarray(ctx.t_s, dtype=float) / HOUR_S
    o = np.asarray(ctx.omega_dps, dtype=float)
    v = v + p.get("bias_mv_per_h", 0.0) * th + p.get("sf_ppm_per_h", 0.0) * 1e-6 * th * o * k_nominal(g, ctx)
    if p.get("settle_mv"):
        v = v + p["settle_mv"] * np.exp(-th / p["settle_tau_h"])
    if p.get("log_mv") or p.get("log_sf_ppm"):
        law = _aging_law(th, p["log_tau_h"])
        v = v + p.get("log_mv", 0.0) * law + p.get("log_sf_ppm", 0.0) * 1e-6 * law * o * k_nominal(g, ctx)
    return v


def _aging_law(th: np.ndarray, tau_h: float) -> np.ndarray:
    """ln(1 + t/τ): stress relaxation and outgassing, fast at first, then ever slower."""
    return np.log1p(np.maximum(th, 0.0) / tau_h)


def _drift_cols(ctx, p, g):
    th = np.asarray(ctx.t_s, dtype=float) / HOUR_S
    o = np.asarray(ctx.omega_dps, dtype=float)
    out = {"bias_mv_per_h": th, "sf_ppm_per_h": 1e-6 * th * o * k_nominal(g, ctx)}
    if "settle_tau_h" in p:
        out["settle_mv"] = np.exp(-th / p["settle_tau_h"])
    if "log_tau_h" in p:
        law = _aging_law(th, p["log_tau_h"])
        out["log_mv"] = law
        out["log_sf_ppm"] = 1e-6 * law * o * k_nominal(g, ctx)
    return out


def _drift_grid(ctx) -> list[dict[str, float]]:
    """Settling times from half a power-on's length up: a drift is slow over the campaign; a settling
    that is over within the first power-on is that power-on's transient (warm-up, lag), not aging."""
    return [{"settle_tau_h": x} for x in _drift_taus(ctx)]


def _log_grid(ctx) -> list[dict[str, float]]:
    """Onset times of the logarithmic law, on the settling's grid (the same bound: faster is a transient)."""
    return [{"log_tau_h": x} for x in _drift_taus(ctx)]


def _drift_taus(ctx) -> list[float]:
    """The drift's time constants (h), from half a power-on's length to 40 h."""
    floor = DRIFT_TAU_H[0]
    data = getattr(ctx, "data", None)
    if data is not None:
        stage = data.block_power_on()
        t = np.asarray(ctx.t_s, dtype=float)
        spans = [np.ptp(t[stage == s]) for s in np.unique(stage)]
        if len(spans) >= 2:
            floor = max(floor, 0.5 * float(np.median(spans)) / HOUR_S)
    taus = [x for x in DRIFT_TAU_H if x >= floor]
    return ([floor] if floor not in taus else []) + taus


TIME_DRIFT = Effect(
    "time_drift",
    "Aging, charging and outgassing make bias and scale factor drift slowly over campaign time.",
    (
        Param("bias_mv_per_h", "mV/h", 0.0),
        Param("sf_ppm_per_h", "ppm/h", 0.0),
        Param("settle_mv", "mV", 0.0),
        Param("settle_tau_h", "h", 10.0, False),
        Param("log_mv", "mV", 0.0),
        Param("log_sf_ppm", "ppm", 0.0),
        Param("log_tau_h", "h", 10.0, False),
    ),
    _drift_apply,
    _drift_cols,
    "campaign_time",
    (
        Form("linear", ("bias_mv_per_h", "sf_ppm_per_h")),
        Form("logarithmic", ("log_mv", "log_sf_ppm"), ("log_tau_h",), _log_grid),
        Form("settling", ("settle_mv", "bias_mv_per_h", "sf_ppm_per_h"), ("settle_tau_h",), _drift_grid),
    ),
)


# --- step_change: an abrupt change of bias or scale factor at one time ---------------------------


def _step_apply(v, ctx, p, g):
    after = (np.asarray(ctx.t_s, dtype=float) >= p.get("t_h", 0.0) * HOUR_S).astype(float)
    o = np.asarray(ctx.omega_dps, dtype=float)
    return v + after * (p.get("bias_mv", 0.0) + p.get("sf_ppm", 0.0) * 1e-6 * o * k_nominal(g, ctx))


def _step_cols(ctx, p, g):
    after = (np.asarray(ctx.t_s, dtype=float) >= p["t_h"] * HOUR_S).astype(float)
    o = np.asarray(ctx.omega_dps, dtype=float)
    return {"bias_mv": after, "sf_ppm": after * 1e-6 * o * k_nominal(g, ctx)}


def _step_grid(ctx) -> list[dict[str, float]]:
    """A start for the variants; the time itself is scanned over every block boundary."""
    return [{"t_h": float(np.median(ctx.t_s)) / HOUR_S}]


STEP_CHANGE = Effect(
    "step_change",
    "A mount slip, a connector or a solder joint changes the bias or the scale "
    "factor abruptly at one moment of the campaign.",
    (Param("bias_mv", "mV", 0.0), Param("sf_ppm", "ppm", 0.0), Param("t_h", "h", 0.0, False)),
    _step_apply,
    _step_cols,
    "campaign_time",
    (Form("step", ("bias_mv", "sf_ppm"), ("t_h",), _step_grid, refine="steps"),),
)


# --- bias_instability (a noise model, not a column) ----------------------------------------------


def _bi_apply(v, ctx, p, g):
    return v  # noise is added by gyro_noise_mv via correlated_noise


def correlated_noise(rng: np.random.Generator, n: int, p: dict, sample_period_s: float) -> np.ndarray:
    """First-order Gauss–Markov bias noise: std ``sigma_mv``, correlation time ``tau_s``.

    ``sample_period_s`` is the spacing of the ``n`` samples, given by the stream that takes them:
    the correlation per sample, exp(−dt/τ), depends on it.
    """
    sigma = float(p["sigma_mv"])
    tau = float(p["tau_s"])
    a = np.exp(-float(sample_period_s) / tau)
    w = rng.normal(0.0, sigma * np.sqrt(1 - a * a), n)
    from scipy.signal import lfilter  # lazy: start-up time (scipy.signal only when correlated noise is drawn)

    state = float(p.get("_state", 0.0))
    y, _ = lfilter([1.0], [1.0, -a], w, zi=np.array([a * state]))
    p["_state"] = float(y[-1]) if n else state
    return y


BIAS_INSTABILITY = Effect(
    "bias_instability",
    "Flicker and slow charging processes add correlated bias noise beyond the white noise floor.",
    (Param("sigma_mv", "mV", 0.0), Param("tau_s", "s", 60.0, False)),
    _bi_apply,
    None,
    "noise_spectrum",
)
