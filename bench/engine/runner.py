"""The engine's runner: runs a compiled plan through the drivers. It alone owns timing, I/O,
progress and interruption, and every exit path runs the safe-state sequence.

Requests (``bench.states.Request``): ``stop`` finishes the current dwell and then goes safe;
``abort`` goes safe at once; ``pause`` holds between steps (the chamber keeps regulating) until
``resume``. Interlocks (``bench.engine.interlocks``) are installed on the engine and checked by its
monitor (``bench.engine.monitor``) at every tick.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Callable


from bench.clock import Clock
from bench.engine.interlocks import default_interlocks
from bench.engine.monitor import Interrupted, Monitor, Redo
from bench.engine.progress import Eta, Progress
from bench.errors import BenchError, InstrumentError, SafetyTrip
from bench.estimate import step_durations
from bench.instruments import Instruments
from bench.procedure import DutPower, Dwell, Plan, SetTemperature, Soak, Stand, Step, TableStop
from bench.safestate import SafeStateOutcome, apply_safe_state
from bench.states import EventKind, Phase, Request, RunStatus
from bench.store import DwellRecord, RunStore


class Engine(Monitor):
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
        self.request: Request | None = None
        self._pause = threading.Event()
        self.progress = Progress(steps=len(plan.steps), dwells_total=len(plan.dwells))
        self.eta = Eta(step_durations(plan, bench), clock.now())
        self._step_t0 = clock.now()
        self._wall0 = time.monotonic()
        self._bench0 = clock.now()
        self.setpoint: float | None = None
        self.setpoint_reached = False
        self.current_rate: float | None = None
        self.stream_t0: float | None = None
        self.power_on_t: float = 0.0
        self.streaming = False
        self.faults = 0
        self.interlock_trips = 0
        self.last_dut_temp: float | None = None
        self._safe_done = False
        self.safe_outcome: SafeStateOutcome | None = None
        self._silent: dict = {}
        self._soak_override: dict[int, float] = {}
        self.interlocks = default_interlocks(self.settings, bench)

    # -- requests from outside (signals, UI) ------------------------------------------------------
    def request_stop(self) -> None:
        self.request = self.request or Request.STOP

    def request_abort(self) -> None:
        self.request = Request.ABORT

    def pause(self) -> None:
        self._pause.set()

    def resume(self) -> None:
        self._pause.clear()

    # -- logging -------------------------------------------------------------------------------
    def log(self, kind: EventKind, message: str, step: int | None = None, **ctx) -> None:
        self.store.event(self.clock.now(), kind, message, step, **ctx)
        self.progress.last_message = message

    def on_fault(self, kind: str, message: str) -> None:
        """Drivers report every transient communication fault here (retried by the driver)."""
        self.faults += 1
        self.progress.faults = self.faults
        self.store.event(self.clock.now(), EventKind.FAULT, message, self.progress.step, fault=kind)

    # -- main loop -----------------------------------------------------------------------------
    def run(self) -> RunStatus:
        """Run every step not yet done; return the final status (completed, stopped, aborted, failed)."""
        done = self.store.steps_done()
        status = RunStatus.FAILED
        message = ""
        try:
            self._arm_watchdogs()
            self._prepare_resume(done)
            for step in self.plan.steps:
                if step.index in done:
                    if isinstance(step, Dwell):
                        self.progress.dwells_done += 1
                    self.eta.skip(step.index)
                    continue
                self.check_requests(between_steps=True)
                self._run_step(step)
                if not isinstance(step, Dwell):
                    self.store.mark_step_done(step.index, step.kind, self.clock.now())
            status = RunStatus.COMPLETED
        except Interrupted as exc:
            status = RunStatus.STOPPED if exc.kind is Request.STOP else RunStatus.ABORTED
            message = f"{exc.kind.value} requested"
        except SafetyTrip as exc:
            status = RunStatus.ABORTED
            message = str(exc)
            self.log(EventKind.INTERLOCK, message, self.progress.step)
        except BenchError as exc:
            status = RunStatus.FAILED
            message = str(exc)
            self.log(EventKind.ERROR, message, self.progress.step)
        except KeyboardInterrupt:
            status = RunStatus.ABORTED
            message = "interrupted"
        except Exception as exc:  # an engine bug must still leave the hardware safe
            status = RunStatus.FAILED
            message = f"internal error: {type(exc).__name__}: {exc}"
            self.log(EventKind.ERROR, message, self.progress.step)
            raise
        finally:
            self.safe_state()
            if not self.safe_outcome.verified:  # an alarm, not an ending: the guardian takes over
                self.store.set_meta("status_before_alarm", status)
                status = RunStatus.UNSAFE
                message = f"safe state NOT verified ({self.safe_outcome.summary()})" + (f"; {message}" if message else "")
            self.store.set_meta("status", status)
            self.store.set_meta("status_message", message)
            self.store.set_meta("t_bench_end", self.clock.now())
            self.progress.state = status
            self.progress.last_message = message or status
            self.publish()
        return status

    def _prepare_resume(self, done: dict) -> None:
        if not done:
            self.log(EventKind.RUN_START, f"run of {self.plan.name} started", None, steps=len(self.plan.steps))
            return
        pending = [s for s in self.plan.steps if s.index not in done]
        if not pending:
            return
        first = pending[0]
        self.log(EventKind.RESUME, f"resuming at step {first.index} ({first.kind})", first.index, steps_done=len(done))
        # a stage interrupted after its soak: re-enter it (temperature, re-soak by rule, power, stream)
        if isinstance(first, Soak) and first.mode == "fixed" and first.index - 1 in done:
            from bench.resume import remaining_soak_seconds

            set_t = self.plan.steps[first.index - 1]
            pv0 = self.read("chamber", self.inst.chamber.temperature)
            left = remaining_soak_seconds(self.store, first, self.settings, set_t.temperature_c, pv0)
            self._set_temperature(set_t)
            self._soak_override[first.index] = left
            self.log(EventKind.RESOAK, f"soak at {first.temperature_c} °C was interrupted: {left:.0f} s of "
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
            self.log(EventKind.RESOAK, f"re-soak {resoak:.0f} s at {set_t.temperature_c} °C before resuming", first.index,
                     seconds=resoak)
            self.wait(resoak, "re-soak")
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
        self.progress.state = Phase.RUNNING
        self.store.event(self.clock.now(), EventKind.STEP_START, self.progress.step_text, step.index)
        self.publish()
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
            self.wait(step.duration_s, "stand")
        self.store.event(self.clock.now(), EventKind.STEP_END, self.progress.step_text, step.index)

    # -- steps ---------------------------------------------------------------------------------
    def _set_temperature(self, step: SetTemperature) -> None:
        self.setpoint = step.temperature_c
        self.setpoint_reached = False
        self.command("chamber", lambda: self.inst.chamber.set_setpoint(step.temperature_c))
        start = self.clock.now()
        while True:
            pv = self.monitor()
            if pv is not None and abs(pv - step.temperature_c) <= step.tolerance_c:
                break
            if self.clock.now() - start > step.timeout_s:
                raise SafetyTrip(f"chamber did not reach {step.temperature_c} °C within {step.timeout_s / 60:.0f} min "
                                 f"(at {pv} °C): check cooling/heating")
            self.sleep(self.monitor_interval)
        self.setpoint_reached = True
        self.log(EventKind.SETPOINT_REACHED, f"chamber at {pv:.2f} °C (setpoint {step.temperature_c} °C)", step.index,
                 seconds=self.clock.now() - start)

    def _soak(self, step: Soak) -> None:
        if step.mode == "fixed":
            self.wait(self._soak_override.pop(step.index, step.duration_s or 0.0), "soak")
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
            self.log(EventKind.DUT_POWER, f"DUT channel(s) {list(step.channels)} powered, streaming at "
                                  f"{self.settings['sample_rate_hz']} Hz", step.index)
        else:
            self._stop_stream()
            daq.set_power(False, False)
            self.dut_powered_since = None
            self.log(EventKind.DUT_POWER, "DUT power off", step.index)

    def _stop_stream(self) -> None:
        if self.streaming:
            self.inst.daq.stop()
            self.streaming = False

    def _table_stop(self) -> None:
        tbl = self.inst.table
        tbl.stop()
        acc = self.settings["table"]["acceleration_dps2"]
        tbl.wait_at_rate(0.0, self.settings["table"]["rate_tolerance_dps"], self.settings["table"]["at_rate_timeout"],
                         self.sleep, self.clock.now, acc)
        self.current_rate = 0.0

    def _dwell_with_policy(self, step: Dwell) -> None:
        policy = self.settings["policy"]
        for attempt in range(policy["remeasure_attempts"] + 1):
            try:
                lost = self._dwell(step, attempt)
            except Redo as exc:
                self.log(EventKind.REDO, f"dwell {step.rate_dps:+g} °/s at {step.temperature_c} °C redone: {exc}", step.index,
                         attempt=attempt)
                continue
            if lost is None:
                return
            self.log(EventKind.REMEASURE, f"dwell lost {lost} frames (> {policy['max_lost_frames_per_dwell']}): re-measuring",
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
                         self.settings["table"]["at_rate_timeout"], self.sleep, self.clock.now, acc)
        t_at_rate = self.clock.now()
        pv_start = self.monitor(check_rate=True)
        self.wait(step.settle_s, "settle", check_rate=True)
        t_dwell_start = self.clock.now()
        self.wait(step.dwell_s, "dwell", check_rate=True)
        t_end = self.clock.now()
        pv_end = self.monitor(check_rate=True)
        rate_meas = tbl.rate()
        seq_from, seq_to = self._seq_at(t_command), self._seq_at(t_end) - 1  # samples in [t_command, t_end)
        block = self.inst.daq.collect(seq_from, seq_to)
        mask = sum(1 << (c - 1) for c in self.plan.channels)
        self.check_samples(block)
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

    # -- safe state ------------------------------------------------------------------------------
    def safe_state(self) -> None:
        """Table stopped, DUT unpowered, chamber at the safe setpoint, each verified by read-back."""
        if self._safe_done:
            return
        outcome = apply_safe_state(self.inst, self.bench, self.settings, self.clock.sleep, self.clock.now)
        self.safe_outcome = outcome
        self.streaming = False
        self._safe_done = True
        self.log(EventKind.SAFE_STATE, "safe state " + outcome.summary(), None, **outcome.context())
        if not outcome.verified:
            self.log(EventKind.SAFE_STATE_ALARM, "ALARM: the bench is NOT verified safe: " + outcome.summary(), None)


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
