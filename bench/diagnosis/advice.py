"""The confounded sets in words: the procedure change that separates each pair, and the alternatives' text."""

from __future__ import annotations

from bench.diagnosis.selection import CONFOUND_MARGIN, Confounded

SEPARATING_CHANGE = {
    frozenset(
        {"bias_temperature", "time_drift"}
    ): "Visit the temperatures in a non-monotonic order (e.g. −20, 50, 0, 30, 10, 40, 20, −10 °C) or repeat the "
    "first temperature at the end, so that temperature and campaign time no longer rise together.",
    frozenset(
        {"temperature_high_order", "time_drift"}
    ): "Visit the temperatures in a non-monotonic order or repeat one at the end, so that temperature and "
    "campaign time no longer rise together.",
    frozenset(
        {"thermal_hysteresis", "time_drift"}
    ): "Interleave heating and cooling visits (up, down, up again) so that the thermal branch is not tied to "
    "campaign time.",
    frozenset(
        {"thermal_hysteresis", "bias_temperature"}
    ): "Visit each temperature on both branches (an up-and-down ladder) so that branch and temperature vary "
    "independently.",
    frozenset(
        {"warmup_transient", "temperature_rate_bias"}
    ): "Separate power-on from temperature change: power the DUT before a short soak (soak.power_dut), so that "
    "dT/dt occurs away from power-on (procedures/paper-2014-separating.yaml).",
    frozenset(
        {"warmup_transient", "thermal_lag"}
    ): "Power the DUT before a short soak (soak.power_dut), so that the sense element's lag shows in dT/dt away from "
    "power-on, and start sweeps at zero rate or alternate their direction, so the transient after power-on meets "
    "both signs and all sizes of rate (procedures/paper-2014-separating.yaml).",
    frozenset(
        {"thermal_lag", "temperature_rate_bias"}
    ): "Sweep in both directions (alternate between temperatures) so the early, transient dwells cover both signs "
    "of rate; the lag is odd in rate, a dT/dt bias is not.",
    frozenset(
        {"saturation", "rate_high_order"}
    ): "Add dwells near full scale at several temperatures, and beyond the calibrated range if the table allows, so "
    "compression tied to the output voltage separates from a pure rate polynomial.",
    frozenset(
        {"warmup_transient", "time_drift"}
    ): "Repeat dwells late in a power-on at the start's rate, so a transient after power-on separates from slow drift.",
    frozenset(
        {"warmup_transient", "bias_temperature"}
    ): "Power the DUT before the soak, so the warm-up is over before the sweep, and visit the temperatures in a "
    "non-monotonic order, so that a bias changing from stage to stage is not also changing with campaign time.",
    frozenset(
        {"step_change", "bias_temperature"}
    ): "Visit the temperatures in a non-monotonic order or repeat one at the end: a step in campaign time then no "
    "longer lines up with a temperature boundary.",
    frozenset(
        {"step_change", "time_drift"}
    ): "Repeat the first temperature at the end of the campaign, so an abrupt change and a slow drift predict "
    "different values there.",
}


def separating_change(a: str, b: str) -> str:
    return SEPARATING_CHANGE.get(
        frozenset({a, b}), f"Vary what {a} and {b} depend on independently in the procedure (see docs/effects.md)."
    )


def separating_pairs(group: list[str]) -> list[dict]:
    first = group[0]
    return [{"effects": [first, other], "procedure_change": separating_change(first, other)} for other in group[1:]]


def alternative_text(g: Confounded) -> str:
    """A confounded set in words: the modelled effect, the rivals with their BIC weights, and the procedure
    change that would separate them."""
    others = ", ".join(f"{e} (weight {w:.2f})" for e, w in zip(g.effects[1:], g.weights[1:], strict=True))
    return (
        f"{g.effects[0]} (weight {g.weights[0]:.2f}) was modelled; {others} fit{'s' if len(g.effects) == 2 else ''} "
        f"this recording equally well (within {CONFOUND_MARGIN:g} in BIC; confounded on its design): "
        f"{separating_pairs(g.effects)[0]['procedure_change']}"
    )
