"""Statistical process control: individuals and moving-range (I-MR) charts and Nelson's rules.

For a series of individual values x₁…xₙ in time order:

* moving ranges MRᵢ = |xᵢ − xᵢ₋₁| (i ≥ 2), their mean MR̄;
* individuals chart: centre x̄, control limits x̄ ± 2.66·MR̄ (2.66 = 3/d₂, d₂ = 1.128 for ranges of
  two), so one sigma is σ̂ = 2.66·MR̄/3 and the limits are the 3σ̂ lines;
* moving-range chart: centre MR̄, upper limit 3.267·MR̄ (D₄ for ranges of two), lower limit 0.

Nelson's eight rules (L. S. Nelson, J. Quality Technology 16(4), 1984) are tested against the
centre line and σ̂ on the individuals chart; Western Electric's first three rules are Nelson's 1,
5 and 6 (its fourth, eight in a row on one side, is Nelson 2 with nine). A point is flagged for a
rule when the rule's pattern ends at it (and, for rules 5 and 6, the point itself is one of the
points beyond the zone): the point at which an operator watching the chart would have seen it.
The moving-range chart flags ranges above its upper limit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

I_FACTOR = 2.66  # x̄ ± 2.66·MR̄: the individuals chart's 3-sigma limits
MR_FACTOR = 3.267  # UCL of the moving-range chart: D₄·MR̄ for ranges of two


class Rule(IntEnum):
    """Nelson's rules, by number."""

    BEYOND_3_SIGMA = 1
    NINE_SAME_SIDE = 2
    SIX_TRENDING = 3
    FOURTEEN_ALTERNATING = 4
    TWO_OF_THREE_BEYOND_2_SIGMA = 5
    FOUR_OF_FIVE_BEYOND_1_SIGMA = 6
    FIFTEEN_WITHIN_1_SIGMA = 7
    EIGHT_BEYOND_1_SIGMA = 8

    @property
    def text(self) -> str:
        return RULE_TEXT[self]


RULE_TEXT = {
    Rule.BEYOND_3_SIGMA: "one point beyond the control limits (3σ)",
    Rule.NINE_SAME_SIDE: "nine points in a row on the same side of the centre line",
    Rule.SIX_TRENDING: "six points in a row steadily increasing or decreasing",
    Rule.FOURTEEN_ALTERNATING: "fourteen points in a row alternating up and down",
    Rule.TWO_OF_THREE_BEYOND_2_SIGMA: "two of three points in a row beyond 2σ on the same side",
    Rule.FOUR_OF_FIVE_BEYOND_1_SIGMA: "four of five points in a row beyond 1σ on the same side",
    Rule.FIFTEEN_WITHIN_1_SIGMA: "fifteen points in a row within 1σ of the centre line",
    Rule.EIGHT_BEYOND_1_SIGMA: "eight points in a row beyond 1σ, on either side",
}


@dataclass(frozen=True)
class Limits:
    """The limits of an I-MR chart."""

    centre: float
    sigma: float
    ucl: float
    lcl: float
    mr_bar: float
    mr_ucl: float


def moving_ranges(x: np.ndarray) -> np.ndarray:
    """|xᵢ − xᵢ₋₁| for i = 2…n (n − 1 values)."""
    return np.abs(np.diff(np.asarray(x, dtype=float)))


def imr_limits(x: np.ndarray) -> Limits:
    """The I-MR limits of a series of at least two values."""
    x = np.asarray(x, dtype=float)
    if len(x) < 2:
        raise ValueError("an I-MR chart needs at least two points")
    mr_bar = float(np.mean(moving_ranges(x)))
    centre = float(np.mean(x))
    half = I_FACTOR * mr_bar
    return Limits(centre, half / 3.0, centre + half, centre - half, mr_bar, MR_FACTOR * mr_bar)


