"""One SCPI instrument over PyVISA (pyvisa-py backend): identified first, declared commands only,
the error queue checked, time-outs retried on a fresh connection.

After a time-out the connection is closed and opened again (a late answer must never be taken
for the answer to the next query), and the instrument is identified again before the command is
resent: a different instrument on the address is refused.

Where the identified model declares its own lock (``SYSTem:LOCK``, drivers/scpi/commands.py) and
the bench config does not turn it off, ``request_lock`` is the first thing sent after
identification: a lock held by another controller is ``InstrumentLocked`` (exit 2) naming the
owner, and nothing else is sent. A reconnection (the old connection's lock went with it) asks for
it again right after re-identifying; ``close`` gives it back last, after whatever the caller
wrote before closing (the safe state).

A reply is bytes until this module has read it: one that is not printable ASCII, or that the
query's parser (``ask(..., parse=...)``) cannot read, is a garbled reply, retried on a fresh
connection like a time-out; still garbled after the retries, it is ``GarbledReply``, a
communication failure (the engine's comm-loss path), never a crash.
"""

from __future__ import annotations

import contextlib
import math
import re
from collections.abc import Callable
from typing import TypeVar

import pyvisa
from pyvisa import constants

from bench.core.errors import CommLost, CommTimeout, GarbledReply, InstrumentError, ProtocolError
from drivers.scpi.commands import Command, CommandSet, Model

BACKEND = "@py"  # pyvisa-py: pure Python, no vendor VISA library needed
MAX_ERRORS = 32  # SYST:ERR? read at most this often in one check (the queue holds 20 on the DAQ970A)
ERROR_ENTRY = re.compile(r'^\s*([+-]?\d+)\s*,\s*"(.*)"\s*$', re.DOTALL)
_rm: pyvisa.ResourceManager | None = None
T = TypeVar("T")


class InstrumentLocked(InstrumentError):
    """The instrument's own lock is held by another session (another controller, perhaps on another PC)."""


class _Garbled(Exception):
    """A reply this module cannot read (retried; ``GarbledReply`` once the retries are spent)."""


def decode_reply(raw: bytes) -> str:
    """The text of one reply line (terminator removed); ``ValueError`` unless it is printable ASCII."""
    body = raw[:-1] if raw.endswith(b"\n") else raw
    body = body[:-1] if body.endswith(b"\r") else body
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError as exc:
        raise ValueError(f"byte 0x{body[exc.start]:02x} at offset {exc.start}") from None
    if not text.isprintable():
        raise ValueError(f"control characters in {text[:60]!r}")
    return text


def integer(text: str) -> int:
    """An NR1/NR3 answer (``+1.60000000E+01``) as an integer; ``ValueError`` if it is not a finite whole number."""
    value = float(text)
    if not math.isfinite(value) or value != int(value):
        raise ValueError(f"not a whole number: {text[:40]!r}")
    return int(value)


def error_entry(text: str) -> tuple[int, str]:
    """A ``SYST:ERR?`` answer (``-113,"Undefined header"``) as (code, message); ``ValueError`` otherwise."""
    m = ERROR_ENTRY.match(text)
    if not m:
        raise ValueError(f'{text[:60]!r}, expected <code>,"<message>"')
    return int(m.group(1)), m.group(2)


def resource_manager() -> pyvisa.ResourceManager:
    global _rm
    if _rm is None:
        _rm = pyvisa.ResourceManager(BACKEND)
    return _rm


