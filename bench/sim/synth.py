"""In-process recording synthesis: the simulated bench's physics walked through a plan, no transports.

The samples come from the very models the doubles use (``ThermalPlant``, ``TableDynamics``,
``DutModel``), so an effect switched on in a sim config shows here exactly as it would in a dry
run through the drivers; what is skipped is the wire, the engine's polling and the run store. It
exists for what needs many campaigns quickly: the diagnosis proof suite, the null-recording
false-positive rate, and the in-process baseline of the benchmarks.

Timing follows the engine: the table accelerates at the procedure's limit, samples are recorded
from each dwell's rate command to its end (``in_dwell`` from the settle's end), the chamber must
come within tolerance before a fixed soak starts. Only fixed soaks are supported. A soak with the
DUT powered (``soak.power_dut``) is recorded as the engine records it: every sample of the soak,
at zero rate, ``in_dwell`` 0 and ``soak`` 1 (the column is present only when there are such samples).
"""

from __future__ import annotations

import numpy as np

from bench.config.procedure import Dwell, Plan
from bench.config.simconfig import SimConfig
from bench.control.steps import handler_for
from bench.data.recording import Recording
from bench.physics.model import AdcSpec, TableDynamics, TempSensorSpec, ThermalPlant
from drivers.daq.sim import dut_model_from_config

REACH_POLL_S = 10.0


def synthesize(plan: Plan, config: SimConfig, seed: int | None = None) -> Recording:
    """The recording a dry run of ``plan`` on a simulator with ``config`` would produce."""
    seeds = np.random.SeedSequence(config.seed if seed is None else seed).spawn(3)
    plant = ThermalPlant(config.thermal)
    table = TableDynamics(config.table)

    model = dut_model_from_config(
        config, plant, table, np.random.default_rng(seeds[1]), config.daq_channels or max(2, *plan.channels)
    )
    adc, sensor = AdcSpec(), TempSensorSpec()
    rate_hz = float(plan.settings["sample_rate_hz"])
    acc = float(plan.settings["table"]["acceleration_dps2"])
    channels = plan.channels
    out: dict[str, list[np.ndarray]] = {
        k: []
        for k in (
            "time_s",
            "chamber_setpoint_c",
            "chamber_temp_c",
            "rate_cmd_dps",
            "gyro_mv",
            "gyro_temp_c",
            "dut",
            "in_dwell",
            "step",
            "soak",
        )
    }
    synth = Synthesis(plant, table, model, adc, sensor, rate_hz, acc, channels, out)

    for step in plan.steps:
        handler_for(step).synthesize(synth, step)
    cols = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in out.items()}
    if not np.any(cols["soak"]):
        del cols["soak"]  # as the store's export: the column only when soak samples were recorded
    if len(cols["time_s"]):
        order = np.lexsort((cols["time_s"], cols["dut"]))
        cols = {k: v[order] for k, v in cols.items()}
    return Recording(cols, f"<synthesized {plan.name}, seed {config.seed if seed is None else seed}>", rate_hz)