def _runs(cond: np.ndarray, length: int) -> np.ndarray:
    """Indices i where cond holds at every one of the ``length`` points ending at i."""
    out = np.zeros(len(cond), dtype=bool)
    count = 0
    for i, c in enumerate(cond):
        count = count + 1 if c else 0
        out[i] = count >= length
    return out


def _k_of_m(cond: np.ndarray, k: int, m: int) -> np.ndarray:
    """Indices i where cond holds at i and at k or more of the (up to) m points ending at i."""
    c = np.asarray(cond, dtype=int)
    csum = np.concatenate([[0], np.cumsum(c)])
    idx = np.arange(len(c))
    in_window = csum[idx + 1] - csum[np.maximum(idx + 1 - m, 0)]
    return (c == 1) & (in_window >= k)


def rule_violations(x: np.ndarray, centre: float, sigma: float) -> dict[Rule, list[int]]:
    """For each Nelson rule, the indices of the points at which it fires (see the module docstring)."""
    x = np.asarray(x, dtype=float)
    z = x - centre
    d = np.diff(x)
    up = np.concatenate([[False], d > 0])
    down = np.concatenate([[False], d < 0])
    # rule 4: each difference has the opposite sign of the one before it
    flips = np.concatenate([[False, False], (d[1:] * d[:-1]) < 0])
    hits = {
        Rule.BEYOND_3_SIGMA: np.abs(z) > 3 * sigma,
        Rule.NINE_SAME_SIDE: _runs(z > 0, 9) | _runs(z < 0, 9),
        Rule.SIX_TRENDING: _runs(up, 5) | _runs(down, 5),  # six points: five steps
        Rule.FOURTEEN_ALTERNATING: _runs(flips, 12),  # fourteen points: thirteen steps, twelve sign changes
        Rule.TWO_OF_THREE_BEYOND_2_SIGMA: _k_of_m(z > 2 * sigma, 2, 3) | _k_of_m(z < -2 * sigma, 2, 3),
        Rule.FOUR_OF_FIVE_BEYOND_1_SIGMA: _k_of_m(z > sigma, 4, 5) | _k_of_m(z < -sigma, 4, 5),
        Rule.FIFTEEN_WITHIN_1_SIGMA: _runs(np.abs(z) < sigma, 15),
        Rule.EIGHT_BEYOND_1_SIGMA: _runs(np.abs(z) > sigma, 8),
    }
    return {rule: [int(i) for i in np.flatnonzero(h)] for rule, h in hits.items()}


@dataclass
class Chart:
    """An I-MR chart of one series: values, moving ranges, limits and the points each rule flags."""

    values: np.ndarray
    limits: Limits
    violations: dict[Rule, list[int]] = field(default_factory=dict)
    mr_violations: list[int] = field(default_factory=list)  # indices i of MRᵢ (between points i−1 and i) above UCL

    @property
    def moving_ranges(self) -> np.ndarray:
        return moving_ranges(self.values)

    @property
    def flagged(self) -> list[int]:
        """Every point flagged by any rule, in order."""
        return sorted({i for idx in self.violations.values() for i in idx} | set(self.mr_violations))

    def to_json(self) -> dict:
        lim = self.limits
        return {
            "n": len(self.values),
            "centre": lim.centre,
            "sigma": lim.sigma,
            "ucl": lim.ucl,
            "lcl": lim.lcl,
            "mr_bar": lim.mr_bar,
            "mr_ucl": lim.mr_ucl,
            "violations": [
                {"rule": int(r), "text": r.text, "points": idx} for r, idx in self.violations.items() if idx
            ],
            "mr_violations": self.mr_violations,
        }


def imr_chart(values) -> Chart:
    """An I-MR chart with its limits estimated from the series itself, and its rule violations."""
    x = np.asarray(values, dtype=float)
    lim = imr_limits(x)
    mr = moving_ranges(x)
    return Chart(
        x, lim, rule_violations(x, lim.centre, lim.sigma), [int(i) + 1 for i in np.flatnonzero(mr > lim.mr_ucl)]
    )
