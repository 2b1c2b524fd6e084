"""What a rate-table command map is once loaded: the roles, arguments, replies, framing and error reports.

``CommandMap`` is the table's whole command set as the driver and the double use it: the driver
builds every line it sends with ``line``/``setting_line``, the double recognises every line it
receives with ``match``, and both write and read refusals with its ``ErrorSpec``. ``ROLES`` says
what each role must take and answer; the map file that declares them is read by
``drivers.ratetable.commandmap`` (its schema in ``drivers.ratetable.mapschema``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import Enum

from bench.core.errors import InputError
from bench.core.ranges import Range


class ArgType(Enum):
    FLOAT = "float"
    BOOL = "bool"


class ReplyKind(Enum):
    NONE = "none"  # a setting: the answer carries no value
    NUMBER = "number"
    INTEGER = "integer"
    TEXT = "text"
    BOOL = "bool"


class ErrorStyle(Enum):
    INLINE = "inline"  # a refusal is answered in place of the reply
    QUEUE = "queue"  # a refusal is kept in the error queue; settings are sent joined to the error query


# what the driver and the double expect of each role: argument names and types, the reply's kind
ROLES: dict[str, tuple[tuple[tuple[str, ArgType], ...], ReplyKind]] = {
    "identify": ((), ReplyKind.TEXT),
    "servo": ((("enabled", ArgType.BOOL),), ReplyKind.NONE),
    "acceleration": ((("dps2", ArgType.FLOAT),), ReplyKind.NONE),
    "rate_mode": ((("dps", ArgType.FLOAT),), ReplyKind.NONE),
    "stop": ((), ReplyKind.NONE),
    "rate": ((), ReplyKind.NUMBER),
    "position": ((), ReplyKind.NUMBER),
    "status": ((), ReplyKind.INTEGER),
    "motion_complete": ((("tolerance_dps", ArgType.FLOAT),), ReplyKind.BOOL),
    "clear_fault": ((), ReplyKind.NONE),
    "watchdog": ((("seconds", ArgType.FLOAT),), ReplyKind.NONE),
}
ERROR_QUERY_ROLE = "error"  # only in queue-style maps: reads (and removes) the oldest error
STATUS_BITS = ("servo_on", "moving", "at_rate", "fault", "watchdog_tripped")
CONDITIONS = ("non_ascii", "unknown_command", "bad_argument", "out_of_range", "faulted", "servo_off")


@dataclass(frozen=True)
class Arg:
    """One argument of a command: how it is written and which values the table accepts."""

    name: str
    type: ArgType
    format: str = ".4f"
    min: float | None = None
    max: float | None = None
    min_open: bool = False
    false_word: str | None = None
    true_word: str | None = None
    default: float | None = None
    units: str = ""

    @property
    def range(self) -> Range:
        return Range(self.min, self.max, self.min_open)

    def range_text(self) -> str:
        if self.type is ArgType.BOOL:
            return f"{self.false_word} or {self.true_word}"
        return self.range.text()

    def problem(self, value: float | bool) -> str | None:
        """Why the table would refuse ``value``; None if it accepts it."""
        if self.type is ArgType.BOOL:
            return None if isinstance(value, bool) else f"{value!r} is not true or false"
        if value not in self.range:
            return f"{value:g} outside {self.range_text()}"
        return None

    def encode(self, value: float | bool) -> str:
        if self.type is ArgType.BOOL:
            return self.true_word if value else self.false_word
        return format(float(value), self.format)

    def decode(self, text: str) -> float | bool:
        """The value a received argument carries; ValueError if it is not one."""
        if self.type is ArgType.BOOL:
            if text.upper() == self.true_word.upper():
                return True
            if text.upper() == self.false_word.upper():
                return False
            raise ValueError(text)
        value = float(text)
        if value != value or value in (float("inf"), float("-inf")):
            raise ValueError(text)
        return value


@dataclass(frozen=True)
class Reply:
    kind: ReplyKind
    format: str = ".4f"
    false_word: str | None = None
    true_word: str | None = None
    units: str = ""

    def encode(self, value: object) -> str:
        """How the table writes ``value`` (the double's side)."""
        if self.kind is ReplyKind.BOOL:
            return self.true_word if value else self.false_word
        if self.kind is ReplyKind.INTEGER:
            return str(int(value))
        if self.kind is ReplyKind.NUMBER:
            return format(float(value), self.format)
        return str(value)

    def describe(self) -> str:
        if self.kind is ReplyKind.NONE:
            return "no value"
        if self.kind is ReplyKind.BOOL:
            return f"`{self.true_word}` or `{self.false_word}`"
        return self.kind.value + (f", {self.units}" if self.units else "")


@dataclass(frozen=True)
class Command:
    name: str
    header: str
    args: tuple[Arg, ...]
    reply: Reply
    doc: str = ""

    @property
    def is_query(self) -> bool:
        return self.reply.kind is not ReplyKind.NONE


@dataclass(frozen=True)
class Framing:
    terminator: bytes
    line_end: bytes
    prompt: bytes | None
    arg_separator: str = ""
    compound: str | None = None
    root: str | None = None

    @property
    def answer_end(self) -> bytes:
        """The bytes that end every answer: the prompt, or (without one) the reply line's end."""
        return self.prompt if self.prompt else self.line_end


@dataclass(frozen=True)
class Condition:
    code: int
    title: str = ""


@dataclass(frozen=True)
class ErrorSpec:
    style: ErrorStyle
    format: str
    conditions: dict[str, Condition]
    no_error: Condition | None = None
    join: str | None = None

    @property
    def pattern(self) -> re.Pattern:
        """The refusal format as a regular expression (the driver's side)."""
        pieces = re.split(r"(\{code\}|\{text\})", self.format)
        out = "".join({"{code}": r"(?P<code>[-+]?\d+)", "{text}": r"(?P<text>.*)"}.get(p, re.escape(p)) for p in pieces)
        return re.compile("^" + out + "$", re.S)

    def parse(self, text: str) -> tuple[int, str] | None:
        """(code, text) if ``text`` is an error report in this map's format, else None."""
        m = self.pattern.match(text)
        return (int(m.group("code")), m.group("text")) if m else None

    def render(self, condition: str, detail: str) -> str:
        """The refusal for ``condition`` (the double's side): its title and ``detail``, as the table writes them."""
        c = self.conditions[condition]
        text = f"{c.title};{detail}" if c.title and detail else (c.title or detail)
        return self.format.format(code=c.code, text=text)

    def render_no_error(self) -> str:
        return self.format.format(code=self.no_error.code, text=self.no_error.title)


@dataclass
class CommandMap:
    """A table's whole command set; look commands up by role with ``map[role]``."""

    name: str
    description: str
    framing: Framing
    errors: ErrorSpec
    status_bits: dict[str, int]
    commands: dict[str, Command]
    stop_sequence: list[tuple[str, dict]]
    sim_identity: str
    source: str = ""

    def __getitem__(self, role: str) -> Command:
        return self.commands[role]

    def line(self, role: str, *values: float | bool) -> str:
        """The command line (without terminator) for ``role`` with ``values``; InputError if the map refuses one."""
        if role not in self.commands:
            raise InputError(
                f"command map {self.name}",
                "command",
                role,
                ", ".join(self.commands),
                "not a command this map declares; nothing was sent",
            )
        cmd = self.commands[role]
        if len(values) != len(cmd.args):
            raise InputError(
                f"command map {self.name}",
                f"commands.{role}",
                f"{len(values)} values",
                f"{len(cmd.args)} ({', '.join(a.name for a in cmd.args) or 'none'})",
                "wrong number of arguments",
            )
        for arg, value in zip(cmd.args, values, strict=True):
            problem = arg.problem(value)
            if problem:
                raise InputError(
                    f"command map {self.name}",
                    f"commands.{role}.{arg.name}",
                    value,
                    arg.range_text(),
                    f"outside what the table accepts ({problem}); nothing was sent",
                )
        text = cmd.header
        if cmd.args:
            text += self.framing.arg_separator + ",".join(a.encode(v) for a, v in zip(cmd.args, values, strict=True))
        return text

    def setting_line(self, role: str, *values: float | bool) -> str:
        """The line that carries a setting: in a queue-style map it is joined to the error query, so that
        the answer says whether the table accepted it."""
        text = self.line(role, *values)
        if self.errors.style is ErrorStyle.QUEUE and not self.commands[role].is_query:
            text += self.errors.join + self.line(ERROR_QUERY_ROLE)
        return text

    @staticmethod
    def fold(text: str) -> str:
        """Headers are matched without regard to case, as both command styles' controllers do."""
        return text.upper()

    def match(self, text: str) -> tuple[Command, str] | None:
        """The declared command a received line (one of a compound line's parts) is, and its argument text."""
        if self.framing.root and text.startswith(self.framing.root):
            text = text[len(self.framing.root) :]
        folded = self.fold(text)
        for cmd in sorted(self.commands.values(), key=lambda c: -len(c.header)):
            head = self.fold(cmd.header)
            if not folded.startswith(head):
                continue
            rest = text[len(head) :]
            sep = self.framing.arg_separator
            if rest and sep and not rest.startswith(sep):
                continue
            return cmd, rest.strip()
        return None
