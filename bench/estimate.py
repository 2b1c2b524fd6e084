"""Campaign duration model, shared by ``bench plan`` and the live display's ETA.

Chamber: rate-limited first-order approach (ramp at the heat/cool limit until the error is
rate·τ, then exponential to the tolerance). Soaks: fixed time, or for stability criteria the time
for a first-order DUT mount to come within the band, bounded by min/max. Dwells: acceleration,
settle and dwell.
"""

from __future__ import annotations

import math

from bench.procedure import Dwell, Plan, SetTemperature, Soak, Stand

BYTES_PER_SAMPLE = 12  # seq (4) + 4 channels × 2 bytes in the run store


def reach_time_s(t_from: float, t_to: float, limits: dict, tolerance_c: float) -> float:
    err = abs(t_to - t_from)
    if err <= tolerance_c:
        return 0.0
    rate = (limits["heat_rate_c_per_min"] if t_to > t_from else limits["cool_rate_c_per_min"]) / 60.0
    tau = limits["settle_tau_s"]
    knee = rate * tau
    if err <= knee:
        return tau * math.log(err / tolerance_c)
    return (err - knee) / rate + tau * math.log(max(knee / tolerance_c, 1.0))


def soak_time_s(step: Soak, step_error_c: float, dut_tau_s: float) -> float:
    if step.mode == "fixed":
        return float(step.duration_s or 0.0)
    c = step.criterion
    # a first-order mount: error e0·exp(−t/τ) inside band and slope below threshold, then the window
    e0 = max(step_error_c, c["band_c"])
    t_band = dut_tau_s * math.log(e0 / c["band_c"]) if e0 > c["band_c"] else 0.0
    slope = c["slope_c_per_min"] / 60.0
    t_slope = dut_tau_s * math.log(max(e0 / (slope * dut_tau_s), 1.0))
    t = max(t_band, t_slope)
    if step.mode == "adaptive":
        t = dut_tau_s * math.log(max(e0 / c["residual_c"], 1.0)) + min(c["window"], 3 * dut_tau_s) / 3
    else:
        t += c["window"]
    return min(max(t, c["min"]), c["max"])


def step_durations(plan: Plan, bench: dict, start_c: float = 23.0) -> list[float]:
    """Expected bench time of each step."""
    limits = bench["chamber"]["limits"]
    dut_tau = bench["engine"]["dut_thermal_tau_s"]
    accel = plan.settings["table"]["acceleration_dps2"]
    out: list[float] = []
    temp = start_c
    last_error = 0.0
    rate = 0.0
    for s in plan.steps:
        if isinstance(s, SetTemperature):
            d = reach_time_s(temp, s.temperature_c, limits, s.tolerance_c)
            last_error = abs(s.temperature_c - temp)
            temp = s.temperature_c
        elif isinstance(s, Soak):
            d = soak_time_s(s, last_error * math.exp(-reach_time_seconds_guard(out) / dut_tau), dut_tau)
        elif isinstance(s, Dwell):
            d = abs(s.rate_dps - rate) / accel + s.settle_s + s.dwell_s
            rate = s.rate_dps
        elif isinstance(s, Stand):
            d = s.duration_s
        else:
            if s.kind == "table_stop":
                d = abs(rate) / accel
                rate = 0.0
            else:
                d = 0.0
        out.append(d)
    return out


def reach_time_seconds_guard(durations: list[float]) -> float:
    """Time the DUT has had to follow the chamber during the preceding ramp (the last step)."""
    return durations[-1] if durations else 0.0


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
