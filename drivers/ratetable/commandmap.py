"""Rate-table command maps, declared once as data (``maps/*.yaml``) and validated on load.

A map names every command the table understands by its role (``rate_mode``, ``status``, …): its
header text, its arguments (format and limits), the reply it expects; the framing (terminator,
reply line end, prompt), how refusals are reported (answered in place of the reply, or kept in an
error queue read with a declared query), the status-word bits and the safe state's stop sequence.
The driver builds every line it sends from the map, and the double parses every line it receives
with the same map: a command the map does not declare can be neither sent nor understood.

This module loads a map: the file validated against its schema (``drivers.ratetable.mapschema``),
then built into a ``CommandMap`` (``drivers.ratetable.maptypes``) with the checks that span fields
(each role's arguments and reply, distinct headers, one bit per status flag, a stop sequence the
table accepts); and it names the built-in maps and judges a bench config's limits against a map.
"""

from __future__ import annotations

from pathlib import Path

from bench.core.errors import InputError, Place
from bench.core.schema import Document, load_validated, validate
from drivers.ratetable.mapschema import COMMAND_SCHEMA, MAP_SCHEMA
from drivers.ratetable.maptypes import (
    ERROR_QUERY_ROLE,
    ROLES,
    Arg,
    ArgType,
    Command,
    CommandMap,
    Condition,
    ErrorSpec,
    ErrorStyle,
    Framing,
    Reply,
    ReplyKind,
)

MAPS_DIR = Path(__file__).parent / "maps"
DEFAULT_MAP = "aerosmith"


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
    framing = _framing(doc, data["framing"])
    errors = _errors(doc, data["errors"])
    commands = _commands(doc, data["commands"], errors.style)
    _check_error_reading(doc, data["framing"], data["errors"], framing, errors.style)
    bits = data["status_bits"]
    _check_status_bits(doc, bits)
    stop = _stop_sequence(doc, data["stop_sequence"], commands)
    _check_sim_identity(doc, data["sim_identity"])
    return CommandMap(
        data["name"], data["description"], framing, errors, dict(bits), commands, stop, data["sim_identity"], str(path)
    )


def _framing(doc: Document, fr: dict) -> Framing:
    """The framing, its line ends checked non-empty."""
    for key in ("terminator", "line_end"):
        if not fr[key]:
            raise InputError(
                _place(doc, ("framing", key)), f"framing.{key}", "an empty string", "at least one character"
            )
    return Framing(
        fr["terminator"].encode("ascii"),
        fr["line_end"].encode("ascii"),
        fr["prompt"].encode("ascii") if fr["prompt"] else None,
        fr["arg_separator"],
        fr["compound"],
        fr["root"],
    )


def _errors(doc: Document, er: dict) -> ErrorSpec:
    """How refusals are reported, the format checked to carry both the code and the text."""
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
    return ErrorSpec(
        style,
        er["format"],
        conditions,
        Condition(er["no_error"]["code"], er["no_error"]["text"]) if er["no_error"] else None,
        er["join"],
    )


def _commands(doc: Document, specs: dict, style: ErrorStyle) -> dict[str, Command]:
    """Every command by role: each a role the driver knows, with the arguments and reply it expects and a
    header of its own, and none missing."""
    commands: dict[str, Command] = {}
    allowed = list(ROLES) + ([ERROR_QUERY_ROLE] if style is ErrorStyle.QUEUE else [])
    headers: dict[str, str] = {}
    for role, spec in specs.items():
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
    return commands


def _check_error_reading(doc: Document, fr: dict, er: dict, framing: Framing, style: ErrorStyle) -> None:
    """A setting's answer can be told from silence: a queue-style map joins the error query to it, an
    inline one ends every answer with a prompt."""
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


def _check_status_bits(doc: Document, bits: dict[str, int]) -> None:
    """Each status flag is one bit, and a bit of its own."""
    for name, bit in bits.items():
        if bit & (bit - 1):
            raise InputError(
                _place(doc, ("status_bits", name)), f"status_bits.{name}", bit, "a power of two", "not one bit"
            )
    if len(set(bits.values())) != len(bits):
        raise InputError(
            _place(doc, ("status_bits",)), "status_bits", bits, "a different bit for each flag", "bits shared"
        )


def _stop_sequence(doc: Document, steps: list[dict], commands: dict[str, Command]) -> list[tuple[str, dict]]:
    """The safe state's stop sequence: declared settings, each with its arguments once, at values the table accepts."""
    stop: list[tuple[str, dict]] = []
    for i, s in enumerate(steps):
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
    return stop


def _check_sim_identity(doc: Document, text: str) -> None:
    """The double's identity is a format with at most a {serial} field."""
    try:
        text.format(serial="1")
    except (KeyError, IndexError, ValueError) as exc:
        raise InputError(
            _place(doc, ("sim_identity",)),
            "sim_identity",
            text,
            "text with at most a {serial} field",
            f"bad format ({exc})",
        ) from None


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
