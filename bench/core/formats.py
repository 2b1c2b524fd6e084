"""One way each quantity is shown on the terminal, in the dashboard and in JSON: sizes, durations,
times. Pure formatting (stdlib only), so the command line can show them without importing the engine."""

from __future__ import annotations

import math
from datetime import datetime, timezone


def format_mb(nbytes: float | None) -> str:
    """A store size in MB (10^6 bytes): '12.1 MB', '0.09 MB', '<0.01 MB'; '?' when unknown."""
    if nbytes is None or not math.isfinite(nbytes):
        return "?"
    mb = nbytes / 1e6
    if mb >= 1 or mb == 0:
        return f"{mb:.1f} MB"
    return f"{mb:.2f} MB" if mb >= 0.01 else "<0.01 MB"


def format_duration(seconds: float | None) -> str:
    """'42 h 08 min', '34 min', '5 min 05 s', '2 min', '20 s', '3.2 s' (campaigns are counted in hours, not days);
    '?' when unknown."""
    if seconds is None or not math.isfinite(seconds):
        return "?"
    if seconds < 60:
        return f"{seconds:.1f} s" if seconds < 10 else f"{seconds:.0f} s"
    total = int(round(seconds))  # noqa: RUF046  a numpy float rounds to a float under numpy < 2
    h, rest = divmod(total, 3600)
    m, s = divmod(rest, 60)
    if h:
        return f"{h} h {m:02d} min"
    return f"{m} min" if m >= 10 or s == 0 else f"{m} min {s:02d} s"


def format_time(epoch: float | None) -> str:
    """A wall-clock time in UTC as 'YYYY-MM-DD HH:MM:SS UTC'; '—' when unknown."""
    return "—" if epoch is None else datetime.fromtimestamp(epoch, timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


def format_span(start: float | None, end: float | None) -> tuple[str, str]:
    """(start, end) compactly in UTC: '12-14 06:36' and '08:12', the end's date only when it differs."""

    def fmt(epoch: float, pattern: str) -> str:
        return datetime.fromtimestamp(epoch, timezone.utc).strftime(pattern)

    first = "—" if start is None else fmt(start, "%m-%d %H:%M")
    if end is None:
        return first, "—"
    same_day = start is not None and fmt(start, "%Y%m%d") == fmt(end, "%Y%m%d")
    return first, fmt(end, "%H:%M" if same_day else "%m-%d %H:%M")


def iso_time(epoch: float | None) -> str | None:
    """ISO 8601 UTC ('2026-12-14T06:36:01Z'), for JSON."""
    return None if epoch is None else datetime.fromtimestamp(epoch, timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
