"""In-process recording synthesis: the simulated bench's physics walked through a plan, no transports.

The samples come from the very models the doubles use (``ThermalPlant``, ``TableDynamics``,
``DutModel``), so an effect switched on in a sim config shows here exactly as it would in a dry
run through the drivers; what is skipped is the wire, the engine's polling and the run store. It
exists for what needs many campaigns quickly: the diagnosis proof suite, the null-recording
false-positive rate, and the in-process baseline of the benchmarks.

Timing follows the engine: the table accelerates at the procedure's limit, samples are recorded
from each dwell's rate command to its end (``in_dwell`` from the settle's end), the chamber must
come within tolerance before a fixed soak starts. Only fixed soaks are supported.
"""

from __future__ import annotations

import numpy as np

from bench.physics import AdcSpec, TableDynamics, TempSensorSpec, ThermalPlant
from bench.procedure import Dwell, DutPower, Plan, SetTemperature, Soak, Stand, TableStop
from bench.recording import Recording
from bench.simconfig import SimConfig

REACH_POLL_S = 10.0


def synthesize(plan: Plan, config: SimConfig, seed: int | None = None) -> Recording:
    """The recording a dry run of ``plan`` on a simulator with ``config`` would produce."""
    seeds = np.random.SeedSequence(config.seed if seed is None else seed).spawn(3)
    plant = ThermalPlant(config.thermal)
    table = TableDynamics(config.table)
    from drivers.daq.sim import dut_model_from_config

    model = dut_model_from_config(config, plant, table, np.random.default_rng(seeds[1]))
    adc, sensor = AdcSpec(), TempSensorSpec()
    rate_hz = float(plan.settings["sample_rate_hz"])
    acc = float(plan.settings["table"]["acceleration_dps2"])
    channels = plan.channels
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("time_s", "chamber_setpoint_c", "chamber_temp_c",
                                                        "rate_cmd_dps", "gyro_mv", "gyro_temp_c", "dut",
                                                        "in_dwell", "step")}
    t = 0.0
    last_sp = plant.setpoint_c
    stream_t0 = 0.0
    rate_now = 0.0
    for step in plan.steps:
        if isinstance(step, SetTemperature):
            if step.temperature_c != last_sp:
                model.heating_branch = 1.0 if step.temperature_c > last_sp else -1.0
            last_sp = plant.setpoint_c = step.temperature_c
            start = t
            while abs(float(plant.air_at(np.array([t]))[0]) - step.temperature_c) > step.tolerance_c:
                if t - start > step.timeout_s:
                    raise RuntimeError(f"chamber did not reach {step.temperature_c} °C")
                t += REACH_POLL_S
                plant.advance_to(t)
        elif isinstance(step, Soak):
            if step.mode != "fixed":
                raise ValueError("synthesize() supports fixed soaks only; run adaptive soaks through the engine")
            t = _advance(plant, t, step.duration_s or 0.0)
        elif isinstance(step, DutPower):
            mask = [c in step.channels for c in (1, 2)] if step.on else [False, False]
            model.set_power(t, *mask)
            stream_t0 = t
        elif isinstance(step, Dwell):
            t_cmd = t
            table.command(t, step.rate_dps, acc)
            t_dwell = t + abs(step.rate_dps - rate_now) / acc + step.settle_s
            t_end = t_dwell + step.dwell_s
            rate_now = step.rate_dps
            k0 = int(np.ceil((t_cmd - stream_t0) * rate_hz - 1e-9))
            k1 = int(np.ceil((t_end - stream_t0) * rate_hz - 1e-9))
            times = stream_t0 + np.arange(k0, k1) / rate_hz
            plant.advance_to(t_end)
            raw, _status = model.sample(times)
            if step.record:
                for ch in channels:
                    n = len(times)
                    out["time_s"].append(times)
                    out["chamber_setpoint_c"].append(np.full(n, step.temperature_c))
                    out["chamber_temp_c"].append(plant.air_at(times))
                    out["rate_cmd_dps"].append(np.full(n, step.rate_dps))
                    out["gyro_mv"].append(adc.to_mv(raw[:, 2 * (ch - 1)]))
                    out["gyro_temp_c"].append(sensor.to_c(adc.to_mv(raw[:, 2 * (ch - 1) + 1])))
                    out["dut"].append(np.full(n, float(ch)))
                    out["in_dwell"].append((times >= t_dwell - 1e-9).astype(float))
                    out["step"].append(np.full(n, float(step.index)))
            t = t_end
        elif isinstance(step, TableStop):
            table.command(t, 0.0, acc)
            t = _advance(plant, t, abs(rate_now) / acc)
            rate_now = 0.0
        elif isinstance(step, Stand):
            t = _advance(plant, t, step.duration_s)
    cols = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in out.items()}
    if len(cols["time_s"]):
        order = np.lexsort((cols["time_s"], cols["dut"]))
        cols = {k: v[order] for k, v in cols.items()}
    return Recording(cols, f"<synthesized {plan.name}, seed {config.seed if seed is None else seed}>", rate_hz)


def _advance(plant: ThermalPlant, t: float, seconds: float) -> float:
    """Advance the plant in chunks shorter than its history buffer."""
    end = t + seconds
    while t < end:
        t = min(t + 1800.0, end)
        plant.advance_to(t)
    return t
