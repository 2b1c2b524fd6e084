"""The engine: runs a compiled plan through the drivers. It alone owns timing, I/O, progress and
interruption, and every exit path runs the safe-state sequence.

Requests: ``stop`` finishes the current dwell and then goes safe; ``abort`` goes safe at once;
``pause`` holds between steps (the chamber keeps regulating) until ``resume``. Interlocks
(suspenders) are checked at every monitor tick and trip to pause or abort by procedure policy.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from bench.clock import Clock
from bench.errors import BenchError, InstrumentError, SafetyTrip
from bench.estimate import step_durations
from bench.instruments import Instruments
from bench.procedure import DutPower, Dwell, Plan, SetTemperature, Soak, Stand, Step, TableStop
from bench.safestate import apply_safe_state
from bench.store import DwellRecord, RunStore


STUCK_SAMPLES = 200  # identical temperature readings in one dwell that mean a stuck sensor


class Interrupted(Exception):
    """A stop or abort request reached a wait."""

    def __init__(self, kind: str):
        self.kind = kind
        super().__init__(kind)


class Redo(Exception):
    """The current dwell must be measured again (pause interlock cleared, too many lost frames)."""


@dataclass
class Progress:
    """What the display shows; updated by the engine."""

    step: int = 0
    steps: int = 0
    step_text: str = ""
    t_bench: float = 0.0
    eta_bench_s: float = 0.0
    elapsed_wall_s: float = 0.0
    eta_wall_s: float | None = None
    chamber_pv_c: float | None = None
    chamber_sp_c: float | None = None
    table_rate_dps: float | None = None
    dut_temp_c: float | None = None
    dwells_done: int = 0
    dwells_total: int = 0
    faults: int = 0
    state: str = "starting"
    last_message: str = ""


class Engine:
    """Runs one plan against one set of instruments, writing one run store."""

    def __init__(self, plan: Plan, bench: dict, clock: Clock, store: RunStore, instruments: Instruments,
                 on_progress: Callable[[Progress], None] | None = None):
        self.plan = plan
        self.bench = bench
        self.clock = clock
        self.store = store
        self.inst = instruments
        self.on_progress = on_progress or (lambda p: None)
        self.settings = plan.settings
        self.monitor_interval = bench["engine"]["monitor_interval"]
        self.request: str | None = None
        self._pause = threading.Event()
        self.progress = Progress(steps=len(plan.steps), dwells_total=len(plan.dwells))
        self._durations = step_durations(plan, bench)
        # expected time left after each step (the ETA), summed once instead of at every publish
        tail = np.cumsum(np.asarray(self._durations[::-1], dtype=float))[::-1]
        self._remaining_after = [float(x) for x in tail[1:]] + [0.0]
        self._total_expected = float(tail[0]) if len(tail) else 0.0
        self._step_t0 = clock.now()
        self._skipped_expected = 0.0  # expected time of steps already done before a resume
        self._wall0 = time.monotonic()
        self._bench0 = clock.now()
        self.setpoint: float | None = None
        self.setpoint_reached = False
        self.current_rate: float | None = None
        self.stream_t0: float | None = None
        self.power_on_t: float = 0.0
        self.streaming = False
        self.faults = 0
        self.last_dut_temp: float | None = None
        self._safe_done = False
        self._silent_since: dict[str, float] = {}
        self._soak_override: dict[int, float] = {}

    # -- requests from outside (signals, UI) ------------------------------------------------------
    def request_stop(self) -> None:
        self.request = self.request or "stop"

    def request_abort(self) -> None:
        self.request = "abort"

    def pause(self) -> None:
        self._pause.set()

    def resume(self) -> None:
        self._pause.clear()

    # -- logging -------------------------------------------------------------------------------
    def log(self, kind: str, message: str, step: int | None = None, **ctx) -> None:
        self.store.event(self.clock.now(), kind, message, step, **ctx)
        self.progress.last_message = message

    def on_fault(self, kind: str, message: str) -> None:
        """Drivers report every transient communication fault here (retried by the driver)."""
        self.faults += 1
        self.progress.faults = self.faults
        self.store.event(self.clock.now(), "fault", message, self.progress.step, fault=kind)

    # -- main loop -----------------------------------------------------------------------------
    def run(self) -> str:
        """Run every step not yet done; return the final status (completed, stopped, aborted, failed)."""
        done = self.store.steps_done()
        status = "failed"
        message = ""
        try:
            self._arm_watchdogs()
            self._prepare_resume(done)
            for step in self.plan.steps:
                if step.index in done:
                    if isinstance(step, Dwell):
                        self.progress.dwells_done += 1
                    self._skipped_expected += self._durations[step.index]
                    continue
                self._check_requests(between_steps=True)
                self._run_step(step)
                if not isinstance(step, Dwell):
                    self.store.mark_step_done(step.index, step.kind, self.clock.now())
            status = "completed"
        except Interrupted as exc:
            status = "stopped" if exc.kind == "stop" else "aborted"
            message = f"{exc.kind} requested"
        except SafetyTrip as exc:
            status = "aborted"
            message = str(exc)
            self.log("interlock", message, self.progress.step)
        except BenchError as exc:
            status = "failed"
            message = str(exc)
            self.log("error", message, self.progress.step)
        except KeyboardInterrupt:
            status = "aborted"
            message = "interrupted"
        except Exception as exc:  # an engine bug must still leave the hardware safe
            status = "failed"
            message = f"internal error: {type(exc).__name__}: {exc}"
            self.log("error", message, self.progress.step)
            raise
        finally:
            self.safe_state()
            self.store.set_meta("status", status)
            self.store.set_meta("status_message", message)
            self.store.set_meta("t_bench_end", self.clock.now())
            self.progress.state = status
            self.progress.last_message = message or status
            self._publish()
        return status

    def _pet_watchdogs(self, table_already_asked: bool) -> None:
        """Talk to instruments with a watchdog at least once per monitor interval, so it stays quiet."""
        if self.bench["rate_table"]["watchdog"] and not table_already_asked:
            self._read("rate table", self.inst.table.status_word)
        if self.bench["daq"]["watchdog"]:
            self._read("daq", self.inst.daq.status)

    def _arm_watchdogs(self) -> None:
        wd_t = self.bench["rate_table"]["watchdog"]
        wd_d = self.bench["daq"]["watchdog"]
        if wd_t:
            self.inst.table.set_watchdog(wd_t)
        if wd_d:
            self.inst.daq.set_watchdog(int(math.ceil(wd_d)))

    def _prepare_resume(self, done: dict) -> None:
        if not done:
            self.log("run_start", f"run of {self.plan.name} started", None, steps=len(self.plan.steps))
            return
        pending = [s for s in self.plan.steps if s.index not in done]
        if not pending:
            return
        first = pending[0]
        self.log("resume", f"resuming at step {first.index} ({first.kind})", first.index, steps_done=len(done))
        # a stage interrupted after its soak: re-enter it (temperature, re-soak by rule, power, stream)
        if isinstance(first, Soak) and first.mode == "fixed" and first.index - 1 in done:
            from bench.resume import remaining_soak_seconds

            set_t = self.plan.steps[first.index - 1]
            pv0 = self._read("chamber", self.inst.chamber.temperature)
            left = remaining_soak_seconds(self.store, first, self.settings, set_t.temperature_c, pv0)
            self._set_temperature(set_t)
            self._soak_override[first.index] = left
            self.log("resoak", f"soak at {first.temperature_c} °C was interrupted: {left:.0f} s of "
                               f"{first.duration_s:.0f} s still to soak", first.index, seconds=left)
            return
        stage_steps = self._stage_of(first)
        if stage_steps is None:
            return
        set_t, soak, power = stage_steps
        if first.index > power.index:
            from bench.resume import resoak_seconds

            pv0 = self.inst.chamber.temperature()
            self.setpoint = set_t.temperature_c
            self._set_temperature(set_t)
            resoak = resoak_seconds(self.store, soak, self.clock.now(), self.settings, pv0, set_t.temperature_c)
            self.log("resoak", f"re-soak {resoak:.0f} s at {set_t.temperature_c} °C before resuming", first.index,
                     seconds=resoak)
            self._wait(resoak, "re-soak")
            self._power(DutPower(power.index, True, power.channels))

    def _stage_of(self, step: Step):
        set_t = soak = power = None
        for s in self.plan.steps[: step.index + 1]:
            if isinstance(s, SetTemperature):
                set_t, soak, power = s, None, None
            elif isinstance(s, Soak):
                soak = s
            elif isinstance(s, DutPower):
                power = s if s.on else None
        if set_t is None or soak is None or power is None:
            return None
        return set_t, soak, power

    def _run_step(self, step: Step) -> None:
        self._step_t0 = self.clock.now()
        self.progress.step = step.index
        self.progress.step_text = describe(step)
        self.progress.state = "running"
        self.store.event(self.clock.now(), "step_start", self.progress.step_text, step.index)
        self._publish()
        if isinstance(step, SetTemperature):
            self._set_temperature(step)
        elif isinstance(step, Soak):
            self._soak(step)
        elif isinstance(step, DutPower):
            self._power(step)
        elif isinstance(step, Dwell):
            self._dwell_with_policy(step)
        elif isinstance(step, TableStop):
            self._table_stop()
        elif isinstance(step, Stand):
            self._wait(step.duration_s, "stand")
        self.store.event(self.clock.now(), "step_end", self.progress.step_text, step.index)

    # -- steps ---------------------------------------------------------------------------------
    def _set_temperature(self, step: SetTemperature) -> None:
        self.setpoint = step.temperature_c
        self.setpoint_reached = False
        self._command("chamber", lambda: self.inst.chamber.set_setpoint(step.temperature_c))
        start = self.clock.now()
        while True:
            pv = self._monitor()
            if pv is not None and abs(pv - step.temperature_c) <= step.tolerance_c:
                break
            if self.clock.now() - start > step.timeout_s:
                raise SafetyTrip(f"chamber did not reach {step.temperature_c} °C within {step.timeout_s / 60:.0f} min "
                                 f"(at {pv} °C): check cooling/heating")
            self._sleep(self.monitor_interval)
        self.setpoint_reached = True
        self.log("setpoint_reached", f"chamber at {pv:.2f} °C (setpoint {step.temperature_c} °C)", step.index,
                 seconds=self.clock.now() - start)

    def _soak(self, step: Soak) -> None:
        if step.mode == "fixed":
            self._wait(self._soak_override.pop(step.index, step.duration_s or 0.0), "soak")
            return
        from bench.soak import run_stability_soak

        run_stability_soak(self, step)

    def _power(self, step: DutPower) -> None:
        daq = self.inst.daq
        if step.on:
            daq.set_sample_rate(self.settings["sample_rate_hz"])
            mask = [c in step.channels for c in (1, 2)]
            daq.set_power(*mask)
            since = getattr(self, "dut_powered_since", None)
            self.power_on_t = since if since is not None else self.clock.now()
            self.dut_powered_since = self.power_on_t
            daq.start()
            self.stream_t0 = self.clock.now()
            self.streaming = True
            self.log("dut_power", f"DUT channel(s) {list(step.channels)} powered, streaming at "
                                  f"{self.settings['sample_rate_hz']} Hz", step.index)
        else:
            self._stop_stream()
            daq.set_power(False, False)
            self.dut_powered_since = None
            self.log("dut_power", "DUT power off", step.index)

    def _stop_stream(self) -> None:
        if self.streaming:
            self.inst.daq.stop()
            self.streaming = False

    def _table_stop(self) -> None:
        tbl = self.inst.table
        tbl.stop()
        acc = self.settings["table"]["acceleration_dps2"]
        tbl.wait_at_rate(0.0, self.settings["table"]["rate_tolerance_dps"], self.settings["table"]["at_rate_timeout"],
                         self._sleep, self.clock.now, acc)
        self.current_rate = 0.0

    def _dwell_with_policy(self, step: Dwell) -> None:
        policy = self.settings["policy"]
        for attempt in range(policy["remeasure_attempts"] + 1):
            try:
                lost = self._dwell(step, attempt)
            except Redo as exc:
                self.log("redo", f"dwell {step.rate_dps:+g} °/s at {step.temperature_c} °C redone: {exc}", step.index,
                         attempt=attempt)
                continue
            if lost is None:
                return
            self.log("remeasure", f"dwell lost {lost} frames (> {policy['max_lost_frames_per_dwell']}): re-measuring",
                     step.index, attempt=attempt, lost=lost)
        raise SafetyTrip(f"dwell at {step.rate_dps:+g} °/s, {step.temperature_c} °C failed "
                         f"{policy['remeasure_attempts'] + 1} times")

    def _seq_at(self, t: float) -> int:
        return int(math.ceil((t - self.stream_t0) * self.settings["sample_rate_hz"] - 1e-9))

    def _dwell(self, step: Dwell, attempt: int) -> int | None:
        """Measure one dwell; return None when stored, or the lost-frame count when it must be redone."""
        if not self.streaming:
            raise InstrumentError("daq", "dwell requested while the DAQ is not streaming")
        tbl = self.inst.table
        t_command = self.clock.now()
        acc = self.settings["table"]["acceleration_dps2"]
        if self.current_rate is None:
            tbl.servo(True)
            tbl.set_acceleration(acc)
        tbl.run(step.rate_dps)
        self.current_rate = step.rate_dps
        tbl.wait_at_rate(step.rate_dps, self.settings["table"]["rate_tolerance_dps"],
                         self.settings["table"]["at_rate_timeout"], self._sleep, self.clock.now, acc)
        t_at_rate = self.clock.now()
        pv_start = self._monitor(check_rate=True)
        self._wait(step.settle_s, "settle", check_rate=True)
        t_dwell_start = self.clock.now()
        self._wait(step.dwell_s, "dwell", check_rate=True)
        t_end = self.clock.now()
        pv_end = self._monitor(check_rate=True)
        rate_meas = tbl.rate()
        seq_from, seq_to = self._seq_at(t_command), self._seq_at(t_end) - 1  # samples in [t_command, t_end)
        block = self.inst.daq.collect(seq_from, seq_to)
        mask = sum(1 << (c - 1) for c in self.plan.channels)
        if len(block.seq):
            temps = block.temp_c(self.plan.channels[0])
            self.last_dut_temp = float(np.median(temps[-50:]))
            self._check_dut_temperature()
            self._check_sensor_alive(block)
        policy = self.settings["policy"]
        if block.lost > policy["max_lost_frames_per_dwell"] and attempt < policy["remeasure_attempts"]:
            return block.lost
        clipped = sum(block.clipped(c) for c in self.plan.channels)
        flags = []
        if block.lost:
            flags.append(f"lost:{block.lost}")
        if clipped:
            flags.append(f"clipped:{clipped}")
        if not step.record:
            flags.append("not_recorded")
        rec = DwellRecord(step.index, step.stage, attempt, step.temperature_c, step.rate_dps, mask, t_command, t_at_rate,
                          t_dwell_start, t_end, self.stream_t0, float(self.settings["sample_rate_hz"]), seq_from, seq_to,
                          len(block.seq), block.lost, clipped, self.power_on_t, pv_start, pv_end, rate_meas, ",".join(flags))
        if step.record:
            self.store.add_dwell(rec, block.seq, block.raw, block.status)
        else:
            self.store.add_dwell(rec, block.seq[:0], block.raw[:0], block.status[:0])
        self.inst.daq.discard_before(seq_to + 1)
        self.progress.dwells_done += 1
        return None

    # -- waiting, monitoring, interlocks -----------------------------------------------------------
    def _sleep(self, seconds: float) -> None:
        self.clock.sleep(seconds)
        self.progress.t_bench = self.clock.now()

    def _wait(self, seconds: float, phase: str, check_rate: bool = False) -> None:
        end = self.clock.now() + seconds
        while True:
            remaining = end - self.clock.now()
            if remaining <= 1e-9:
                return
            self._sleep(min(remaining, self.monitor_interval))
            self._monitor(check_rate=check_rate)
            self._check_requests(between_steps=False)

    def _command(self, instrument: str, action: Callable[[], object]) -> object:
        """A command that must get through: retried on the bench clock until the comm-loss time-out."""
        while True:
            try:
                result = action()
            except InstrumentError as exc:
                self._note_silence(instrument, exc)  # trips once the outage exceeds the comm-loss time-out
                self._sleep(self.monitor_interval)
                continue
            self._note_answer(instrument)
            return result

    def _read(self, instrument: str, read: Callable[[], float]) -> float | None:
        """One monitored reading; a silent instrument is tolerated up to the comm-loss time-out.

        The driver has already retried with backoff. Until the instrument has been silent for
        ``interlocks.comm_loss`` of bench time the engine carries on (the outage is logged once, and
        the interlocks that need the value skip it); beyond that the comm-loss interlock trips.
        """
        try:
            value = read()
        except InstrumentError as exc:
            self._note_silence(instrument, exc)
            return None
        self._note_answer(instrument)
        return value

    def _note_silence(self, instrument: str, exc: Exception) -> None:
        now = self.clock.now()
        since = self._silent_since.setdefault(instrument, now)
        limit = self.settings["interlocks"]["comm_loss"]
        if since == now:
            self.log("comm_loss", f"{instrument} not answering ({exc}); tolerated for {limit:.0f} s", self.progress.step,
                     instrument=instrument)
        if now - since >= limit:
            self._silent_since.pop(instrument, None)
            self._trip(f"comm loss: {instrument} silent for {now - since:.0f} s (limit {limit:.0f} s): {exc}")

    def _note_answer(self, instrument: str) -> None:
        since = self._silent_since.pop(instrument, None)
        if since is not None:
            self.log("comm_restored", f"{instrument} answering again after {self.clock.now() - since:.0f} s",
                     self.progress.step, instrument=instrument)

    def _monitor(self, check_rate: bool = False) -> float | None:
        """Read the instruments' state, record it, check interlocks and publish progress."""
        pv = self._read("chamber", self.inst.chamber.temperature)
        rate = self._read("rate table", self.inst.table.rate) if check_rate else self.current_rate
        self._pet_watchdogs(check_rate)
        self.progress.chamber_pv_c = pv
        self.progress.chamber_sp_c = self.setpoint
        self.progress.table_rate_dps = rate
        self.progress.dut_temp_c = self.last_dut_temp
        self.store.monitor(self.clock.now(), self.setpoint, pv, rate, self.last_dut_temp)
        if pv is not None:
            self._check_interlocks(pv, rate if check_rate else None)
        self._publish()
        return pv

    def _trip(self, reason: str) -> None:
        action = self.settings["policy"]["interlock_action"]
        self.log("interlock", reason, self.progress.step, action=action)
        if action == "abort":
            raise SafetyTrip(reason)
        raise Redo(f"interlock: {reason}")

    def _check_interlocks(self, pv: float, rate: float | None) -> None:
        il = self.settings["interlocks"]
        lim = self.bench["chamber"]["limits"]
        if pv < lim["min_c"] - 2.0 or pv > lim["max_c"] + 2.0:
            self._trip(f"chamber at {pv:.1f} °C outside its limits [{lim['min_c']}, {lim['max_c']}] °C")
        if self.setpoint_reached and self.setpoint is not None and abs(pv - self.setpoint) > il["chamber_deviation_c"]:
            self._trip(f"chamber at {pv:.2f} °C deviates from setpoint {self.setpoint} °C by more than "
                       f"{il['chamber_deviation_c']} °C")
        if rate is not None and self.current_rate is not None and abs(rate - self.current_rate) > il["table_rate_deviation_dps"]:
            self._trip(f"table at {rate:.3f} °/s deviates from command {self.current_rate} °/s by more than "
                       f"{il['table_rate_deviation_dps']} °/s")

    def _check_dut_temperature(self) -> None:
        il = self.settings["interlocks"]
        t = self.last_dut_temp
        if t is not None and not il["dut_temp_min_c"] <= t <= il["dut_temp_max_c"]:
            self._trip(f"DUT temperature {t:.2f} °C outside [{il['dut_temp_min_c']}, {il['dut_temp_max_c']}] °C")

    def _check_sensor_alive(self, block) -> None:
        """A real temperature output always shows noise of about an LSB; a flat line is a stuck sensor."""
        if len(block.seq) < STUCK_SAMPLES:
            return
        for ch in self.plan.channels:
            counts = block.raw[:, 2 * (ch - 1) + 1]
            if int(counts.max()) == int(counts.min()):
                self._trip(f"DUT {ch} temperature sensor stuck at {float(block.temp_c(ch)[0]):.2f} °C "
                           f"({len(counts)} identical readings)")

    def _check_requests(self, between_steps: bool) -> None:
        if self.request == "abort":
            raise Interrupted("abort")
        if self.request == "stop" and between_steps:
            raise Interrupted("stop")
        if between_steps and self._pause.is_set():
            self.log("pause", "paused by request", self.progress.step)
            self.progress.state = "paused"
            self._publish()
            while self._pause.is_set() and self.request != "abort":
                self._sleep(self.monitor_interval)
                self._monitor()
            self.log("resume", "resumed", self.progress.step)

    def _publish(self) -> None:
        p = self.progress
        p.t_bench = self.clock.now()
        p.eta_bench_s = self._eta_bench()
        p.elapsed_wall_s = time.monotonic() - self._wall0
        done_bench = p.t_bench - self._bench0
        p.eta_wall_s = p.eta_bench_s * p.elapsed_wall_s / done_bench if done_bench > 0 else None
        self.on_progress(p)

    def _eta_bench(self) -> float:
        """Bench time left: the plan's model (bench.estimate), corrected by what has been observed.

        The steps after this one are scaled by how long the steps so far took against their
        prediction (once an hour of them is in, bounded to ×0.5…×3); the current step counts what
        its prediction leaves, or nothing once it has overrun.
        """
        p = self.progress
        if p.step < 0 or p.step >= len(self._remaining_after):
            return self._total_expected if p.step < 0 else 0.0
        after = self._remaining_after[p.step]
        current_left = max(self._durations[p.step] - (p.t_bench - self._step_t0), 0.0)
        expected_before = self._total_expected - after - self._durations[p.step] - self._skipped_expected
        actual_before = self._step_t0 - self._bench0
        factor = 1.0
        if expected_before > 3600.0 and actual_before > 0:
            factor = min(max(actual_before / expected_before, 0.5), 3.0)
        return after * factor + current_left

    # -- safe state ------------------------------------------------------------------------------
    def safe_state(self) -> None:
        """Table stopped, DUT unpowered, chamber at the safe setpoint. Each action tried on its own."""
        if self._safe_done:
            return
        results = apply_safe_state(self.inst, self.bench, self.settings, self.clock.sleep, self.clock.now)
        self.streaming = False
        self._safe_done = True
        failed = {k: v for k, v in results.items() if not v.startswith("ok")}
        self.log("safe_state", "safe state: " + ("all actions ok" if not failed else
                                                  "; ".join(f"{k} {v}" for k, v in failed.items())),
                 None, **results)


def describe(step: Step) -> str:
    if isinstance(step, SetTemperature):
        return f"set chamber to {step.temperature_c:g} °C"
    if isinstance(step, Soak):
        return f"soak at {step.temperature_c:g} °C ({step.mode}" + (f", {step.duration_s / 60:g} min)" if step.duration_s else ")")
    if isinstance(step, DutPower):
        return f"DUT power {'on' if step.on else 'off'}"
    if isinstance(step, Dwell):
        return f"dwell {step.rate_dps:+g} °/s at {step.temperature_c:g} °C ({step.dwell_s / 60:g} min)"
    if isinstance(step, TableStop):
        return "stop the table"
    if isinstance(step, Stand):
        return f"stand {step.duration_s / 60:g} min"
    return step.kind
