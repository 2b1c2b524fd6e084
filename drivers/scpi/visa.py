"""One SCPI instrument over PyVISA (pyvisa-py backend): identified first, declared commands only,
the error queue checked, time-outs retried on a fresh connection.

After a time-out the connection is closed and opened again (a late answer must never be taken
for the answer to the next query), and the instrument is identified again before the command is
resent: a different instrument on the address is refused.
"""

from __future__ import annotations

import re
from typing import Callable

import pyvisa
from pyvisa import constants

from bench.errors import CommLost, CommTimeout, InstrumentError, ProtocolError
from drivers.scpi.commands import CommandSet

BACKEND = "@py"  # pyvisa-py: pure Python, no vendor VISA library needed
MAX_ERRORS = 32  # SYST:ERR? read at most this often in one check (the queue holds 20 on the DAQ970A)
ERROR_ENTRY = re.compile(r'^\s*([+-]?\d+)\s*,\s*"(.*)"\s*$', re.DOTALL)
_rm: pyvisa.ResourceManager | None = None


def resource_manager() -> pyvisa.ResourceManager:
    global _rm
    if _rm is None:
        _rm = pyvisa.ResourceManager(BACKEND)
    return _rm


class ScpiSession:
    """A VISA session to one instrument; ``name`` is how errors and faults name it."""

    def __init__(self, name: str, resource: str, commands: CommandSet, timeout_s: float = 2.0, retries: int = 2,
                 on_fault: Callable[[str, str], None] | None = None):
        self.name = name
        self.resource = resource
        self.commands = commands
        self.timeout_s = timeout_s
        self.retries = retries
        self.on_fault = on_fault or (lambda kind, msg: None)
        self.identity: str | None = None
        self._inst = None
        self.sent: list[str] = []  # every command text written, in order

    # -- connection ---------------------------------------------------------------------------
    def open(self) -> "ScpiSession":
        """Open the connection (nothing is sent)."""
        try:
            self._inst = resource_manager().open_resource(
                self.resource, read_termination="\n", write_termination="\n",
                timeout=int(self.timeout_s * 1000), open_timeout=int(self.timeout_s * 1000))
        except (pyvisa.Error, OSError, ValueError) as exc:
            self._inst = None
            raise InstrumentError(self.name, f"cannot open {self.resource}", str(exc)) from None
        return self

    def close(self) -> None:
        if self._inst is not None:
            try:
                self._inst.close()
            except Exception:
                pass
        self._inst = None

    # -- identification -----------------------------------------------------------------------
    def identify(self) -> str:
        """``*IDN?``: the first thing sent to the instrument."""
        self.identity = self._exchange("identify", {}, identifying=True).strip()
        return self.identity

    def _reconnect(self) -> None:
        known = self.identity
        self.close()
        self.open()
        if known is not None:
            answer = self._raw_query(self.commands["identify"].render())
            if answer.strip() != known:
                self.close()
                raise ProtocolError(self.name, f"a different instrument answers at {self.resource} after reconnecting",
                                    f"{answer.strip()!r}, expected {known!r}")

    # -- commands -----------------------------------------------------------------------------
    def send(self, name: str, **values) -> None:
        """Write a declared command (a set command: no answer)."""
        self._exchange(name, values)

    def ask(self, name: str, **values) -> str:
        """Write a declared query and return its answer line."""
        return self._exchange(name, values)

    def check(self, what: str) -> None:
        """Read the error queue until ``+0``; raise naming every error found (the queue is left empty)."""
        errors = []
        for _ in range(MAX_ERRORS):
            entry = self.ask("next_error").strip()
            m = ERROR_ENTRY.match(entry)
            if not m:
                raise ProtocolError(self.name, f"SYST:ERR? answer {entry[:60]!r}", 'expected <code>,"<message>"')
            if int(m.group(1)) == 0:
                break
            errors.append(f"{int(m.group(1)):+d} {m.group(2)}")
        if errors:
            raise ProtocolError(self.name, f"{what}: the instrument reported an error", "; ".join(errors))

    def _exchange(self, name: str, values: dict, identifying: bool = False) -> str:
        command = self.commands[name]  # KeyError: not a declared command
        if self.identity is None and not identifying:
            raise InstrumentError(self.name, f"{name} before identification", "nothing is sent before *IDN?")
        try:
            text = command.render(**values)
        except ValueError as exc:
            raise InstrumentError(self.name, "command refused before sending", str(exc)) from None
        if self._inst is None:
            raise InstrumentError(self.name, "not open")
        last = ""
        for attempt in range(self.retries + 1):
            try:
                if attempt:
                    self._reconnect()
                self.sent.append(text)
                if command.query:
                    return self._raw_query(text)
                self._inst.write(text)
                return ""
            except pyvisa.VisaIOError as exc:
                timeout = exc.error_code == constants.StatusCode.error_timeout
                last = "no answer (time-out)" if timeout else str(exc)
            except ProtocolError:
                raise
            except (pyvisa.Error, OSError, AttributeError, InstrumentError) as exc:  # closed socket, session gone
                last = f"connection lost ({exc})"
            self.on_fault(f"{self.name}_comm", f"{self.name}: {text}: {last} (attempt {attempt + 1})")
        if "connection lost" in last:
            raise CommLost(self.name, f"{text} failed after {self.retries + 1} attempts", last)
        raise CommTimeout(self.name, f"{text} failed after {self.retries + 1} attempts", last)

    def _raw_query(self, text: str) -> str:
        if self._inst is None:
            raise InstrumentError(self.name, "not open")
        return self._inst.query(text)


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
