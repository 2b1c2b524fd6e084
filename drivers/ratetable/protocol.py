"""Rate-table ASCII protocol constants (Aerosmith-style; see docs/ratetable-protocol.md)."""

from __future__ import annotations

TERMINATOR = b"\r\n"
PROMPT = b">"

# STA status word bits
ST_SERVO = 1
ST_MOVING = 2
ST_AT_RATE = 4
ST_FAULT = 8
ST_WATCHDOG = 16
STATUS_BITS = {ST_SERVO: "servo_on", ST_MOVING: "moving", ST_AT_RATE: "at_rate", ST_FAULT: "fault",
               ST_WATCHDOG: "watchdog_tripped"}


def value_reply(text: str) -> bytes:
    """A value line ending in CR LF, then the prompt."""
    return text.encode("ascii") + TERMINATOR + PROMPT


def error_reply(code: int, text: str) -> bytes:
    return f"?{code} {text}".encode("ascii") + TERMINATOR + PROMPT
