"""The engine's monitor: waiting on the bench clock, reading the instruments, comm-loss tracking,
requests and the installed interlocks.

It is a part of ``Engine`` (``bench.control.engine.runner``), kept apart so that the step logic reads on
its own. Step handlers (``bench.control.engine.steps``, ``bench.control.soak``) use the public methods only:
``tick``, ``wait``, ``sleep``, ``monitor``, ``collect``, ``command``, ``read``, ``check_samples``,
``check_requests``, ``log``.

An abort is raised by the wait primitives themselves (``sleep``, ``monitor``, ``collect``, and so
everything built on them), as a RunEngine interrupts at every message: no step handler can keep
a bench running after the operator asked to stop it, whatever loop it waits in.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from bench.control.engine.interlocks import STUCK_SAMPLES, Interlock, Readings, Silence, Trip
from bench.core.errors import InstrumentError, SafetyTrip, is_comm_failure
from bench.core.states import EventKind, InterlockAction, Phase, Request


class Interrupted(Exception):
    """A stop or abort request reached a wait."""

    def __init__(self, kind: Request):
        self.kind = Request(kind)
        super().__init__(self.kind.value)


STREAM = "daq stream"  # the DAQ's frames: a DAQ that answers commands may still deliver none


class Redo(Exception):
    """The current step must be done again (an interlock cleared, too many lost frames)."""


class Guarded:
    """An instrument whose every command goes through the engine's one comm-loss path.

    ``engine.table.run(5.0)`` is ``engine.command("rate table", lambda: table.run(5.0))``: the
    driver retries with backoff, the engine keeps retrying on the bench clock while the outage is
    shorter than ``interlocks.comm_loss``, and beyond it the comm-loss interlock acts.
    """

    def __init__(self, engine: Monitor, name: str, driver: object):
        self._engine = engine
        self._name = name
        self._driver = driver

    def __getattr__(self, attr: str):
        value = getattr(self._driver, attr)
        if not callable(value):
            return value

        def call(*args, **kwargs):
            return self._engine.command(self._name, lambda: value(*args, **kwargs))

        call.__name__ = attr
        return call


class Monitor:
    """Mixin of ``Engine``: everything that happens between two step actions."""

    interlocks: list[Interlock]

    # -- interlocks ------------------------------------------------------------------------------
    def install(self, interlock: Interlock) -> Interlock:
        """Install an interlock (a suspender): it is checked from now on, with its own action."""
        self.interlocks.append(interlock)
        return interlock

    def remove(self, interlock: Interlock) -> None:
        self.interlocks.remove(interlock)

    def readings(self, **fresh) -> Readings:
        """The engine's current knowledge, with ``fresh`` values read just now."""
        r = Readings(
            t=self.clock.now(),
            setpoint_c=self.setpoint,
            setpoint_reached=self.setpoint_reached,
            table_cmd_dps=self.current_rate,
            channels=self.plan.channels,
            silent=dict(self._silent),
        )
        for k, v in fresh.items():
            setattr(r, k, v)
        return r

    def check_interlocks(self, r: Readings) -> None:
        """Evaluate every installed interlock; the first that trips acts."""
        for interlock in list(self.interlocks):
            trip = interlock.check(r)
            if trip is not None:
                self._act(trip)

    def _act(self, trip: Trip) -> None:
        self.interlock_trips += 1
        self.progress.interlock_trips = self.interlock_trips
        self.log(
            EventKind.INTERLOCK,
            trip.reason,
            self.progress.step,
            action=trip.action.value,
            interlock=trip.interlock.name,
            **trip.context,
        )
        if trip.action is InterlockAction.ABORT:
            raise SafetyTrip(trip.reason, logged=True)
        if trip.action is InterlockAction.PAUSE:
            self._hold(trip)
        raise Redo(f"interlock {trip.interlock.name}: {trip.reason}")

    def _hold(self, trip: Trip) -> None:
        """Hold until the interlock's condition clears, bounded by ``policy.pause_timeout``.

        The chamber keeps regulating and the instruments keep their state; the engine keeps reading
        them (the silent one included) every monitor interval, and an interlock whose action is abort
        still aborts. An abort request ends the hold; a condition that has not cleared in time
        aborts the run.
        """
        timeout = float(self.settings["policy"]["pause_timeout"])
        start = self.clock.now()
        self.progress.state = Phase.HELD
        self.publish()
        self._holding = True
        try:
            while True:
                self.honour_abort()
                held = self.clock.now() - start
                if held >= timeout:
                    raise SafetyTrip(f"{trip.reason}; not cleared within the pause timeout ({timeout:.0f} s)")
                self.sleep(min(self.monitor_interval, timeout - held))
                r = self._hold_readings()
                for other in self.interlocks:  # a hold must not hide a condition that aborts
                    worse = other.check(r) if other is not trip.interlock else None
                    if worse is not None and worse.action is InterlockAction.ABORT:
                        self._act(worse)
                if trip.interlock.cleared(trip, r):
                    break
        finally:
            self._holding = False
        self.log(
            EventKind.INTERLOCK_CLEAR,
            f"{trip.interlock.name} cleared after {self.clock.now() - start:.0f} s on hold; redoing the step",
            self.progress.step,
            interlock=trip.interlock.name,
            seconds=self.clock.now() - start,
        )
        self.progress.state = Phase.RUNNING

    def _hold_readings(self) -> Readings:
        """Fresh readings while held: every instrument asked, the silent ones included."""
        pv = self.read("chamber", self.inst.chamber.temperature)
        rate = self.read("rate table", self.inst.table.rate)
        daq_ok = self.read("daq", self.inst.daq.status)
        block, dut_c = None, None
        if daq_ok is not None and daq_ok.get("streaming"):  # a dwell's stream, or a soak's on the DUT signal
            last = self.inst.daq.last_seq
            if last >= 0:
                block = self.collect(max(last - STUCK_SAMPLES + 1, 0), last, timeout_s=0.0)
                if len(block.seq):
                    dut_c = float(np.median(block.temp_c(self.plan.channels[0])[-50:]))
        self.store.monitor(
            self.clock.now(), self.setpoint, pv, rate, dut_c if dut_c is not None else self.last_dut_temp
        )
        self.progress.chamber_pv_c, self.progress.table_rate_dps = pv, rate
        self.publish()
        return self.readings(chamber_c=pv, table_dps=rate, dut_temp_c=dut_c, block=block)

    # -- waiting ---------------------------------------------------------------------------------
    def honour_abort(self) -> None:
        """Raise ``Interrupted`` if an abort was requested (every wait primitive calls it)."""
        if self.request is Request.ABORT:
            raise Interrupted(Request.ABORT)

    def sleep(self, seconds: float) -> None:
        """Let bench time pass (no monitoring). An abort request ends the wait at once and raises
        ``Interrupted``, before or after the clock's sleep."""
        self.honour_abort()
        self.clock.sleep(seconds, wake=self._abort_requested)
        self.progress.t_bench = self.clock.now()
        self.honour_abort()

    def collect(self, seq_from: int, seq_to: int, timeout_s: float | None = None):
        """The DAQ stream's samples ``seq_from``…``seq_to`` (waiting for them, bounded by the driver's
        time-out or ``timeout_s``); an abort request raises ``Interrupted`` before and after the wait."""
        self.honour_abort()
        block = self.inst.daq.collect(seq_from, seq_to, timeout_s=timeout_s)
        self.honour_abort()
        return block

    def tick(self, check_rate: bool = False) -> float | None:
        """One monitor interval: sleep, monitor, honour an abort. Returns the chamber reading."""
        self.sleep(self.monitor_interval)
        pv = self.monitor(check_rate=check_rate)
        self.check_requests(between_steps=False)
        return pv

    def wait(self, seconds: float, phase: str, check_rate: bool = False, start: float | None = None) -> float:
        """Wait until ``seconds`` of bench time after ``start`` (default: now), monitoring every interval.

        Returns that deadline. On a wall clock each monitor read takes real time, so the wait ends a
        little after it; phases chained on the returned deadline keep their scheduled lengths.
        """
        end = (self.clock.now() if start is None else start) + seconds
        while True:
            remaining = end - self.clock.now()
            if remaining <= 1e-9:
                return end
            self.sleep(min(remaining, self.monitor_interval))
            self.monitor(check_rate=check_rate)
            self.check_requests(between_steps=False)

    # -- instrument access with comm-loss grace ----------------------------------------------------
    def command(self, instrument: str, action: Callable[[], object]) -> object:
        """A command that must get through: retried on the bench clock until the comm-loss time-out.

        Only failures to talk are retried (silence, garbled replies, a lost port); an instrument
        that refuses or faults raises at once.
        """
        while True:
            try:
                result = action()
            except InstrumentError as exc:
                if not is_comm_failure(exc):
                    raise
                self._note_silence(instrument, exc)  # trips once the outage exceeds the comm-loss time-out
                self.sleep(self.monitor_interval)
                self.check_requests(between_steps=False)
                continue
            self._note_answer(instrument)
            return result

    def read(self, instrument: str, read: Callable[[], float]) -> float | None:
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
        s = self._silent.setdefault(instrument, Silence(now, str(exc)))
        s.error = str(exc)
        limit = self.settings["interlocks"]["comm_loss"]
        if s.since == now:
            self.log(
                EventKind.COMM_LOSS,
                f"{instrument} not answering ({exc}); tolerated for {limit:.0f} s",
                self.progress.step,
                instrument=instrument,
            )
        if self._holding:
            return
        try:
            self.check_interlocks(self.readings())
        except (SafetyTrip, Redo):
            self._silent.pop(instrument, None)
            raise

    def note_stream_start(self) -> None:
        """A stream started now: no frame is due before this time."""
        self._last_frame_t = self.clock.now()
        self._silent.pop(STREAM, None)

    def note_stream_stop(self) -> None:
        """The stream stopped: its frames are no longer due."""
        self._last_frame_t = None
        self._silent.pop(STREAM, None)

    def note_frames(self, newest_t: float | None) -> None:
        """A block of the stream was collected; ``newest_t`` is the bench time of its newest frame (None: no frame).

        Frames are the streaming DAQ's answer. A block without any is silence since the newest
        frame received (or the stream's start), counted as one fault when it begins; beyond
        ``interlocks.comm_loss`` the comm-loss interlock acts, however many dwells the silence spans.
        """
        if newest_t is not None:
            self._last_frame_t = max(newest_t, self._last_frame_t or newest_t)
            self._note_answer(STREAM)
            return
        since = self._last_frame_t if self._last_frame_t is not None else self.clock.now()
        if STREAM not in self._silent:
            message = f"daq delivers no frames (none since t = {since:.0f} s)"
            self._silent[STREAM] = Silence(since, message)
            self.on_fault("daq_stream_silent", message)
            self.log(
                EventKind.COMM_LOSS,
                f"{message}; tolerated for {self.settings['interlocks']['comm_loss']:.0f} s",
                self.progress.step,
                instrument=STREAM,
            )
        try:
            self.check_interlocks(self.readings())
        except (SafetyTrip, Redo):
            self._silent.pop(STREAM, None)
            raise

    def _note_answer(self, instrument: str) -> None:
        s = self._silent.pop(instrument, None)
        if s is not None:
            self.log(
                EventKind.COMM_RESTORED,
                f"{instrument} answering again after {self.clock.now() - s.since:.0f} s",
                self.progress.step,
                instrument=instrument,
            )

    # -- monitoring ------------------------------------------------------------------------------
    def monitor(self, check_rate: bool = False) -> float | None:
        """Read the instruments' state, record it, check interlocks and publish progress.

        An abort request raises ``Interrupted`` first: nothing is read or recorded after it."""
        self.honour_abort()
        pv = self.read("chamber", self.inst.chamber.temperature)
        rate = self.read("rate table", self.inst.table.rate) if check_rate else self.current_rate
        self._pet_watchdogs(check_rate)
        self.progress.chamber_pv_c = pv
        self.progress.chamber_sp_c = self.setpoint
        self.progress.table_rate_dps = rate
        self.progress.dut_temp_c = self.last_dut_temp
        self.store.monitor(self.clock.now(), self.setpoint, pv, rate, self.last_dut_temp)
        if pv is not None:
            self.check_interlocks(self.readings(chamber_c=pv, table_dps=rate if check_rate else None))
        self.publish()
        return pv

    def check_samples(self, block) -> None:
        """A block of DUT samples just collected: note the DUT temperature and check it."""
        if len(block.seq) == 0:
            return
        temps = block.temp_c(self.plan.channels[0])
        self.last_dut_temp = float(np.median(temps[-50:]))
        self.check_interlocks(self.readings(dut_temp_c=self.last_dut_temp, block=block))

    def check_dut_temperature(self, value: float) -> None:
        """A DUT temperature observed outside a dwell (a soak on the DUT signal)."""
        self.last_dut_temp = value
        self.check_interlocks(self.readings(dut_temp_c=value))

    def _pet_watchdogs(self, table_already_asked: bool) -> None:
        """Talk to instruments with a watchdog at least once per monitor interval, so it stays quiet."""
        if self.bench["rate_table"]["watchdog"] and not table_already_asked:
            self.read("rate table", self.inst.table.status_word)
        if self.bench["daq"]["watchdog"]:
            self.read("daq", self.inst.daq.status)

    def _arm_watchdogs(self) -> None:
        """Both watchdogs set explicitly, to the configured time or off: never left as an earlier run armed them."""
        self.inst.arm_watchdogs(self.bench)

    # -- requests --------------------------------------------------------------------------------
    def check_requests(self, between_steps: bool) -> None:
        """Honour an abort anywhere, a stop or a pause between steps."""
        self.honour_abort()
        if self.request is Request.STOP and between_steps:
            raise Interrupted(Request.STOP)
        if between_steps and self._pause.is_set():
            self.log(EventKind.PAUSE, "paused by request", self.progress.step)
            self.progress.state = Phase.PAUSED
            self.publish()
            while self._pause.is_set() and self.request is not Request.ABORT:
                self.sleep(self.monitor_interval)
                self.monitor()
            self.log(EventKind.RESUME, "resumed", self.progress.step)

    # -- progress --------------------------------------------------------------------------------
    def publish(self) -> None:
        p = self.progress
        p.t_bench = self.clock.now()
        p.eta_bench_s = self.eta.left(p.step, p.t_bench, self._step_t0)
        p.elapsed_wall_s = time.monotonic() - self._wall0
        done_bench = p.t_bench - self._bench0
        p.eta_wall_s = p.eta_bench_s * p.elapsed_wall_s / done_bench if done_bench > 0 else None
        p.dut_powered = self.dut_powered_since is not None
        self.on_progress(p)
