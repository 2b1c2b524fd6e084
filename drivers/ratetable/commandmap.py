"""Rate-table command maps, declared once as data (``maps/*.yaml``) and validated on load.

A map names every command the table understands by its role (``rate_mode``, ``status``, …): its
header text, its arguments (format and limits), the reply it expects; the framing (terminator,
reply line end, prompt), how refusals are reported (answered in place of the reply, or kept in an
error queue read with a declared query), the status-word bits and the safe state's stop sequence.
The driver builds every line it sends from the map, and the double parses every line it receives
with the same map: a command the map does not declare can be neither sent nor understood.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from bench.core.errors import InputError, Place
from bench.core.ranges import Range
from bench.core.schema import Document, F, ListOf, OneOf, Schema, load_validated, validate

MAPS_DIR = Path(__file__).parent / "maps"
DEFAULT_MAP = "aerosmith"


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


def _format_problem(spec: str) -> str | None:
    try:
        format(1.5, spec)
    except (ValueError, TypeError) as exc:
        return f"not a Python number format ({exc})"
    return None


def _ascii_problem(text: str) -> str | None:
    if not text.isascii() or any(not (c.isprintable() or c in "\r\n") for c in text):
        return "not printable ASCII"
    return None


def _header_problem(text: str) -> str | None:
    if not text or not text.isascii() or any(c.isspace() or not c.isprintable() for c in text):
        return "not a header (printable ASCII, no spaces)"
    return None


ARG_SCHEMA = Schema(
    {
        "name": F("str", required=True),
        "type": F("str", required=True, choices=tuple(t.value for t in ArgType)),
        "format": F("str", default=".4f", check=_format_problem, doc="Python format of a number, e.g. .4f"),
        "min": F("float", default=None),
        "max": F("float", default=None),
        "min_open": F("bool", default=False, doc="the minimum itself is refused"),
        "false_word": F("str", default=None, check=_header_problem),
        "true_word": F("str", default=None, check=_header_problem),
        "default": F("float", default=None, doc="what the table assumes when the argument is left out"),
        "units": F("str", default=""),
    },
    name="argument",
)

REPLY_SCHEMA = Schema(
    {
        "kind": F("str", required=True, choices=tuple(k.value for k in ReplyKind)),
        "format": F("str", default=".4f", check=_format_problem),
        "false_word": F("str", default=None, check=_header_problem),
        "true_word": F("str", default=None, check=_header_problem),
        "units": F("str", default=""),
    },
    name="reply",
)

COMMAND_SCHEMA = Schema(
    {
        "header": F("str", required=True, check=_header_problem),
        "args": F(ListOf(F(ARG_SCHEMA), 0, 4), default=list),
        "reply": F(OneOf([F("str", choices=tuple(k.value for k in ReplyKind)), F(REPLY_SCHEMA)]), default="none"),
        "doc": F("str", default=""),
    },
    name="command",
)

MAP_SCHEMA = Schema(
    {
        "name": F("str", required=True),
        "description": F("str", default=""),
        "framing": F(
            Schema(
                {
                    "terminator": F("str", required=True, check=_ascii_problem, doc="sent after each command line"),
                    "line_end": F("str", required=True, check=_ascii_problem, doc="ends each reply line"),
                    "prompt": F("str", default=None, check=_ascii_problem, doc="ends every answer; unset: no prompt"),
                    "arg_separator": F(
                        "str", default="", check=_ascii_problem, doc="between a header and its first argument"
                    ),
                    "compound": F("str", default=None, check=_ascii_problem, doc="joins several commands on one line"),
                    "root": F("str", default=None, check=_ascii_problem, doc="a header may start with it (SCPI ':')"),
                },
                name="framing",
            ),
            required=True,
        ),
        "errors": F(
            Schema(
                {
                    "style": F("str", required=True, choices=tuple(s.value for s in ErrorStyle)),
                    "format": F("str", required=True, doc="a refusal as the table writes it, with {code} and {text}"),
                    "no_error": F(
                        Schema({"code": F("int", required=True), "text": F("str", default="")}, name="no error"),
                        default=None,
                        doc="what the error query answers when the queue is empty",
                    ),
                    "join": F("str", default=None, doc="joins a setting to the error query on one line"),
                    "conditions": F(
                        Schema(
                            {
                                c: F(
                                    Schema(
                                        {"code": F("int", required=True), "title": F("str", default="")},
                                        name="condition",
                                    ),
                                    required=True,
                                )
                                for c in CONDITIONS
                            },
                            name="error conditions",
                        ),
                        required=True,
                    ),
                },
                name="errors",
            ),
            required=True,
        ),
        "status_bits": F(
            Schema({b: F("int", required=True, min=1, max=2**31) for b in STATUS_BITS}, name="status bits"),
            required=True,
        ),
        "sim_identity": F(
            "str", required=True, doc="what the simulated double answers to identify; {serial} is its serial"
        ),
        "commands": F(Schema({}, name="command table", extra=True), required=True),
        "stop_sequence": F(
            ListOf(
                F(
                    Schema(
                        {
                            "command": F("str", required=True),
                            "args": F(Schema({}, name="arguments", extra=True), default=None),
                        },
                        name="stop command",
                    )
                ),
                1,
                8,
            ),
            required=True,
        ),
    },
    name="command map",
)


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


def _place(doc: Document, path: tuple) -> Place:
    return doc.place(path)


def _build_arg(doc: Document, role: str, i: int, a: dict) -> Arg:
    path = ("commands", role, "args", i)
    arg = Arg(
        a["name"],
        ArgType(a["type"]),
        a["format"],
        a["min"],
        a["max"],
        a["min_open"],
        a["false_word"],
        a["true_word"],
        a["default"],
        a["units"],
    )
    if arg.type is ArgType.BOOL and (not arg.true_word or not arg.false_word or arg.true_word == arg.false_word):
        raise InputError(
            _place(doc, path),
            f"commands.{role}.args[{i}]",
            "no distinct true_word and false_word",
            "true_word and false_word, two different words",
            "a bool argument needs its two words",
        )
    if arg.min is not None and arg.max is not None and arg.min >= arg.max:
        raise InputError(
            _place(doc, path + ("min",)),
            f"commands.{role}.args[{i}].min",
            arg.min,
            f"< max ({arg.max:g})",
            "inverted limits",
        )
    if arg.default is not None and arg.problem(arg.default):
        raise InputError(
            _place(doc, path + ("default",)),
            f"commands.{role}.args[{i}].default",
            arg.default,
            arg.range_text(),
            "default outside the argument's own limits",
        )
    return arg


def _build_reply(doc: Document, role: str, r: str | dict) -> Reply:
    spec = {"kind": r} if isinstance(r, str) else r
    reply = Reply(
        ReplyKind(spec["kind"]),
        spec.get("format") or ".4f",
        spec.get("false_word"),
        spec.get("true_word"),
        spec.get("units") or "",
    )
    if reply.kind is ReplyKind.BOOL and (
        not reply.true_word or not reply.false_word or reply.true_word == reply.false_word
    ):
        raise InputError(
            _place(doc, ("commands", role, "reply")),
            f"commands.{role}.reply",
            r,
            "{kind: bool, false_word: ..., true_word: ...} with two different words",
            "a bool reply needs its two words",
        )
    return reply


def _check_role(doc: Document, role: str, cmd: Command) -> None:
    if role == ERROR_QUERY_ROLE:
        want_args, want_reply = (), ReplyKind.TEXT
    else:
        want_args, want_reply = ROLES[role]
    got_args = tuple((a.name, a.type) for a in cmd.args)
    if got_args != want_args:
        shown = ", ".join(f"{n} ({t.value})" for n, t in want_args) or "none"
        raise InputError(
            _place(doc, ("commands", role, "args")),
            f"commands.{role}.args",
            ", ".join(f"{n} ({t.value})" for n, t in got_args) or "none",
            shown,
            f"the {role} command's arguments are not the ones the driver sends",
        )
    if cmd.reply.kind is not want_reply:
        raise InputError(
            _place(doc, ("commands", role, "reply")),
            f"commands.{role}.reply",
            cmd.reply.kind.value,
            want_reply.value,
            f"the {role} command's reply is not the kind the driver reads",
        )


def load_command_map(name_or_path: str | Path) -> CommandMap:
    """Load a map by name (``aerosmith``, ``scpi_table``) or from a YAML path; errors name the file and key."""
    path = Path(name_or_path)
    if not path.suffix:
        path = MAPS_DIR / f"{name_or_path}.yaml"
        if not path.exists():
            raise InputError(
                str(name_or_path), "map", str(name_or_path), ", ".join(builtin_maps()), "unknown rate-table command map"
            )
    data, doc = load_validated(path, MAP_SCHEMA, "rate-table command map")
    fr = data["framing"]
    for key in ("terminator", "line_end"):
        if not fr[key]:
            raise InputError(
                _place(doc, ("framing", key)), f"framing.{key}", "an empty string", "at least one character"
            )
    framing = Framing(
        fr["terminator"].encode("ascii"),
        fr["line_end"].encode("ascii"),
        fr["prompt"].encode("ascii") if fr["prompt"] else None,
        fr["arg_separator"],
        fr["compound"],
        fr["root"],
    )
    er = data["errors"]
    style = ErrorStyle(er["style"])
    if "{code}" not in er["format"] or "{text}" not in er["format"]:
        raise InputError(
            _place(doc, ("errors", "format")),
            "errors.format",
            er["format"],
            "a format with {code} and {text}",
            "the refusal format must carry both",
        )
    conditions = {c: Condition(v["code"], v["title"]) for c, v in er["conditions"].items()}
    errors = ErrorSpec(
        style,
        er["format"],
        conditions,
        Condition(er["no_error"]["code"], er["no_error"]["text"]) if er["no_error"] else None,
        er["join"],
    )
    commands: dict[str, Command] = {}
    allowed = list(ROLES) + ([ERROR_QUERY_ROLE] if style is ErrorStyle.QUEUE else [])
    headers: dict[str, str] = {}
    for role, spec in data["commands"].items():
        if role not in allowed:
            raise InputError(
                _place(doc, ("commands", role)),
                f"commands.{role}",
                role,
                ", ".join(allowed),
                "not a command the driver and the double know",
            )
        c = validate(doc, COMMAND_SCHEMA, spec, ("commands", role))
        cmd = Command(
            role,
            c["header"],
            tuple(_build_arg(doc, role, i, a) for i, a in enumerate(c["args"])),
            _build_reply(doc, role, c["reply"]),
            c["doc"],
        )
        _check_role(doc, role, cmd)
        key = cmd.header.upper()
        if key in headers:
            raise InputError(
                _place(doc, ("commands", role, "header")),
                f"commands.{role}.header",
                cmd.header,
                "a header no other command uses",
                f"already used by {headers[key]}",
            )
        headers[key] = role
        commands[role] = cmd
    missing = [r for r in allowed if r not in commands]
    if missing:
        raise InputError(
            _place(doc, ("commands",)),
            "commands",
            f"no {', '.join(missing)}",
            ", ".join(allowed),
            "the map must declare every command the driver uses",
        )
    if style is ErrorStyle.QUEUE:
        for key in ("join", "no_error"):
            if not er[key]:
                raise InputError(
                    _place(doc, ("errors",)),
                    f"errors.{key}",
                    "nothing",
                    "set, for style: queue",
                    "a queue-style map reads its error queue after each setting",
                )
        if not fr["compound"] or not er["join"].startswith(fr["compound"]):
            raise InputError(
                _place(doc, ("errors", "join")),
                "errors.join",
                er["join"],
                f"text starting with framing.compound ({fr['compound']!r})",
                "the error query is joined to a setting as a compound command",
            )
    elif not framing.prompt:
        raise InputError(
            _place(doc, ("framing", "prompt")),
            "framing.prompt",
            "nothing",
            "a prompt, for style: inline",
            "without a prompt or an error query, a setting's answer could not be told from silence",
        )
    bits = data["status_bits"]
    for name, bit in bits.items():
        if bit & (bit - 1):
            raise InputError(
                _place(doc, ("status_bits", name)), f"status_bits.{name}", bit, "a power of two", "not one bit"
            )
    if len(set(bits.values())) != len(bits):
        raise InputError(
            _place(doc, ("status_bits",)), "status_bits", bits, "a different bit for each flag", "bits shared"
        )
    stop: list[tuple[str, dict]] = []
    for i, s in enumerate(data["stop_sequence"]):
        role = s["command"]
        if role not in commands or commands[role].is_query:
            raise InputError(
                _place(doc, ("stop_sequence", i, "command")),
                f"stop_sequence[{i}].command",
                role,
                ", ".join(r for r, c in commands.items() if not c.is_query),
                "not a setting the map declares",
            )
        given = dict(s["args"] or {})
        names = [a.name for a in commands[role].args]
        if sorted(given) != sorted(names):
            raise InputError(
                _place(doc, ("stop_sequence", i, "args")),
                f"stop_sequence[{i}].args",
                ", ".join(given) or "none",
                ", ".join(names) or "none",
                "the command's arguments, each once",
            )
        for a in commands[role].args:
            value = given[a.name]
            ok_type = (
                isinstance(value, bool)
                if a.type is ArgType.BOOL
                else isinstance(value, (int, float)) and not isinstance(value, bool)
            )
            if not ok_type or a.problem(value):
                raise InputError(
                    _place(doc, ("stop_sequence", i, "args", a.name)),
                    f"stop_sequence[{i}].args.{a.name}",
                    value,
                    a.range_text(),
                    "a value the table would refuse",
                )
        stop.append((role, given))
    try:
        data["sim_identity"].format(serial="1")
    except (KeyError, IndexError, ValueError) as exc:
        raise InputError(
            _place(doc, ("sim_identity",)),
            "sim_identity",
            data["sim_identity"],
            "text with at most a {serial} field",
            f"bad format ({exc})",
        ) from None
    return CommandMap(
        data["name"], data["description"], framing, errors, dict(bits), commands, stop, data["sim_identity"], str(path)
    )


def builtin_maps() -> list[str]:
    """Names of the maps shipped with the package."""
    return sorted(p.stem for p in MAPS_DIR.glob("*.yaml"))


MAP_OPTION_DOC = " | ".join(builtin_maps()) + " | path to a command map YAML inside the bench config's folder"


def map_option_problem(value: str) -> str | None:
    """Why ``value`` cannot name a command map in a config (a built-in name, or a path to a YAML file)."""
    if Path(value).suffix or "/" in value or "\\" in value:
        return None
    return None if value in builtin_maps() else "unknown rate-table command map"


def bench_limit_problems(cmap: CommandMap, rate_table: dict) -> list[tuple[str, float, str]]:
    """(key, value, allowed) for each of a bench config's ``rate_table`` limits the map's table would refuse,
    so that a config is refused when it is loaded rather than when the limit is first sent."""
    out = []
    for key, role, value in (
        ("max_rate_dps", "rate_mode", rate_table["max_rate_dps"]),
        ("max_accel_dps2", "acceleration", rate_table["max_accel_dps2"]),
        ("watchdog", "watchdog", rate_table["watchdog"] or 0.0),
    ):
        arg = cmap[role].args[0]
        bad = arg.problem(value) or (role == "rate_mode" and arg.problem(-value))
        if bad:
            out.append((key, value, f"{arg.range_text()} (map {cmap.name}, commands.{role}.{arg.name})"))
    return out
