"""What ``--dut`` may say: a DUT channel, a serial number, or ``all`` (every DUT). The option types of the
command line, apart from the data they choose in (``bench.data.fixture``), so that parsing the command
line loads no data code."""

from __future__ import annotations

import argparse

from bench.config.dutslots import MAX_CHANNELS, SERIAL_RE, SERIAL_RULE


def dut_option(text: str) -> str:
    """argparse type of ``--dut``: a channel 1…16 or a serial number (refused with the rule: exit 2)."""
    t = text.strip()
    allowed = f"allowed: a DUT channel in [1, {MAX_CHANNELS}] or a serial number ({SERIAL_RULE})"
    if t.isdigit():
        if 1 <= int(t) <= MAX_CHANNELS:
            return str(int(t))
        raise argparse.ArgumentTypeError(f"{text} is outside the allowed range; {allowed}")
    if SERIAL_RE.match(t):
        return t
    raise argparse.ArgumentTypeError(f"found {text!r}; {allowed}")


ALL = "all"


def dut_all_option(text: str) -> str:
    """argparse type of ``bench diagnose --dut``: ``all`` (every DUT) or what `dut_option` allows."""
    if text.strip().lower() == ALL:
        return ALL
    try:
        return dut_option(text)
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"{exc}, or all") from None
