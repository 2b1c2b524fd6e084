"""Physical effects beyond the paper's model (eq. 1 with eq. 13, constant V0, white noise).

This is the diagnosis vocabulary. Each effect has a fixed name, a one-sentence physical
explanation and parameters with units, and says everything the diagnosis needs to know about it:
- ``variable``: the variable of the locator (bench/diagnosis/locate.py) where its residual shows;
- ``forms``: the shapes it can take (a warm-up of one, two or three exponentials; drift linear
  or settling; ...). Each form names its linear amplitudes (fitted by least squares, every
  subset tried when ``subsets``), its shape parameters, and how to search them (``grid``, then
  refined; ``extends`` starts from the best of a simpler form);
- ``columns``: the partial derivatives of the output with respect to the linear amplitudes at
  given shape parameters, evaluated on the recording's 10-s blocks (``BlockContext``). A column
  whose name starts with ``_`` enters with a fixed amplitude of 1 (saturation: the compression
  follows from the rail alone);
- ``report``: how fitted amplitudes become the physical parameters (the periodic term's
  sine/cosine pair becomes an amplitude and a phase).
Adding an effect is one entry of ``EFFECTS``; the selection code has no per-effect branches.

``apply`` is the same physics for the simulator (``gyro.effects`` of a sim config, and the
model that ``bench diagnose --save-model`` writes). The simulator's "real gyro" is the richer
plant; these forms are approximations of it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy import special

from bench.physics.model import ideal_mean_mv, scale_factor

if TYPE_CHECKING:
    from bench.diagnosis.data import BlockContext
    from bench.physics.model import GyroContext, GyroParams

T_REF_C = 25.0
HOUR_S = 3600.0
HARD_SHARPNESS = 100.0  # saturation: a sharpness at or above this is a hard clip


@dataclass(frozen=True)
class Param:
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


# --- helpers --------------------------------------------------------------------------------


def _k_nominal(gyro: GyroParams, ctx) -> np.ndarray:
    return scale_factor(gyro.d, ctx.omega_dps, ctx.temp_c)


def _dv_dt(gyro: GyroParams, ctx) -> np.ndarray:
    """∂V/∂T of the paper model at each point: how the output moves per °C of sense temperature."""
    d = np.asarray(gyro.d)
    o = np.asarray(ctx.omega_dps, dtype=float)
    t = np.asarray(ctx.temp_c, dtype=float)
    return ((d[0, 1] + 2 * d[0, 2] * t) + (d[1, 1] + 2 * d[1, 2] * t) * o + (d[2, 1] + 2 * d[2, 2] * t) * o * o) * o


def _dtdt(ctx) -> np.ndarray:
    if ctx.dtemp_dt_c_per_s is None:
        return np.zeros_like(np.asarray(ctx.omega_dps, dtype=float))
    return np.asarray(ctx.dtemp_dt_c_per_s, dtype=float)


def _branch(ctx) -> np.ndarray:
    if ctx.heating_branch is None:
        return np.ones_like(np.asarray(ctx.omega_dps, dtype=float))
    return np.asarray(ctx.heating_branch, dtype=float)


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


def _geom(lo: float, hi: float, n: int) -> list[float]:
    return [float(v) for v in np.geomspace(lo, hi, n)]


# --- bias_temperature -------------------------------------------------------------------------


def _bias_t_apply(v, ctx, p, g):
    dt = np.asarray(ctx.temp_c) - T_REF_C
    return (
        v + p.get("b1_mv_per_c", 0.0) * dt + p.get("b2_mv_per_c2", 0.0) * dt * dt + p.get("b3_mv_per_c3", 0.0) * dt**3
    )


def _bias_t_cols(ctx, p, g):
    dt = np.asarray(ctx.temp_c, dtype=float) - T_REF_C
    return {"b1_mv_per_c": dt, "b2_mv_per_c2": dt * dt, "b3_mv_per_c3": dt**3}


# --- warmup_transient: a sum of up to three exponentials ---------------------------------------

_WARM = (("amplitude_mv", "tau_s"), ("amplitude2_mv", "tau2_s"), ("amplitude3_mv", "tau3_s"))
WARMUP_TAU_GRID = _geom(10.0, 5000.0, 12)


def _warmup_apply(v, ctx, p, g):
    t = np.asarray(ctx.since_power_s, dtype=float)
    for a, tau in _WARM:
        if p.get(a):
            v = v + p[a] * np.exp(-t / p[tau])
    return v


def _warmup_cols(ctx, p, g):
    return {a: ctx.block_exp(p[tau]) for a, tau in _WARM if tau in p}


def _warm_grid(names: tuple[str, ...]):
    def grid(ctx) -> list[dict[str, float]]:
        return [{names[-1]: t} for t in WARMUP_TAU_GRID]

    return grid


# --- thermal_lag: an explicit first-order filter of the measured temperature -------------------

LAG_TAU_GRID = _geom(30.0, 3600.0, 10)


def _lag_apply(v, ctx, p, g):
    """The sense element follows the measured temperature through a first-order lag.

    State is kept across calls (the simulator samples in chunks); a new power-on starts the
    element ``initial_offset_c`` from the measured temperature.
    """
    tau = float(p.get("tau_s", 0.0))
    if tau <= 0:
        return v
    t = np.asarray(ctx.t_s, dtype=float)
    temp = np.asarray(ctx.temp_c, dtype=float)
    since = np.asarray(ctx.since_power_s, dtype=float)
    ts = np.empty_like(temp)
    state = p.get("_lag_state")
    for i in range(len(t)):
        if state is None or since[i] < state[2] or t[i] - state[0] > 60.0:
            state = (t[i], temp[i] + float(p.get("initial_offset_c", 0.0)), since[i])
        a = np.exp(-max(t[i] - state[0], 0.0) / tau)
        x = temp[i] + (state[1] - temp[i]) * a
        state = (t[i], x, since[i])
        ts[i] = x
    p["_lag_state"] = state
    return v + (ts - temp) * _dv_dt(g, ctx)


def _lag_cols(ctx, p, g):
    filt, decay = ctx.lagged_temp(p["tau_s"])
    dvdt = _dv_dt(g, ctx)
    temp = np.asarray(ctx.temp_c, dtype=float)
    out = {"_lag": (filt - temp) * dvdt, "initial_offset_c": decay * dvdt}
    if p.get("per_power_on"):
        for k in range(int(ctx.power_on.max()) + 1):
            out[f"initial_offset_c[{k}]"] = np.where(ctx.power_on == k, decay, 0.0) * dvdt
    return out


def _lag_grid(ctx) -> list[dict[str, float]]:
    return [{"tau_s": t} for t in LAG_TAU_GRID]


# --- temperature_rate_bias ---------------------------------------------------------------------


def _trb_apply(v, ctx, p, g):
    return v + p["coeff_mv_per_c_per_min"] * _dtdt(ctx) * 60.0


def _trb_cols(ctx, p, g):
    return {"coeff_mv_per_c_per_min": _dtdt(ctx) * 60.0}


# --- sf_asymmetry -------------------------------------------------------------------------------


def _asym_apply(v, ctx, p, g):
    o = np.asarray(ctx.omega_dps, dtype=float)
    return v + 0.5 * p["asymmetry"] * np.abs(o) * _k_nominal(g, ctx)


def _asym_cols(ctx, p, g):
    o = np.asarray(ctx.omega_dps, dtype=float)
    return {"asymmetry": 0.5 * np.abs(o) * _k_nominal(g, ctx)}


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


# --- time_drift: linear, or exponential settling ------------------------------------------------

DRIFT_TAU_H = _geom(0.5, 40.0, 9)


def _drift_apply(v, ctx, p, g):
    th = np.asarray(ctx.t_s, dtype=float) / HOUR_S
    o = np.asarray(ctx.omega_dps, dtype=float)
    v = v + p.get("bias_mv_per_h", 0.0) * th + p.get("sf_ppm_per_h", 0.0) * 1e-6 * th * o * _k_nominal(g, ctx)
    if p.get("settle_mv"):
        v = v + p["settle_mv"] * np.exp(-th / p["settle_tau_h"])
    return v


def _drift_cols(ctx, p, g):
    th = np.asarray(ctx.t_s, dtype=float) / HOUR_S
    o = np.asarray(ctx.omega_dps, dtype=float)
    out = {"bias_mv_per_h": th, "sf_ppm_per_h": 1e-6 * th * o * _k_nominal(g, ctx)}
    if "settle_tau_h" in p:
        out["settle_mv"] = np.exp(-th / p["settle_tau_h"])
    return out


def _drift_grid(ctx) -> list[dict[str, float]]:
    """Settling times from half a power-on's length up: a drift is slow over the campaign; a settling
    that is over within the first power-on is that power-on's transient (warm-up, lag), not aging."""
    floor = DRIFT_TAU_H[0]
    data = getattr(ctx, "data", None)
    if data is not None:
        stage = data.block_power_on()
        t = np.asarray(ctx.t_s, dtype=float)
        spans = [np.ptp(t[stage == s]) for s in np.unique(stage)]
        if len(spans) >= 2:
            floor = max(floor, 0.5 * float(np.median(spans)) / HOUR_S)
    taus = [x for x in DRIFT_TAU_H if x >= floor]
    return [{"settle_tau_h": x} for x in ([floor] if floor not in taus else []) + taus]


