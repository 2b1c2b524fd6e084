"""One range check: whether a number lies within limits (either may be open-ended, the lower one
excluded), and how the limits are written. Not-a-number lies within no range."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Range:
    """``[low, high]`` (``(low, high]`` with ``low_open``); None is no limit on that side."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False

    def __contains__(self, value: float) -> bool:
        v = float(value)
        return not math.isnan(v) and not self.below(v) and (self.high is None or v <= self.high)

    def below(self, value: float) -> bool:
        """Whether ``value`` lies under the lower limit (or at it, when it is excluded)."""
        v = float(value)
        return self.low is not None and (v < self.low or (self.low_open and v == self.low))

    def text(self) -> str:
        """``[-20, 85]``, ``(0, inf]``: the limits as an error message writes them."""
        lo = "-inf" if self.low is None else f"{self.low:g}"
        hi = "inf" if self.high is None else f"{self.high:g}"
        return f"{'(' if self.low_open else '['}{lo}, {hi}]"
