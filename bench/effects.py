"""Physical effects beyond the paper's model (eq. 1 with eq. 13, constant V0, white noise).

Each effect is a parametric term with a fixed name, a one-sentence physical explanation and
parameters with units. The simulator applies them (``apply``); the diagnosis fits them
(``columns``: the partial derivatives of the output with respect to the effect's linear
amplitudes, given its nonlinear shape parameters). One definition serves both, so when
diagnosis adds a term, the simulator has it too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

if TYPE_CHECKING:
    from bench.physics import GyroContext, GyroParams

T_REF_C = 25.0
HOUR_S = 3600.0


@dataclass(frozen=True)
class Param:
    name: str
    unit: str
    default: float
    linear: bool = True  # linear amplitude (fitted by least squares) or shape (searched, then refined)


@dataclass(frozen=True)
class Effect:
    name: str
    physics: str
    params: tuple[Param, ...]
    apply: Callable[[np.ndarray, "GyroContext", dict, "GyroParams"], np.ndarray]
    columns: Callable[["GyroContext", dict, "GyroParams"], dict[str, np.ndarray]] | None = None

    def defaults(self) -> dict[str, float]:
        return {p.name: p.default for p in self.params}


def _k_nominal(gyro: "GyroParams", ctx: "GyroContext") -> np.ndarray:
    from bench.physics import scale_factor

    return scale_factor(gyro.d, ctx.omega_dps, ctx.temp_c)


def _dk_dt(gyro: "GyroParams", ctx: "GyroContext") -> np.ndarray:
    d = np.asarray(gyro.d)
    o = np.asarray(ctx.omega_dps, dtype=float)
    t = np.asarray(ctx.temp_c, dtype=float)
    return (d[0, 1] + 2 * d[0, 2] * t) + (d[1, 1] + 2 * d[1, 2] * t) * o + (d[2, 1] + 2 * d[2, 2] * t) * o * o


def _dtdt(ctx: "GyroContext") -> np.ndarray:
    if ctx.dtemp_dt_c_per_s is None:
        return np.zeros_like(np.asarray(ctx.omega_dps, dtype=float))
    return np.asarray(ctx.dtemp_dt_c_per_s, dtype=float)


def _branch(ctx: "GyroContext") -> np.ndarray:
    if ctx.heating_branch is None:
        return np.ones_like(np.asarray(ctx.omega_dps, dtype=float))
    return np.asarray(ctx.heating_branch, dtype=float)


def _softclip(x: np.ndarray, rail: float, sharp: float) -> np.ndarray:
    """Smooth limiter: ≈x well inside the rail, → ±rail beyond it; written so large |x| cannot overflow."""
    x = np.asarray(x, dtype=float)
    u = np.abs(x) / rail
    inside = u <= 1.0
    with np.errstate(divide="ignore"):
        mag = np.where(inside, np.abs(x) * (1.0 + np.minimum(u, 1.0) ** sharp) ** (-1.0 / sharp),
                       rail * (1.0 + np.maximum(u, 1.0) ** (-sharp)) ** (-1.0 / sharp))
    return np.sign(x) * mag


# --- the library --------------------------------------------------------------------------

def _bias_t_apply(v, ctx, p, g):
    dt = np.asarray(ctx.temp_c) - T_REF_C
    return v + p.get("b1_mv_per_c", 0.0) * dt + p.get("b2_mv_per_c2", 0.0) * dt * dt


def _bias_t_cols(ctx, p, g):
    dt = np.asarray(ctx.temp_c, dtype=float) - T_REF_C
    return {"b1_mv_per_c": dt, "b2_mv_per_c2": dt * dt}


def _warmup_apply(v, ctx, p, g):
    return v + p["amplitude_mv"] * np.exp(-np.asarray(ctx.since_power_s) / p["tau_s"])


def _warmup_cols(ctx, p, g):
    return {"amplitude_mv": np.exp(-np.asarray(ctx.since_power_s, dtype=float) / p["tau_s"])}


def _lag_apply(v, ctx, p, g):
    # the sense element lags the temperature output: T_sense ≈ T_out − τ·dT/dt
    return v - p["tau_s"] * _dtdt(ctx) * (_dk_dt(g, ctx) * np.asarray(ctx.omega_dps))


def _lag_cols(ctx, p, g):
    return {"tau_s": -_dtdt(ctx) * _dk_dt(g, ctx) * np.asarray(ctx.omega_dps, dtype=float)}


def _trb_apply(v, ctx, p, g):
    return v + p["coeff_mv_per_c_per_min"] * _dtdt(ctx) * 60.0


def _trb_cols(ctx, p, g):
    return {"coeff_mv_per_c_per_min": _dtdt(ctx) * 60.0}


def _asym_apply(v, ctx, p, g):
    o = np.asarray(ctx.omega_dps, dtype=float)
    return v + 0.5 * p["asymmetry"] * np.abs(o) * _k_nominal(g, ctx)


def _asym_cols(ctx, p, g):
    o = np.asarray(ctx.omega_dps, dtype=float)
    return {"asymmetry": 0.5 * np.abs(o) * _k_nominal(g, ctx)}


def _sat_apply(v, ctx, p, g):
    x = v - g.v0_mv
    return g.v0_mv + _softclip(x, p["rail_mv"], p["sharpness"])


def _sat_cols(ctx, p, g):
    from bench.physics import GyroParams, gyro_mean_mv

    base = GyroParams(d=g.d, v0_mv=g.v0_mv, noise_mv=g.noise_mv, effects={})
    x = gyro_mean_mv(base, ctx) - g.v0_mv
    return {"_compression": _softclip(x, p["rail_mv"], p["sharpness"]) - x}


def _drift_apply(v, ctx, p, g):
    th = np.asarray(ctx.t_s, dtype=float) / HOUR_S
    o = np.asarray(ctx.omega_dps, dtype=float)
    return v + p.get("bias_mv_per_h", 0.0) * th + p.get("sf_ppm_per_h", 0.0) * 1e-6 * th * o * _k_nominal(g, ctx)


def _drift_cols(ctx, p, g):
    th = np.asarray(ctx.t_s, dtype=float) / HOUR_S
    o = np.asarray(ctx.omega_dps, dtype=float)
    return {"bias_mv_per_h": th, "sf_ppm_per_h": 1e-6 * th * o * _k_nominal(g, ctx)}


def _hyst_apply(v, ctx, p, g):
    cooling = (_branch(ctx) < 0).astype(float)
    o = np.asarray(ctx.omega_dps, dtype=float)
    return v + cooling * (p.get("bias_mv", 0.0) + p.get("sf_ppm", 0.0) * 1e-6 * o * _k_nominal(g, ctx))


def _hyst_cols(ctx, p, g):
    cooling = (_branch(ctx) < 0).astype(float)
    o = np.asarray(ctx.omega_dps, dtype=float)
    return {"bias_mv": cooling, "sf_ppm": cooling * 1e-6 * o * _k_nominal(g, ctx)}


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


def _bi_apply(v, ctx, p, g):
    return v  # noise is added by gyro_noise_mv via correlated_noise


def correlated_noise(rng: np.random.Generator, n: int, p: dict) -> np.ndarray:
    """First-order Gauss–Markov bias noise: std ``sigma_mv``, correlation time ``tau_s``."""
    sigma = float(p["sigma_mv"])
    tau = float(p["tau_s"])
    dt = float(p.get("sample_period_s", 0.1))
    a = np.exp(-dt / tau)
    w = rng.normal(0.0, sigma * np.sqrt(1 - a * a), n)
    from scipy.signal import lfilter

    state = float(p.get("_state", 0.0))
    y, zf = lfilter([1.0], [1.0, -a], w, zi=np.array([a * state]))
    p["_state"] = float(y[-1]) if n else state
    return y


EFFECTS: dict[str, Effect] = {
    e.name: e
    for e in [
        Effect("bias_temperature", "The zero-rate output drifts with temperature because the sense and "
               "reference electronics' offsets are temperature dependent.",
               (Param("b1_mv_per_c", "mV/°C", 0.0), Param("b2_mv_per_c2", "mV/°C²", 0.0)),
               _bias_t_apply, _bias_t_cols),
        Effect("warmup_transient", "After power-on the drive loop and die settle thermally and electrically, "
               "so the bias decays toward its steady value.",
               (Param("amplitude_mv", "mV", 0.0), Param("tau_s", "s", 120.0, False)),
               _warmup_apply, _warmup_cols),
        Effect("thermal_lag", "The sense element sits behind a thermal resistance from the temperature "
               "sensor, so during transients it is at an earlier temperature than the output says.",
               (Param("tau_s", "s", 0.0),), _lag_apply, _lag_cols),
        Effect("temperature_rate_bias", "Temperature gradients across the die while it heats or cools "
               "stress the suspension and add a bias proportional to dT/dt.",
               (Param("coeff_mv_per_c_per_min", "mV/(°C/min)", 0.0),), _trb_apply, _trb_cols),
        Effect("sf_asymmetry", "Asymmetric electrode gaps or drive make the scale factor differ between "
               "positive and negative rates.",
               (Param("asymmetry", "1", 0.0),), _asym_apply, _asym_cols),
        Effect("saturation", "The output amplifier compresses the signal as it approaches its rails.",
               (Param("rail_mv", "mV", 1500.0, False), Param("sharpness", "1", 6.0, False)),
               _sat_apply, _sat_cols),
        Effect("bias_instability", "Flicker and slow charging processes add correlated bias noise beyond "
               "the white noise floor.",
               (Param("sigma_mv", "mV", 0.0), Param("tau_s", "s", 60.0, False)), _bi_apply, None),
        Effect("time_drift", "Aging, charging and outgassing make bias and scale factor drift slowly over "
               "campaign time.",
               (Param("bias_mv_per_h", "mV/h", 0.0), Param("sf_ppm_per_h", "ppm/h", 0.0)), _drift_apply, _drift_cols),
        Effect("thermal_hysteresis", "Packaging stress relaxes differently on heating and cooling, so the "
               "output depends on the thermal branch.",
               (Param("bias_mv", "mV", 0.0), Param("sf_ppm", "ppm", 0.0)), _hyst_apply, _hyst_cols),
        Effect("rate_high_order", "Capacitive pick-off nonlinearity (paper eq. 8) leaves rate terms beyond "
               "the quadratic scale-factor model.",
               (Param("c3", "mV/(°/s)⁴", 0.0), Param("c4", "mV/(°/s)⁵", 0.0)), _rho_apply, _rho_cols),
        Effect("temperature_high_order", "Nonlinear stiffness versus temperature (Green–Lagrange strain) "
               "leaves scale-factor terms beyond T².",
               (Param("e3", "mV/(°/s)/°C³", 0.0), Param("e4", "mV/(°/s)/°C⁴", 0.0)), _tho_apply, _tho_cols),
    ]
}