# --- thermal_hysteresis: a branch offset growing with the size of the temperature step ----------

HYST_SCALE_C = (5.0, 10.0, 20.0, 40.0, 80.0)


def _hyst_factor(ctx, scale: float) -> np.ndarray:
    """½·(−branch)·g(|ΔT|): +½ after cooling, −½ after heating, g = 1 − exp(−|ΔT|/scale) (1 for scale 0)."""
    branch = _branch(ctx)
    step = getattr(ctx, "temp_step_c", None)
    if scale <= 0 or step is None:
        g = np.ones_like(branch)
    else:
        g = 1.0 - np.exp(-np.abs(np.asarray(step, dtype=float)) / scale)
    return -0.5 * np.sign(branch) * g


def _hyst_apply(v, ctx, p, g):
    h = _hyst_factor(ctx, float(p.get("step_scale_c", 0.0)))
    o = np.asarray(ctx.omega_dps, dtype=float)
    return v + h * (p.get("bias_mv", 0.0) + p.get("sf_ppm", 0.0) * 1e-6 * o * _k_nominal(g, ctx))


def _hyst_cols(ctx, p, g):
    h = _hyst_factor(ctx, float(p.get("step_scale_c", 0.0)))
    o = np.asarray(ctx.omega_dps, dtype=float)
    return {"bias_mv": h, "sf_ppm": h * 1e-6 * o * _k_nominal(g, ctx)}


