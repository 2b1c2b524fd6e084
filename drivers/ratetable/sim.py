"""Simulated rate table: acceleration-limited dynamics, and an Aerosmith-style ASCII interface on a pty."""

from __future__ import annotations

import threading

import numpy as np

from bench.clock import Clock
from bench.physics import TableDynamics, TableParams
from drivers.ptyport import PtyEndpoint, serial_number
from drivers.ratetable.protocol import (ST_AT_RATE, ST_FAULT, ST_MOVING, ST_SERVO, ST_WATCHDOG, PROMPT,
                                        error_reply, value_reply)

IDENT = "SIM-RATE-TABLE 1-axis,fw=1.0"


class TableModel:
    """Servo state, trips and the rate profile of the table."""

    def __init__(self, params: TableParams, clock: Clock, rng: np.random.Generator):
        self.p = params
        self.clock = clock
        self.dyn = TableDynamics(params)
        self.rng = rng
        self.servo = False
        self.fault = False
        self.watchdog_tripped = False
        self.watchdog_latched = False  # status bit: set by a trip, cleared by CLR
        self.commands: list[tuple[float, str]] = []

    def rate(self, t: float | None = None, noisy: bool = True) -> float:
        t = self.clock.now() if t is None else t
        r = float(self.dyn.rate_at(np.array([t]))[0])
        return r + (float(self.rng.normal(0.0, self.p.rate_noise_dps)) if noisy and r != 0.0 else 0.0)

    def status_word(self) -> int:
        t = self.clock.now()
        r = self.rate(t, noisy=False)
        word = ST_SERVO if self.servo else 0
        if abs(r - self.dyn.target) > 1e-9:
            word |= ST_MOVING
        elif self.servo:
            word |= ST_AT_RATE
        if self.fault:
            word |= ST_FAULT
        if self.watchdog_latched:
            word |= ST_WATCHDOG
        return word

    def trip(self, reason: str = "overspeed") -> None:
        """A servo trip: the drive faults and the table coasts to a stop at once."""
        self.fault = True
        self.servo = False
        self.dyn.halt(self.clock.now())


class TableDouble:
    """The rate table's ASCII interface on a pty."""

    def __init__(self, model: TableModel, clock: Clock, faults=None, world_lock: threading.RLock | None = None):
        self.model = model
        self.clock = clock
        self.faults = faults
        self.watchdog_s = 0.0
        self._last_cmd_t = 0.0
        self._buf = bytearray()
        # held while the table's profile changes or is read for time passing: the DAQ reads it from another thread
        self._lock = world_lock if world_lock is not None else threading.RLock()
        self.ident = f"{IDENT},sn={serial_number()}"
        self.endpoint = PtyEndpoint("ratetable", self._on_bytes)
        self.path = self.endpoint.path
        clock.subscribe(self._on_time)

    def _on_time(self, t0: float, t1: float) -> None:
        with self._lock:
            self._process(t1)

    def _process(self, t1: float) -> None:
        m = self.model
        if self.watchdog_s and not m.watchdog_tripped and t1 - self._last_cmd_t > self.watchdog_s:
            m.watchdog_tripped = True
            m.watchdog_latched = True
            m.dyn.command(self._last_cmd_t + self.watchdog_s, 0.0)
            m.servo = False
        if not m.fault and abs(m.rate(t1, noisy=False)) > m.p.overspeed_dps:
            m.trip("overspeed")

    def _on_bytes(self, data: bytes) -> None:
        with self._lock:
            self._buf += data
            while b"\n" in self._buf or b"\r" in self._buf:
                idx = min(i for i in (self._buf.find(b"\r"), self._buf.find(b"\n")) if i >= 0)
                line = bytes(self._buf[:idx]).strip()
                del self._buf[:idx + 1]
                if not line:
                    continue
                reply = self._handle(line)
                if reply is not None:
                    self.endpoint.write(reply)

    def _handle(self, line: bytes) -> bytes | None:
        m = self.model
        t = self.clock.now()
        self._last_cmd_t = t
        m.watchdog_tripped = False  # any command re-arms the watchdog (the status bit stays until CLR)
        if self.faults is not None:
            kind = self.faults.take("ratetable", t)
            if kind == "serial_no_reply":
                return None
            if kind == "serial_garbage":
                return b"\xfe\x07#~\r\n>"
            if kind == "table_trip":
                m.trip("fault injected")
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            return error_reply(1, "non-ASCII command")
        cmd, arg = text[:3].upper(), text[3:].strip()

        def number() -> float:
            return float(arg)

        try:
            if cmd == "VER":
                return value_reply(self.ident)
            if cmd == "SRV":
                if arg not in ("0", "1"):
                    return error_reply(3, "SRV takes 0 or 1")
                if arg == "1" and m.fault:
                    return error_reply(5, "drive faulted: send CLR")
                m.servo = arg == "1"
                if not m.servo:
                    m.dyn.command(t, 0.0)
                return PROMPT
            if cmd == "ACL":
                a = number()
                if not 0 < a <= m.p.max_accel_dps2:
                    return error_reply(4, f"acceleration outside (0, {m.p.max_accel_dps2}]")
                m.dyn.accel = a
                return PROMPT
            if cmd == "JOG":
                r = number()
                if not m.servo:
                    return error_reply(6, "servo off")
                if abs(r) > m.p.max_rate_dps:
                    return error_reply(4, f"rate outside ±{m.p.max_rate_dps}")
                m.dyn.command(t, r)
                return PROMPT
            if cmd == "STO":
                m.dyn.command(t, 0.0)
                return PROMPT
            if cmd == "PVE":
                return value_reply(f"{m.rate(t):.4f}")
            if cmd == "PPO":
                return value_reply(f"{m.dyn.position_at(t):.4f}")
            if cmd == "STA":
                return value_reply(str(m.status_word()))
            if cmd == "MCO":
                tol = number() if arg else 0.01
                done = abs(m.rate(t, noisy=False) - m.dyn.target) <= tol
                return value_reply("1" if done else "0")
            if cmd == "CLR":
                m.fault = False
                m.watchdog_latched = False
                return PROMPT
            if cmd == "WDT":
                s = number()
                if s < 0:
                    return error_reply(4, "watchdog seconds must be ≥ 0")
                self.watchdog_s = s
                return PROMPT
        except ValueError:
            return error_reply(3, f"bad number '{arg}'")
        return error_reply(2, f"unknown command '{cmd}'")

    def close(self) -> None:
        self.endpoint.close()
