"""The schema of a rate-table command map's YAML file (``maps/*.yaml``), with its field checks.

What each key of a map file may hold: the framing strings (printable ASCII), the headers (no
spaces), the number formats (Python's), each command's arguments and reply, the error format and
conditions, the status bits and the stop sequence. ``drivers.ratetable.commandmap`` validates a
file against ``MAP_SCHEMA`` and then checks what one field cannot say alone.
"""

from __future__ import annotations

from bench.core.schema import F, ListOf, OneOf, Schema
from drivers.ratetable.maptypes import CONDITIONS, STATUS_BITS, ArgType, ErrorStyle, ReplyKind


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