def _hyst_grid(ctx) -> list[dict[str, float]]:
    return [{"step_scale_c": s} for s in HYST_SCALE_C]


# --- rate_high_order, temperature_high_order -----------------------------------------------------


def _rho_apply(v, ctx, p, g):
    o = np.asarray(ctx.omega_dps, dtype=float)
    return v + p.get("c3", 0.0) * o**4 + p.get("c4", 0.0) * o**5


def _rho_cols(ctx, p, g):
    o = np.asarray(ctx.omega_dps, dtype=float)
    return {"c3": o**4, "c4": o**5}


def _tho_apply(v, ctx, p, g):
    dt = np.asarray(ctx.temp_c, dtype=float) - T_REF_C
    o = np.asarray(ctx.omega_dps, dtype=float)
    return v + p.get("e3", 0.0) * dt**3 * o + p.get("e4", 0.0) * dt**4 * o


def _tho_cols(ctx, p, g):
    dt = np.asarray(ctx.temp_c, dtype=float) - T_REF_C
    o = np.asarray(ctx.omega_dps, dtype=float)
    return {"e3": dt**3 * o, "e4": dt**4 * o}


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


# --- step_change: an abrupt change of bias or scale factor at one time ---------------------------


def _step_apply(v, ctx, p, g):
    after = (np.asarray(ctx.t_s, dtype=float) >= p.get("t_h", 0.0) * HOUR_S).astype(float)
    o = np.asarray(ctx.omega_dps, dtype=float)
    return v + after * (p.get("bias_mv", 0.0) + p.get("sf_ppm", 0.0) * 1e-6 * o * _k_nominal(g, ctx))


