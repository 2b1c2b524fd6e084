"""Simulated rate table: acceleration-limited dynamics, and an ASCII interface on a pty that speaks a command map.

The interface parses each line with the same map the driver builds its lines from
(``drivers/ratetable/commandmap.py``): what a command means is coded here once, per role; its text,
argument limits, reply format, refusal format and status bits come from the map.
"""

from __future__ import annotations

import threading
from collections import deque

import numpy as np

from bench.core.clock import Clock
from bench.core.ranges import Range
from bench.physics.model import TableDynamics, TableParams
from drivers.ptyport import PtyEndpoint, serial_number
from drivers.ratetable.commandmap import DEFAULT_MAP, load_command_map
from drivers.ratetable.maptypes import Command, CommandMap, ErrorStyle

COMMANDS_KEPT = 100_000  # lines the model remembers (tests read them; a long dry run must not grow without end)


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
        self.commands: deque[tuple[float, str]] = deque(maxlen=COMMANDS_KEPT)

    def rate(self, t: float | None = None, noisy: bool = True) -> float:
        t = self.clock.now() if t is None else t
        r = float(self.dyn.rate_at(np.array([t]))[0])
        return r + (float(self.rng.normal(0.0, self.p.rate_noise_dps)) if noisy and r != 0.0 else 0.0)

    def flags(self) -> dict[str, bool]:
        """The status word's flags now, by the names of a command map's ``status_bits``."""
        r = self.rate(self.clock.now(), noisy=False)
        moving = abs(r - self.dyn.target) > 1e-9
        return {
            "servo_on": self.servo,
            "moving": moving,
            "at_rate": self.servo and not moving,
            "fault": self.fault,
            "watchdog_tripped": self.watchdog_latched,
        }

    def trip(self, reason: str = "overspeed") -> None:
        """A servo trip: the drive faults and the table coasts to a stop at once."""
        self.fault = True
        self.servo = False
        self.dyn.halt(self.clock.now())


COMMAND_ERRORS = ("non_ascii", "unknown_command", "bad_argument")  # the line itself is wrong, not its effect


class _Refused(Exception):
    """A command the table refuses: the map's condition name and the detail text."""

    def __init__(self, condition: str, detail: str):
        super().__init__(detail)
        self.condition = condition
        self.detail = detail


