"""SCPI message syntax shared by the doubles: headers (long/short forms, optional nodes), parameters,
channel lists, and the standard error numbers.

An instrument accepts a header in its short form (``CONF``) or long form (``CONFIGURE``), in any
case, with optional nodes (``[SOURce:]VOLTage[:LEVel]``) given or not; nothing in between
(``CONFIG`` is an undefined header, -113, as on the instrument).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from bench.core.ranges import Range


class ScpiError(Exception):
    """A SCPI error: goes to the instrument's error queue as ``<code>,"<message>"``."""

    def __init__(self, code: int, message: str | None = None):
        super().__init__(code, message or STANDARD_ERRORS.get(code, "Error"))
        self.code = code
        self.message = message or STANDARD_ERRORS.get(code, "Error")

    def entry(self) -> str:
        return f'{self.code:+d},"{self.message}"'


STANDARD_ERRORS = {  # IEEE 488.2 / SCPI-99 numbers and texts, as the Keysight manuals list them
    0: "No error",
    -100: "Command error",
    -101: "Invalid character",
    -102: "Syntax error",
    -104: "Data type error",
    -108: "Parameter not allowed",
    -109: "Missing parameter",
    -113: "Undefined header",
    -203: "Command protected",
    -213: "Init ignored",
    -221: "Settings conflict",
    -222: "Data out of range",
    -224: "Illegal parameter value",
    -230: "Data corrupt or stale",
    -350: "Queue overflow",
    -410: "Query INTERRUPTED",
}
NO_ERROR = '+0,"No error"'


def _node_regex(node: str) -> str:
    """``VOLTage`` → ``(?:VOLTAGE|VOLT)``; a node whose letters are all capitals has one form."""
    short = "".join(c for c in node if c.isupper() or c.isdigit())
    long = node.upper()
    forms = {long, short} if short else {long}
    return "(?:" + "|".join(sorted(map(re.escape, forms), key=len, reverse=True)) + ")"


def header_regex(pattern: str) -> re.Pattern:
    """A matcher (use ``fullmatch``) for a header pattern such as ``[SOURce:]VOLTage[:LEVel]`` or ``*IDN``."""
    if pattern.startswith("*"):
        return re.compile(re.escape(pattern.upper()), re.IGNORECASE)
    nodes: list[tuple[str, bool]] = []
    for token in re.findall(r"\[[^\]]+\]|[^\[\]]+", pattern):
        optional = token.startswith("[")
        nodes.extend((n, optional) for n in token.strip("[]").split(":") if n)
    out, required_seen = "", False
    for name, optional in nodes:
        r = _node_regex(name)
        if not required_seen:
            out += f"(?:{r}:)?" if optional else r
            required_seen = required_seen or not optional
        else:
            out += f"(?::{r})?" if optional else f":{r}"
    return re.compile(out, re.IGNORECASE)


@dataclass
class Message:
    """One command of a program message: its header, whether it is a query, its parameter texts."""

    header: str
    query: bool
    params: list[str]
    text: str


def _split(text: str, sep: str, strict: bool) -> list[str]:
    """``text`` split at ``sep`` outside quotes and parentheses; ``strict``: unbalanced parentheses
    or quotes are ``-102 Syntax error``."""
    out, cur, depth, quote = [], "", 0, None
    for c in text:
        if quote:
            cur += c
            if c == quote:
                quote = None
            continue
        if c in "\"'":
            quote = c
        elif c == "(":
            depth += 1
        elif c == ")":
            depth -= 1
            if strict and depth < 0:
                raise ScpiError(-102)
        elif c == sep and depth == 0:
            out.append(cur.strip())
            cur = ""
            continue
        cur += c
    if strict and (depth != 0 or quote):
        raise ScpiError(-102)
    out.append(cur.strip())
    return out


