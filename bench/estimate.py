"""Campaign duration model, shared by ``bench plan`` and the live display's ETA.

The chamber and the DUT mount are simulated with the bench's own constants (the thermal plant of
``bench.physics``: ramp-limited first-order chamber, DUT die lag, self-heating while powered), on
a 1-s grid. Each step takes what it would take on that plant: a setpoint is reached when the air is
within tolerance (checked at the monitor interval, as the engine does), and a stability or
adaptive soak ends when the engine's own criteria (``bench.soak``) hold on the simulated DUT
temperature. Dwells take their acceleration, settle and dwell times.
"""

from __future__ import annotations


import numpy as np

from bench.procedure import Dwell, DutPower, Plan, SetTemperature, Soak, Stand

BYTES_PER_SAMPLE = 12  # seq (4) + 4 channels × 2 bytes in the run store


def _plant(bench: dict, start_c: float):
    from bench.physics import ThermalParams, ThermalPlant

    lim = bench["chamber"]["limits"]
    eng = bench["engine"]
    params = ThermalParams(ambient_c=start_c, chamber_tau_s=lim["settle_tau_s"],
                           heat_rate_c_per_min=lim["heat_rate_c_per_min"], cool_rate_c_per_min=lim["cool_rate_c_per_min"],
                           die_tau_s=eng["dut_thermal_tau_s"], self_heating_c=eng["dut_self_heating_c"],
                           self_heating_tau_s=eng["dut_self_heating_tau_s"])
    return ThermalPlant(params, start_c=start_c, history_s=4 * 3600.0)


def _reach(plant, step: SetTemperature, interval: float) -> float:
    plant.setpoint_c = step.temperature_c
    t0 = plant.t
    while abs(plant.air_c - step.temperature_c) > step.tolerance_c and plant.t - t0 < step.timeout_s:
        plant.advance_to(plant.t + interval)
    return plant.t - t0


def _soak(plant, step: Soak, interval: float, powered: bool) -> float:
    if step.mode == "fixed":
        plant.advance_to(plant.t + (step.duration_s or 0.0))
        return float(step.duration_s or 0.0)
    from bench.soak import criterion_met

    c = step.criterion
    use_dut = c["signal"] == "dut"
    plant.powered = powered or use_dut
    t0 = plant.t
    times: list[float] = []
    temps: list[float] = []
    check_every = max(interval, 60.0)  # the criteria change slowly; checking each minute is enough here
    next_check = t0 + c["min"]
    while True:
        plant.advance_to(plant.t + interval)
        times.append(plant.t)
        temps.append(plant.die_c if use_dut else plant.air_c)
        elapsed = plant.t - t0
        if elapsed >= c["max"]:
            return elapsed
        if plant.t < next_check:
            continue
        next_check = plant.t + check_every
        if criterion_met(step.mode, c, np.array(times), np.array(temps), elapsed) is not None:
            return elapsed


def step_durations(plan: Plan, bench: dict, start_c: float = 23.0) -> list[float]:
    """Expected bench time of each step."""
    interval = float(bench["engine"]["monitor_interval"])
    accel = plan.settings["table"]["acceleration_dps2"]
    plant = _plant(bench, start_c)
    out: list[float] = []
    rate = 0.0
    powered = False
    for s in plan.steps:
        if isinstance(s, SetTemperature):
            d = _reach(plant, s, interval)
        elif isinstance(s, Soak):
            d = _soak(plant, s, interval, powered)
            powered = plant.powered
        elif isinstance(s, DutPower):
            powered = s.on
            plant.powered = s.on
            d = 0.0
        elif isinstance(s, Dwell):
            d = abs(s.rate_dps - rate) / accel + s.settle_s + s.dwell_s
            rate = s.rate_dps
            plant.advance_to(plant.t + d)
        elif isinstance(s, Stand):
            d = s.duration_s
            plant.advance_to(plant.t + d)
        else:  # table stop
            d = abs(rate) / accel
            rate = 0.0
            plant.advance_to(plant.t + d)
        out.append(float(d))
    return out


def estimate(plan: Plan, bench: dict, start_c: float = 23.0) -> dict:
    durations = step_durations(plan, bench, start_c)
    rate_hz = plan.settings["sample_rate_hz"]
    sampled_s = sum(d for s, d in zip(plan.steps, durations) if isinstance(s, Dwell) and s.record)
    samples = int(sampled_s * rate_hz)
    return {
        "duration_s": sum(durations),
        "step_durations_s": durations,
        "samples": samples,
        "store_bytes": samples * BYTES_PER_SAMPLE,
    }
