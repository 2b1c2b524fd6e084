"""Campaign duration model, shared by ``bench plan`` and the live display's ETA.

The chamber and the DUT mount are simulated with the bench's own constants (the thermal plant of
``bench.physics.model``: ramp-limited first-order chamber, DUT die lag, self-heating while powered), on
a 1-s grid. Each step takes what it would take on that plant: a setpoint is reached when the air is
within tolerance (checked at the monitor interval, as the engine does), and a stability or
adaptive soak ends when the engine's own criteria (``bench.control.soak``) hold on the simulated DUT
temperature. Dwells take their acceleration, settle and dwell times.
"""

from __future__ import annotations

import numpy as np

from bench.config.procedure import DutPower, Dwell, Plan, Soak
from bench.control.soak import criterion_met
from bench.control.steps import handler_for
from bench.physics.model import ThermalParams, ThermalPlant

BYTES_PER_SAMPLE = 8  # seq (4) + status (4) in the run store, plus BYTES_PER_CHANNEL for each DUT recorded
BYTES_PER_CHANNEL = 4  # rate and temperature counts, 2 bytes each
# what else a store holds, measured on the smoke and paper-2014 dry runs (within 5 % of both; docs/run-store.md):
STORE_FIXED_BYTES = 45_056  # schema, meta, procedure text, the (empty) soak tables and index: 11 pages of 4 KiB
STORE_BYTES_PER_DWELL = 2_000  # its record, its step events, and the part-filled pages of its sample chunks
STORE_BYTES_PER_MONITOR_ROW = 50  # five readings and the row header


def _plant(bench: dict, start_c: float):
    lim = bench["chamber"]["limits"]
    eng = bench["engine"]
    params = ThermalParams(
        ambient_c=start_c,
        chamber_tau_s=lim["settle_tau_s"],
        heat_rate_c_per_min=lim["heat_rate_c_per_min"],
        cool_rate_c_per_min=lim["cool_rate_c_per_min"],
        die_tau_s=eng["dut_thermal_tau_s"],
        self_heating_c=eng["dut_self_heating_c"],
        self_heating_tau_s=eng["dut_self_heating_tau_s"],
    )
    return ThermalPlant(params, start_c=start_c, history_s=4 * 3600.0)


class DurationModel:
    """The bench as the estimate sees it: the thermal plant, the table's rate, the DUT power.

    The step handlers (``bench.control.steps``) say what each step does to it and how long that takes.
    """

    def __init__(self, plan: Plan, bench: dict, start_c: float):
        self.interval = float(bench["engine"]["monitor_interval"])
        self.accel = plan.settings["table"]["acceleration_dps2"]
        self.plant = _plant(bench, start_c)
        self.rate = 0.0
        self.powered = False

    def advance(self, seconds: float) -> None:
        self.plant.advance_to(self.plant.t + seconds)

    def reach(self, temperature_c: float, tolerance_c: float, timeout_s: float) -> float:
        """Set the chamber and wait (checked at the monitor interval) until the air is within tolerance."""
        plant = self.plant
        plant.setpoint_c = temperature_c
        t0 = plant.t
        while abs(plant.air_c - temperature_c) > tolerance_c and plant.t - t0 < timeout_s:
            plant.advance_to(plant.t + self.interval)
        return plant.t - t0

    def power(self, on: bool) -> None:
        self.powered = on
        self.plant.powered = on

    def table_to(self, rate_dps: float) -> float:
        """Seconds to accelerate to ``rate_dps``; the table is there afterwards."""
        d = abs(rate_dps - self.rate) / self.accel
        self.rate = rate_dps
        return d

    def soak(self, step: Soak) -> float:
        """A fixed soak's time, or when the engine's own criterion (``bench.control.soak``) holds on the plant."""
        plant = self.plant
        if step.mode == "fixed":
            plant.advance_to(plant.t + (step.duration_s or 0.0))
            return float(step.duration_s or 0.0)

        c = step.criterion
        use_dut = c["signal"] == "dut"
        plant.powered = self.powered or use_dut
        self.powered = plant.powered
        t0 = plant.t
        times: list[float] = []
        temps: list[float] = []
        check_every = max(self.interval, 60.0)  # the criteria change slowly; checking each minute is enough here
        next_check = t0 + c["min"]
        while True:
            plant.advance_to(plant.t + self.interval)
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
    model = DurationModel(plan, bench, start_c)
    return [float(handler_for(s).duration(model, s)) for s in plan.steps]


def estimate(plan: Plan, bench: dict, start_c: float = 23.0) -> dict:
    durations = step_durations(plan, bench, start_c)
    rate_hz = plan.settings["sample_rate_hz"]
    sampled_s = sum(d for s, d in zip(plan.steps, durations, strict=True) if isinstance(s, Dwell) and s.record)
    sampled_s += sum(
        d
        for prev, s, d in zip(plan.steps, plan.steps[1:], durations[1:], strict=False)  # powered soaks are recorded
        if isinstance(s, Soak) and s.mode == "fixed" and isinstance(prev, DutPower) and prev.on
    )
    samples = int(sampled_s * rate_hz)
    return {
        "duration_s": sum(durations),
        "step_durations_s": durations,
        "samples": samples,
        "store_bytes": expected_store_bytes(
            samples,
            len(plan.recorded_dwells),
            sum(durations),
            float(bench["engine"]["monitor_interval"]),
            len(plan.channels),
        ),
    }


def expected_store_bytes(
    samples: int, dwells: int, duration_s: float, monitor_interval_s: float, channels: int = 1
) -> int:
    """The run store's size at the end of a run of ``channels`` DUTs: what ``RunStore.size_bytes`` then reports."""
    monitor_rows = duration_s / monitor_interval_s if monitor_interval_s > 0 else 0.0
    return int(
        STORE_FIXED_BYTES
        + samples * (BYTES_PER_SAMPLE + BYTES_PER_CHANNEL * channels)
        + dwells * STORE_BYTES_PER_DWELL
        + monitor_rows * STORE_BYTES_PER_MONITOR_ROW
    )
