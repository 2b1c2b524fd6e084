"""The effects of temperature beyond the paper's polynomial, and of its history.

A bias polynomial and higher-order scale-factor terms in temperature; the warm-up after power-on; the
sense element lagging the sensor; a bias from the rate of temperature change; and the hysteresis
between the heating and cooling branches. Each is its physics (``apply``, ``columns``, search grids)
and its ``Effect`` entry of the library (``bench.physics.effects.EFFECTS``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from bench.physics.effects.base import T_REF_C, Effect, Form, Param, geom, k_nominal, single_form

if TYPE_CHECKING:
    from bench.physics.model import GyroParams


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


# --- bias_temperature -------------------------------------------------------------------------


def _bias_t_apply(v, ctx, p, g):
    dt = np.asarray(ctx.temp_c) - T_REF_C
    return (
        v + p.get("b1_mv_per_c", 0.0) * dt + p.get("b2_mv_per_c2", 0.0) * dt * dt + p.get("b3_mv_per_c3", 0.0) * dt**3
    )


def _bias_t_cols(ctx, p, g):
    dt = np.asarray(ctx.temp_c, dtype=float) - T_REF_C
    return {"b1_mv_per_c": dt, "b2_mv_per_c2": dt * dt, "b3_mv_per_c3": dt**3}


BIAS_TEMPERATURE = Effect(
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
)


# --- warmup_transient: a sum of up to three exponentials ---------------------------------------

_WARM = (("amplitude_mv", "tau_s"), ("amplitude2_mv", "tau2_s"), ("amplitude3_mv", "tau3_s"))
WARMUP_TAU_GRID = geom(10.0, 5000.0, 12)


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


WARMUP_TRANSIENT = Effect(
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
)


# --- thermal_lag: an explicit first-order filter of the measured temperature -------------------

LAG_TAU_GRID = geom(30.0, 3600.0, 10)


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


THERMAL_LAG = Effect(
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
)


# --- temperature_rate_bias ---------------------------------------------------------------------


def _trb_apply(v, ctx, p, g):
    return v + p["coeff_mv_per_c_per_min"] * _dtdt(ctx) * 60.0


def _trb_cols(ctx, p, g):
    return {"coeff_mv_per_c_per_min": _dtdt(ctx) * 60.0}


TEMPERATURE_RATE_BIAS = Effect(
    "temperature_rate_bias",
    "Temperature gradients across the die while it heats or cools "
    "stress the suspension and add a bias proportional to dT/dt.",
    (Param("coeff_mv_per_c_per_min", "mV/(°C/min)", 0.0),),
    _trb_apply,
    _trb_cols,
    "temperature_rate",
    single_form("coeff_mv_per_c_per_min"),
)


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
    return v + h * (p.get("bias_mv", 0.0) + p.get("sf_ppm", 0.0) * 1e-6 * o * k_nominal(g, ctx))


def _hyst_cols(ctx, p, g):
    h = _hyst_factor(ctx, float(p.get("step_scale_c", 0.0)))
    o = np.asarray(ctx.omega_dps, dtype=float)
    return {"bias_mv": h, "sf_ppm": h * 1e-6 * o * k_nominal(g, ctx)}


def _hyst_grid(ctx) -> list[dict[str, float]]:
    return [{"step_scale_c": s} for s in HYST_SCALE_C]


THERMAL_HYSTERESIS = Effect(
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
)


# --- temperature_high_order ------------------------------------------------------------------------


def _tho_apply(v, ctx, p, g):
    dt = np.asarray(ctx.temp_c, dtype=float) - T_REF_C
    o = np.asarray(ctx.omega_dps, dtype=float)
    return v + p.get("e3", 0.0) * dt**3 * o + p.get("e4", 0.0) * dt**4 * o


def _tho_cols(ctx, p, g):
    dt = np.asarray(ctx.temp_c, dtype=float) - T_REF_C
    o = np.asarray(ctx.omega_dps, dtype=float)
    return {"e3": dt**3 * o, "e4": dt**4 * o}


TEMPERATURE_HIGH_ORDER = Effect(
    "temperature_high_order",
    "Nonlinear stiffness versus temperature (Green–Lagrange strain) leaves scale-factor terms beyond T².",
    (Param("e3", "mV/(°/s)/°C³", 0.0), Param("e4", "mV/(°/s)/°C⁴", 0.0)),
    _tho_apply,
    _tho_cols,
    "temperature",
    single_form("e3", "e4"),
)