class TableDouble:
    """The rate table's ASCII interface on a pty, speaking ``command_map``."""

    def __init__(
        self,
        model: TableModel,
        clock: Clock,
        faults=None,
        world_lock: threading.RLock | None = None,
        command_map: str | CommandMap = DEFAULT_MAP,
    ):
        self.map = command_map if isinstance(command_map, CommandMap) else load_command_map(command_map)
        self.model = model
        self.clock = clock
        self.faults = faults
        self.watchdog_s = 0.0
        self._last_cmd_t = 0.0
        self._buf = bytearray()
        self.error_queue: list[str] = []  # queue-style maps: refusals wait here for the error query
        # held while the table's profile changes or is read for time passing: the DAQ reads it from another thread
        self._lock = world_lock if world_lock is not None else threading.RLock()
        self.ident = self.map.sim_identity.format(serial=serial_number())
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
                del self._buf[: idx + 1]
                if not line:
                    continue
                reply = self._handle(line)
                if reply is not None:
                    self.endpoint.write(reply)

    # -- framing (from the map) ---------------------------------------------------------------------
    def _frame(self, text: str | None) -> bytes:
        """An answer as the map frames it: a value line (if any), then the prompt (if the map has one)."""
        fr = self.map.framing
        out = (text.encode("ascii") + fr.line_end) if text is not None else b""
        return out + (fr.prompt or b"")

    def _handle(self, line: bytes) -> bytes | None:
        m = self.model
        t = self.clock.now()
        self._last_cmd_t = t
        m.watchdog_tripped = False  # any command re-arms the watchdog (the status bit stays until CLR)
        m.commands.append((t, line.decode("ascii", "replace")))
        if self.faults is not None:
            kind = self.faults.take("ratetable", t)
            if kind == "serial_no_reply":
                return None
            if kind == "serial_garbage":
                return b"\xfe\x07#~" + self.map.framing.line_end + (self.map.framing.prompt or b"")
            if kind == "table_trip":
                m.trip("fault injected")
        errors = self.map.errors
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            text = None
        if errors.style is ErrorStyle.INLINE:
            if text is None:
                return self._frame(errors.render("non_ascii", "non-ASCII command"))
            try:
                return self._frame(self._execute(text, t))
            except _Refused as exc:
                return self._frame(errors.render(exc.condition, exc.detail))
        if text is None:
            self.error_queue.append(errors.render("non_ascii", "non-ASCII command"))
            return None
        answers = []
        for part in text.split(self.map.framing.compound):
            try:
                value = self._execute(part.strip(), t)
            except _Refused as exc:
                self.error_queue.append(errors.render(exc.condition, exc.detail))
                if exc.condition in COMMAND_ERRORS:
                    break  # the parser gives up on the rest of the line; after an execution error it goes on
                continue
            if value is not None:
                answers.append(value)
        return self._frame(self.map.framing.compound.join(answers)) if answers else None

    # -- meaning (one handler per role) ----------------------------------------------------------------
    def _execute(self, text: str, t: float) -> str | None:
        """Carry out one command; return its reply value text (None for a setting)."""
        found = self.map.match(text)
        if found is None:
            head = text.split()[0] if text.split() else text
            if not self.map.framing.arg_separator:
                head = head[:3].upper()
            raise _Refused("unknown_command", f"unknown command '{head}'")
        cmd, arg_text = found
        values = self._arguments(cmd, arg_text)
        value = getattr(self, f"_do_{cmd.name}")(t, *values)
        return cmd.reply.encode(value) if cmd.is_query else None

    def _arguments(self, cmd: Command, text: str) -> list:
        parts = [p.strip() for p in text.split(",")] if text else []
        values = []
        for i, arg in enumerate(cmd.args):
            if i >= len(parts) or not parts[i]:
                if arg.default is None:
                    raise _Refused("bad_argument", f"{cmd.header} needs {arg.name}")
                values.append(arg.default)
                continue
            try:
                value = arg.decode(parts[i])
            except ValueError:
                if arg.false_word is not None:
                    raise _Refused("bad_argument", f"{cmd.header} takes {arg.false_word} or {arg.true_word}") from None
                raise _Refused("bad_argument", f"bad number '{parts[i]}'") from None
            problem = arg.problem(value)
            if problem:
                raise _Refused("out_of_range", f"{arg.name} {problem}")
            values.append(value)
        return values

    def _do_identify(self, t: float) -> str:
        return self.ident

    def _do_error(self, t: float) -> str:
        return self.error_queue.pop(0) if self.error_queue else self.map.errors.render_no_error()

    def _do_servo(self, t: float, enabled: bool) -> None:
        m = self.model
        if enabled and m.fault:
            raise _Refused("faulted", f"drive faulted: send {self.map['clear_fault'].header}")
        m.servo = enabled
        if not m.servo:
            m.dyn.command(t, 0.0)

    def _do_acceleration(self, t: float, a: float) -> None:
        m = self.model
        if a not in Range(0, m.p.max_accel_dps2, low_open=True):
            raise _Refused("out_of_range", f"acceleration outside (0, {m.p.max_accel_dps2}]")
        m.dyn.accel = a

    def _do_rate_mode(self, t: float, r: float) -> None:
        m = self.model
        if not m.servo:
            raise _Refused("servo_off", "servo off")
        if abs(r) > m.p.max_rate_dps:
            raise _Refused("out_of_range", f"rate outside +-{m.p.max_rate_dps}")
        m.dyn.command(t, r)

    def _do_stop(self, t: float) -> None:
        self.model.dyn.command(t, 0.0)

    def _do_rate(self, t: float) -> float:
        return self.model.rate(t)

    def _do_position(self, t: float) -> float:
        return self.model.dyn.position_at(t)

    def _do_status(self, t: float) -> int:
        flags = self.model.flags()
        return sum(bit for name, bit in self.map.status_bits.items() if flags[name])

    def _do_motion_complete(self, t: float, tol: float) -> bool:
        m = self.model
        return abs(m.rate(t, noisy=False) - m.dyn.target) <= tol

    def _do_clear_fault(self, t: float) -> None:
        self.model.fault = False
        self.model.watchdog_latched = False

    def _do_watchdog(self, t: float, seconds: float) -> None:
        self.watchdog_s = seconds

    def close(self) -> None:
        self.endpoint.close()
