"""The one way a duration is written for people (terminal, panel, dashboard): ``format_duration``."""

from __future__ import annotations

import math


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