class ScpiSession:
    """A VISA session to one instrument; ``name`` is how errors and faults name it."""

    def __init__(
        self,
        name: str,
        resource: str,
        commands: CommandSet,
        timeout_s: float = 2.0,
        retries: int = 2,
        on_fault: Callable[[str, str], None] | None = None,
        lock: bool = True,
    ):
        self.name = name
        self.resource = resource
        self.commands = commands
        self.timeout_s = timeout_s
        self.retries = retries
        self.on_fault = on_fault or (lambda kind, msg: None)
        self.use_lock = lock  # the bench config's ``lock``: false, never request the instrument's lock
        self.identity: str | None = None
        self.model: Model | None = None  # the declared model *IDN? named: which commands of its own it has
        self.locked = False  # this session holds the instrument's own lock
        self._inst = None
        self.sent: list[str] = []  # every command text written, in order

    # -- connection ---------------------------------------------------------------------------
    def open(self) -> ScpiSession:
        """Open the connection (nothing is sent)."""
        try:
            self._inst = resource_manager().open_resource(
                self.resource,
                read_termination="\n",
                write_termination="\n",
                timeout=int(self.timeout_s * 1000),
                open_timeout=int(self.timeout_s * 1000),
            )
        except (pyvisa.Error, OSError, ValueError) as exc:
            self._inst = None
            raise InstrumentError(self.name, f"cannot open {self.resource}", str(exc)) from None
        return self

    def close(self) -> None:
        """Give the instrument's lock back (if held: the last thing written), then close the connection."""
        if self.locked and self._inst is not None:
            text = self._command("lock_release").render()
            try:
                self.sent.append(text)
                self._inst.write(text)
            except Exception:
                pass  # the connection is going anyway, and a dropped one releases the lock too
        self.locked = False
        self.disconnect()

    def disconnect(self) -> None:
        """Close the connection without giving the lock back (what a controller that dies does)."""
        if self._inst is not None:
            with contextlib.suppress(Exception):
                self._inst.close()
        self._inst = None

    # -- identification -----------------------------------------------------------------------
    def identify(self) -> str:
        """``*IDN?``: the first thing sent to the instrument; it names the model (its own commands)."""
        self.identity = self._exchange("identify", {}, identifying=True).strip()
        self.model = self.commands.model(self.identity)
        return self.identity

    @property
    def lockable(self) -> bool:
        """Whether ``request_lock`` sends anything: the model has a lock and the bench config allows it."""
        return self.use_lock and self.model is not None and self.model.lock

    def request_lock(self) -> bool:
        """Take the instrument's own lock, after identification and before anything else is written.

        False (nothing sent) if the model has none or the bench config turns it off; True once
        granted; ``InstrumentLocked`` naming the owner if another session holds it.
        """
        if not self.lockable:
            return False
        try:
            granted = self.ask("lock_request", parse=integer)
        except CommTimeout as exc:
            raise InstrumentError(
                self.name,
                f"no answer to SYST:LOCK:REQ? at {self.resource}",
                f"{exc}; if this {self.model.name} has no SYSTem:LOCK, set lock: false for it in the bench config",
            ) from None
        if granted != 1:
            raise self._refused(self.ask("lock_owner"))
        self.locked = True
        return True

    def _refused(self, owner: str) -> InstrumentLocked:
        owner = owner.strip().strip('"') or "?"
        return InstrumentLocked(
            self.name,
            f"{self.identity or 'the instrument'} at {self.resource} is locked by "
            f"another session (SYST:LOCK:OWN? says {owner})",
            "another controller on this bench, perhaps on another PC; nothing else was sent",
        )

    def _reconnect(self) -> None:
        """A fresh connection: identified again, and the lock asked for again if this session held it
        (the old connection's lock went with it)."""
        known = self.identity
        self.disconnect()
        self.open()
        if known is not None:
            answer = self._raw_query(self.commands["identify"].render())
            if answer.strip() != known:
                self.disconnect()
                raise ProtocolError(
                    self.name,
                    f"a different instrument answers at {self.resource} after reconnecting",
                    f"{answer.strip()!r}, expected {known!r}",
                )
        if self.locked:
            answer = self._raw_query(self._command("lock_request").render())
            try:
                granted = integer(answer)
            except ValueError as exc:
                raise _Garbled(f"unreadable answer {answer[:60]!r} to SYST:LOCK:REQ? ({exc})") from None
            if granted != 1:
                self.locked = False
                owner = self._raw_query(self._command("lock_owner").render())
                self.disconnect()
                raise self._refused(owner)

    def _command(self, name: str) -> Command:
        """A declared command, of every model or of the identified one (``KeyError`` otherwise)."""
        return self.commands.command(name, self.model)

    # -- commands -----------------------------------------------------------------------------
    def send(self, name: str, **values) -> None:
        """Write a declared command (a set command: no answer)."""
        self._exchange(name, values)

    def ask(self, name: str, parse: Callable[[str], T] | None = None, **values):
        """Write a declared query and return its answer line, or what ``parse`` reads from it.

        ``parse`` raises ``ValueError`` (or ``ProtocolError``) on an answer it cannot read: that
        answer is garbled, and the query is asked again.
        """
        return self._exchange(name, values, parse=parse)

    def check(self, what: str) -> None:
        """Read the error queue until ``+0``; raise naming every error found (the queue is left empty)."""
        errors = []
        for _ in range(MAX_ERRORS):
            code, message = self.ask("next_error", parse=lambda text: error_entry(text.strip()))
            if code == 0:
                break
            errors.append(f"{code:+d} {message}")
        if errors:
            raise ProtocolError(self.name, f"{what}: the instrument reported an error", "; ".join(errors))

    def _exchange(
        self, name: str, values: dict, identifying: bool = False, parse: Callable[[str], object] | None = None
    ):
        command = self._command(name)  # KeyError: not a declared command (of this model)
        if self.identity is None and not identifying:
            raise InstrumentError(self.name, f"{name} before identification", "nothing is sent before *IDN?")
        try:
            text = command.render(**values)
        except ValueError as exc:
            raise InstrumentError(self.name, "command refused before sending", str(exc)) from None
        if self._inst is None:
            raise InstrumentError(self.name, "not open")
        last = ""
        garbled = False
        for attempt in range(self.retries + 1):
            try:
                if attempt:
                    self._reconnect()
                self.sent.append(text)
                if not command.query:
                    self._inst.write(text)
                    return ""
                answer = self._raw_query(text)
                if parse is None:
                    return answer
                try:
                    return parse(answer)
                except (ValueError, ArithmeticError, ProtocolError) as exc:
                    raise _Garbled(f"unreadable answer {answer[:60]!r} ({exc})") from None
            except _Garbled as exc:
                last, garbled = f"garbled reply: {exc}", True
            except pyvisa.VisaIOError as exc:
                garbled = False
                timeout = exc.error_code == constants.StatusCode.error_timeout
                last = "no answer (time-out)" if timeout else str(exc)
            except (ProtocolError, InstrumentLocked):
                raise
            except (pyvisa.Error, OSError, AttributeError, InstrumentError) as exc:  # closed socket, session gone
                last, garbled = f"connection lost ({exc})", False
            self.on_fault(f"{self.name}_comm", f"{self.name}: {text}: {last} (attempt {attempt + 1})")
        if garbled:
            raise GarbledReply(self.name, f"{text}: garbled reply, {self.retries + 1} times", last)
        if "connection lost" in last:
            raise CommLost(self.name, f"{text} failed after {self.retries + 1} attempts", last)
        raise CommTimeout(self.name, f"{text} failed after {self.retries + 1} attempts", last)

    def _raw_query(self, text: str) -> str:
        """Write a query and read its answer line as bytes; ``_Garbled`` unless it is printable ASCII."""
        if self._inst is None:
            raise InstrumentError(self.name, "not open")
        self._inst.write(text)
        raw = self._inst.read_raw()
        try:
            return decode_reply(raw)
        except ValueError as exc:
            raise _Garbled(str(exc)) from None


class SessionInstrument:
    """An instrument driver over one ``ScpiSession`` (``self.session``): connection and identity."""

    session: ScpiSession

    @property
    def identity(self) -> str | None:
        return self.session.identity

    def open(self):
        self.session.open()
        return self

    def close(self) -> None:
        self.session.close()

    def identify(self) -> str:
        return self.session.identify()

    def claim(self) -> bool:
        """The instrument's own lock, once its identity is accepted (``ScpiSession.request_lock``)."""
        return self.session.request_lock()
