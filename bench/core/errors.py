"""Errors that carry the place at fault, so the CLI can print it and exit with code 2."""

from __future__ import annotations

from dataclasses import dataclass

EXIT_INPUT = 2


@dataclass
class Place:
    """Where in an input the fault is: a file and line/column, or a byte/register offset."""

    file: str = "<input>"
    line: int | None = None
    column: int | None = None

    def __str__(self) -> str:
        if self.line is None:
            return self.file
        if self.column is None:
            return f"{self.file}:{self.line}"
        return f"{self.file}:{self.line}:{self.column}"


class Argument(str):
    """The name of a command-line argument (its metavar: ``RUN``, ``DIR``) given as an InputError's key, so
    the error names the argument (``argument RUN``), as it names an option (``option '--name'``), and not
    as a key of a file."""


def shown(text: str, limit: int = 60, keep: int = 40) -> str:
    """``text`` quoted for a message: as it is up to ``limit`` characters, else its first ``keep`` and its length."""
    return repr(text) if len(text) <= limit else f"{text[:keep]!r}… ({len(text)} characters)"


class BenchError(Exception):
    """Base of every error the bench reports to the user (exit code 2 from the CLI)."""

    exit_code = EXIT_INPUT


class InputError(BenchError):
    """Bad user input: names the place, the key, what was found and what is allowed."""

    def __init__(self, place: Place | str, key: str | None, found: object, allowed: str, message: str = ""):
        self.place = place if isinstance(place, Place) else Place(str(place))
        self.key = key
        self.found = found
        self.allowed = allowed
        self.message = message
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [str(self.place)]
        if self.key:
            if isinstance(self.key, Argument):
                parts.append(f"argument {self.key}")
            else:
                parts.append(f"option '{self.key}'" if self.key.startswith("-") else f"key '{self.key}'")
        text = ": ".join(parts)
        detail = self.message or "invalid value"
        found = repr(self.found) if not isinstance(self.found, str) else self.found
        return f"{text}: {detail}; found {found}; allowed: {self.allowed}"


class InstrumentError(BenchError):
    """An instrument answered badly or not at all (after retries)."""

    def __init__(self, instrument: str, message: str, detail: str = ""):
        self.instrument = instrument
        self.detail = detail
        super().__init__(f"{instrument}: {message}" + (f" ({detail})" if detail else ""))

    def located(self, source: str, key: str) -> InstrumentError:
        """This error, its message led by the config file and key that gave the instrument's address."""
        self.args = (f"{source}: key '{key}': {self.args[0]}",)
        return self


class ProtocolError(InstrumentError):
    """A reply that violates the wire protocol (bad checksum, bad framing, exception frame)."""


class CommTimeout(InstrumentError):
    """No reply in time."""


class CommLost(CommTimeout):
    """The port itself failed (EIO, unplugged cable, a vanished USB adapter): the instrument is unreachable."""


class GarbledReply(CommTimeout):
    """Replies that could not be decoded or parsed, however often asked: a failure to talk, as silence is."""


def is_comm_failure(exc: BaseException) -> bool:
    """A failure to talk (silence, garbled replies, a lost port) rather than an instrument refusing or faulting."""
    return isinstance(exc, CommTimeout)


class SafetyTrip(BenchError):
    """An interlock tripped with policy 'abort'.

    ``logged`` is true when the trip is already in the event log (the monitor logs an interlock's trip
    as it acts), so the engine's closing of the run does not log it a second time.
    """

    def __init__(self, *args, logged: bool = False):
        super().__init__(*args)
        self.logged = logged