class Synthesis:
    """The simulated bench walked by the step handlers (``bench.control.steps``): time, plant, table, DUT, samples."""

    def __init__(
        self,
        plant: ThermalPlant,
        table: TableDynamics,
        model,
        adc: AdcSpec,
        sensor: TempSensorSpec,
        rate_hz: float,
        acc: float,
        channels: tuple[int, ...],
        out: dict[str, list[np.ndarray]],
    ):
        self.plant, self.table, self.model = plant, table, model
        self.adc, self.sensor = adc, sensor
        self.rate_hz, self.acc, self.channels, self.out = rate_hz, acc, channels, out
        self.t = 0.0
        self.last_sp = plant.setpoint_c
        self.stream_t0 = 0.0
        self.rate_now = 0.0
        self.powered = False

    def advance(self, seconds: float) -> None:
        self.t = _advance(self.plant, self.t, seconds)

    def reach(self, temperature_c: float, tolerance_c: float, timeout_s: float) -> None:
        """Set the chamber; poll until the air is within tolerance (the engine's rule)."""
        plant = self.plant
        if temperature_c != self.last_sp:
            self.model.heating_branch = 1.0 if temperature_c > self.last_sp else -1.0
        self.last_sp = plant.setpoint_c = temperature_c
        start = self.t
        while abs(float(plant.air_at(np.array([self.t]))[0]) - temperature_c) > tolerance_c:
            if self.t - start > timeout_s:
                raise RuntimeError(f"chamber did not reach {temperature_c} °C")
            self.t += REACH_POLL_S
            plant.advance_to(self.t)

    def power(self, channels: tuple[int, ...]) -> None:
        """Power these channels (none: off); the stream's time origin is now."""
        self.model.power(self.t, channels)
        self.stream_t0 = self.t
        self.powered = bool(channels)

    def _times(self, t_from: float, t_to: float) -> np.ndarray:
        """The stream's sample times in [t_from, t_to) (the engine's ``seq_at`` rule)."""
        k0 = int(np.ceil((t_from - self.stream_t0) * self.rate_hz - 1e-9))
        k1 = int(np.ceil((t_to - self.stream_t0) * self.rate_hz - 1e-9))
        return self.stream_t0 + np.arange(k0, k1) / self.rate_hz

    def _emit(
        self,
        times: np.ndarray,
        raw: np.ndarray,
        setpoint_c: float,
        rate_dps: float,
        in_dwell: np.ndarray,
        step: int,
        soak: bool,
    ) -> None:
        out, n = self.out, len(times)
        for ch in self.channels:
            out["time_s"].append(times)
            out["chamber_setpoint_c"].append(np.full(n, setpoint_c))
            out["chamber_temp_c"].append(self.plant.air_at(times))
            out["rate_cmd_dps"].append(np.full(n, rate_dps))
            out["gyro_mv"].append(self.adc.to_mv(raw[:, 2 * (ch - 1)]))
            out["gyro_temp_c"].append(self.sensor.to_c(self.adc.to_mv(raw[:, 2 * (ch - 1) + 1])))
            out["dut"].append(np.full(n, float(ch)))
            out["in_dwell"].append(in_dwell.astype(float))
            out["step"].append(np.full(n, float(step)))
            out["soak"].append(np.full(n, float(soak)))

    def soak(self, step) -> None:
        """A fixed soak with the DUT powered: every sample of it, at zero rate (the table at rest)."""
        end = self.t + (step.duration_s or 0.0)
        while self.t < end:
            t_to = min(self.t + 1800.0, end)  # within the plant's history buffer
            times = self._times(self.t, t_to)
            self.plant.advance_to(t_to)
            if len(times):
                raw, _power, _clip = self.model.sample(times, 1.0 / self.rate_hz)
                self._emit(times, raw, step.temperature_c, 0.0, np.zeros(len(times)), step.index, True)
            self.t = t_to

    def table_to(self, rate_dps: float) -> None:
        self.table.command(self.t, rate_dps, self.acc)
        seconds = abs(rate_dps - self.rate_now) / self.acc
        self.rate_now = rate_dps
        self.advance(seconds)

    def dwell(self, step: Dwell) -> None:
        """Samples from the rate command to the dwell's end (``in_dwell`` from the settle's end)."""
        plant = self.plant
        t, rate_hz = self.t, self.rate_hz
        t_cmd = t
        self.table.command(t, step.rate_dps, self.acc)
        t_dwell = t + abs(step.rate_dps - self.rate_now) / self.acc + step.settle_s
        t_end = t_dwell + step.dwell_s
        self.rate_now = step.rate_dps
        times = self._times(t_cmd, t_end)
        plant.advance_to(t_end)
        raw, _power, _clip = self.model.sample(times, 1.0 / rate_hz)
        if step.record:
            self._emit(times, raw, step.temperature_c, step.rate_dps, times >= t_dwell - 1e-9, step.index, False)
        self.t = t_end


def _advance(plant: ThermalPlant, t: float, seconds: float) -> float:
    """Advance the plant in chunks shorter than its history buffer."""
    end = t + seconds
    while t < end:
        t = min(t + 1800.0, end)
        plant.advance_to(t)
    return t
