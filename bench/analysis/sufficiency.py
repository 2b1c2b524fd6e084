"""Whether the dwells determine the fits: enough distinct temperatures and rates (eq. 13 is quadratic
in both)."""

from __future__ import annotations

import numpy as np

from bench.analysis.dwells import (
    DwellStats,
)

MIN_TEMPERATURES = 3  # k(T) is quadratic in T (eq. 13)
MIN_RATES = 3  # distinct non-zero rates per direction: k(Ω) is quadratic in Ω
TEMPERATURE_RESOLUTION_C = 0.5  # temperatures closer than this are one temperature (chamber tolerance scale)
RATE_RESOLUTION_DPS = 0.1  # rates closer than this are one rate (table rate accuracy scale)


def distinct_count(values, resolution: float) -> int:
    """How many physically distinct values: sorted, a new one starts only ``resolution`` or more above the last."""
    v = np.sort(np.asarray(list(values), float))
    return 0 if v.size == 0 else 1 + int(np.sum(np.diff(v) >= resolution))


def data_sufficiency(stats: list[DwellStats]) -> list[str]:
    """What the recording lacks to determine the paper model (temperatures, rates, directions).

    One check for `bench fit` (its warnings) and `bench diagnose --save-model` (which refuses)."""
    usable = [s for s in stats if not any(f.startswith("clipped") for f in s.flags)]
    problems = []
    n_temps = distinct_count({s.temperature_sp_c for s in usable}, TEMPERATURE_RESOLUTION_C)
    if n_temps < MIN_TEMPERATURES:
        problems.append(
            f"only {n_temps} temperature(s) at least {TEMPERATURE_RESOLUTION_C:g} °C apart: the combined "
            f"k(Ω,T) fit needs at least {MIN_TEMPERATURES}"
        )
    for name, sign in (("positive", 1.0), ("negative", -1.0)):
        n_rates = distinct_count({s.rate_dps for s in usable if s.rate_dps * sign > 0}, RATE_RESOLUTION_DPS)
        if n_rates < MIN_RATES:
            problems.append(
                f"only {n_rates} {name} rate(s) at least {RATE_RESOLUTION_DPS:g} °/s apart: k(Ω) in that "
                f"direction needs at least {MIN_RATES}"
            )
    return problems