def _step_cols(ctx, p, g):
    after = (np.asarray(ctx.t_s, dtype=float) >= p["t_h"] * HOUR_S).astype(float)
    o = np.asarray(ctx.omega_dps, dtype=float)
    return {"bias_mv": after, "sf_ppm": after * 1e-6 * o * _k_nominal(g, ctx)}


def _step_grid(ctx) -> list[dict[str, float]]:
    """A start for the variants; the time itself is scanned over every block boundary."""
    return [{"t_h": float(np.median(ctx.t_s)) / HOUR_S}]


# --- the library ----------------------------------------------------------------------------------


def _one(*amps: str) -> tuple[Form, ...]:
    return (Form("", amps),)


EFFECTS: dict[str, Effect] = {
    e.name: e
    for e in [
        Effect(
            "bias_temperature",
            "The zero-rate output drifts with temperature because the sense and "
            "reference electronics' offsets are temperature dependent.",
            (
                Param("b1_mv_per_c", "mV/°C", 0.0),
                Param("b2_mv_per_c2", "mV/°C²", 0.0),
                Param("b3_mv_per_c3", "mV/°C³", 0.0),
            ),
            _bias_t_apply,
            _bias_t_cols,
            "temperature",
            (
                Form("polynomial", ("b1_mv_per_c", "b2_mv_per_c2")),
                Form("cubic", ("b1_mv_per_c", "b2_mv_per_c2", "b3_mv_per_c3"), subsets=False),
            ),
        ),
        Effect(
            "warmup_transient",
            "After power-on the drive loop and die settle thermally and electrically, "
            "so the bias decays toward its steady value.",
            (
                Param("amplitude_mv", "mV", 0.0),
                Param("tau_s", "s", 120.0, False),
                Param("amplitude2_mv", "mV", 0.0),
                Param("tau2_s", "s", 1000.0, False),
                Param("amplitude3_mv", "mV", 0.0),
                Param("tau3_s", "s", 3000.0, False),
            ),
            _warmup_apply,
            _warmup_cols,
            "since_power_on",
            (
                Form("1 exponential", ("amplitude_mv",), ("tau_s",), _warm_grid(("tau_s",)), subsets=False),
                Form(
                    "2 exponentials",
                    ("amplitude_mv", "amplitude2_mv"),
                    ("tau_s", "tau2_s"),
                    _warm_grid(("tau_s", "tau2_s")),
                    subsets=False,
                    extends="1 exponential",
                ),
                Form(
                    "3 exponentials",
                    ("amplitude_mv", "amplitude2_mv", "amplitude3_mv"),
                    ("tau_s", "tau2_s", "tau3_s"),
                    _warm_grid(("tau_s", "tau2_s", "tau3_s")),
                    subsets=False,
                    extends="2 exponentials",
                ),
            ),
        ),
        Effect(
            "thermal_lag",
            "The sense element sits behind a thermal resistance from the temperature "
            "sensor, so during transients it is at an earlier temperature than the output says.",
            (Param("tau_s", "s", 0.0, False), Param("initial_offset_c", "°C", 0.0)),
            _lag_apply,
            _lag_cols,
            "temperature_rate",
            (
                Form("filter", ("initial_offset_c",), ("tau_s",), _lag_grid),
                Form(
                    "filter, state per power-on",
                    ("initial_offset_c[*]",),
                    ("tau_s",),
                    _lag_grid,
                    subsets=False,
                    fixed={"per_power_on": 1.0},
                ),
            ),
        ),
        Effect(
            "temperature_rate_bias",
            "Temperature gradients across the die while it heats or cools "
            "stress the suspension and add a bias proportional to dT/dt.",
            (Param("coeff_mv_per_c_per_min", "mV/(°C/min)", 0.0),),
            _trb_apply,
            _trb_cols,
            "temperature_rate",
            _one("coeff_mv_per_c_per_min"),
        ),
        Effect(
            "sf_asymmetry",
            "Asymmetric electrode gaps or drive make the scale factor differ between positive and negative rates.",
            (Param("asymmetry", "1", 0.0),),
            _asym_apply,
            _asym_cols,
            "rate_sign",
            _one("asymmetry"),
        ),
        Effect(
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
        ),
        Effect(
            "bias_instability",
            "Flicker and slow charging processes add correlated bias noise beyond the white noise floor.",
            (Param("sigma_mv", "mV", 0.0), Param("tau_s", "s", 60.0, False)),
            _bi_apply,
            None,
            "noise_spectrum",
        ),
        Effect(
            "time_drift",
            "Aging, charging and outgassing make bias and scale factor drift slowly over campaign time.",
            (
                Param("bias_mv_per_h", "mV/h", 0.0),
                Param("sf_ppm_per_h", "ppm/h", 0.0),
                Param("settle_mv", "mV", 0.0),
                Param("settle_tau_h", "h", 10.0, False),
            ),
            _drift_apply,
            _drift_cols,
            "campaign_time",
            (
                Form("linear", ("bias_mv_per_h", "sf_ppm_per_h")),
                Form("settling", ("settle_mv", "bias_mv_per_h", "sf_ppm_per_h"), ("settle_tau_h",), _drift_grid),
            ),
        ),
        Effect(
            "thermal_hysteresis",
            "Packaging stress relaxes differently on heating and cooling, so the "
            "output depends on the thermal branch, the more so the larger the temperature step.",
            (Param("bias_mv", "mV", 0.0), Param("sf_ppm", "ppm", 0.0), Param("step_scale_c", "°C", 0.0, False)),
            _hyst_apply,
            _hyst_cols,
            "thermal_branch",
            (
                Form("branch", ("bias_mv", "sf_ppm"), fixed={"step_scale_c": 0.0}),
                Form("step size", ("bias_mv", "sf_ppm"), ("step_scale_c",), _hyst_grid),
            ),
        ),
        Effect(
            "rate_high_order",
            "Capacitive pick-off nonlinearity (paper eq. 8) leaves rate terms beyond the quadratic scale-factor model.",
            (Param("c3", "mV/(°/s)⁴", 0.0), Param("c4", "mV/(°/s)⁵", 0.0)),
            _rho_apply,
            _rho_cols,
            "rate",
            _one("c3", "c4"),
        ),
        Effect(
            "temperature_high_order",
            "Nonlinear stiffness versus temperature (Green–Lagrange strain) leaves scale-factor terms beyond T².",
            (Param("e3", "mV/(°/s)/°C³", 0.0), Param("e4", "mV/(°/s)/°C⁴", 0.0)),
            _tho_apply,
            _tho_cols,
            "temperature",
            _one("e3", "e4"),
        ),
        Effect(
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
        ),
        Effect(
            "step_change",
            "A mount slip, a connector or a solder joint changes the bias or the scale "
            "factor abruptly at one moment of the campaign.",
            (Param("bias_mv", "mV", 0.0), Param("sf_ppm", "ppm", 0.0), Param("t_h", "h", 0.0, False)),
            _step_apply,
            _step_cols,
            "campaign_time",
            (Form("step", ("bias_mv", "sf_ppm"), ("t_h",), _step_grid, refine="steps"),),
        ),
    ]
}