def split_commands(line: str) -> list[str]:
    """A program message split at ``;`` outside quotes and parentheses."""
    return [s for s in _split(line, ";", strict=False) if s]


HEADER = re.compile(r"^:?(\*[A-Za-z]+\??|[A-Za-z][A-Za-z0-9]*(?::[A-Za-z][A-Za-z0-9]*)*\??)(?:\s+(.*))?$", re.DOTALL)


def parse_command(text: str) -> Message:
    """Header and parameters of one command (``-102 Syntax error`` when it has no header shape)."""
    m = HEADER.match(text.strip())
    if not m:
        raise ScpiError(-102)
    header, rest = m.group(1), (m.group(2) or "").strip()
    query = header.endswith("?")
    return Message(header.rstrip("?"), query, split_params(rest) if rest else [], text)


def split_params(text: str) -> list[str]:
    """Parameters split at commas outside parentheses and quotes."""
    out = _split(text, ",", strict=True)
    if any(p == "" for p in out):
        raise ScpiError(-102)
    return out


def channel_list(text: str, valid: set[int] | None = None) -> list[int]:
    """``(@101,103:105)`` → [101, 103, 104, 105]; a channel the instrument lacks is -224."""
    t = text.replace(" ", "")
    if not (t.startswith("(@") and t.endswith(")")):
        raise ScpiError(-104, "Data type error")
    body = t[2:-1]
    if not body:
        return []
    out: list[int] = []
    for item in body.split(","):
        try:
            if ":" in item:
                a, b = (int(x) for x in item.split(":"))
                out.extend(range(a, b + 1) if a <= b else range(a, b - 1, -1))
            else:
                out.append(int(item))
        except ValueError:
            raise ScpiError(-102) from None
    if valid is not None and any(c not in valid for c in out):
        raise ScpiError(-224)
    return out


def is_channel_list(text: str) -> bool:
    return text.replace(" ", "").startswith("(@")


INFINITY = 9.9e37  # what SCPI instruments answer for INFinity


def number(text: str, lo: float, hi: float, default: float | None = None, allow_inf: bool = False) -> float:
    """A numeric parameter: a decimal number or MIN/MAX/DEF (and INF where allowed); outside
    [lo, hi] is -222 Data out of range."""
    word = text.strip().upper()
    if word in ("MIN", "MINIMUM"):
        return lo
    if word in ("MAX", "MAXIMUM"):
        return hi
    if word in ("DEF", "DEFAULT") and default is not None:
        return default
    if word in ("INF", "INFINITY") and allow_inf:
        return INFINITY
    try:
        value = float(word)
    except ValueError:
        raise ScpiError(-104) from None
    if value not in Range(lo, hi):  # NaN lies in no range
        raise ScpiError(-222)
    return value


def boolean(text: str) -> bool:
    word = text.strip().upper()
    if word in ("ON", "1"):
        return True
    if word in ("OFF", "0"):
        return False
    raise ScpiError(-224)


def nr3(value: float) -> str:
    """SCPI NR3, as the Keysight instruments format readings: ``+1.23456789E+00``."""
    return f"{value:+.8E}"


def definite_block(text: str) -> str:
    """IEEE 488.2 definite-length block: ``#`` digits-of-length length payload."""
    n = str(len(text.encode()))
    return f"#{len(n)}{n}{text}"


def parse_definite_block(text: str) -> str:
    """The payload of a definite-length block (``#214(@101,102,103)`` → ``(@101,102,103)``)."""
    if not text.startswith("#") or len(text) < 2 or not text[1].isdigit():
        raise ValueError(f"not a definite-length block: {text[:20]!r}")
    digits = int(text[1])
    if digits == 0:
        raise ValueError("indefinite-length block")
    length = int(text[2 : 2 + digits])
    payload = text[2 + digits : 2 + digits + length]
    if len(payload.encode()) != length:
        raise ValueError(f"block says {length} bytes, holds {len(payload.encode())}")
    return payload
