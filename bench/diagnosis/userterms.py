"""The diagnosis in the user's terms: sizes in °/s beside mV, and a plain-language summary.

The conversion is through the fitted scale factor: the baseline's d (paper eq. 13,
k(Ω,T) = Σ d_ij Ω^i T^j) at zero rate, k(0,T) = d00 + d01·T + d02·T², which is the local slope
∂V/∂Ω of the baseline V = Σ d_ij Ω^(i+1) T^j + V0 at Ω = 0. It is averaged over the settled
samples' DUT temperatures (the campaign's temperatures); a size in mV divided by it is in °/s.
Its range over the campaign's temperatures is given with it (``scale_factor`` in the JSON).

Everything here adds keys to the finished result (``*_dps`` beside each ``*_mv``/RMS in mV, and
``summary``); no key is renamed or removed (docs/effects.md, JSON contract).
"""

from __future__ import annotations

import numpy as np

from bench.diagnosis.locate import where_text
from bench.physics.model import scale_factor

# what each effect is, in a few plain words (the library's `physics` says why)
PLAIN = {
    "bias_temperature": "a zero-rate output that changes with temperature beyond the paper's model",
    "warmup_transient": "a warm-up transient after power-on",
    "thermal_lag": "a lag of the sense element behind the measured temperature",
    "temperature_rate_bias": "a bias while the temperature is changing (dT/dt)",
    "sf_asymmetry": "a scale factor that differs between positive and negative rates",
    "saturation": "compression of the output near full scale",
    "bias_instability": "correlated bias noise (bias instability)",
    "time_drift": "a slow drift over the campaign",
    "thermal_hysteresis": "a difference between heating and cooling (thermal hysteresis)",
    "rate_high_order": "rate terms beyond the paper's quadratic",
    "temperature_high_order": "temperature terms beyond the paper's quadratic",
    "table_periodic": "a ripple with the table angle",
    "step_change": "an abrupt change of bias or scale factor",
}

RMS_KEYS = ("rms_before", "rms_after", "heldout_rms_before", "heldout_rms_after")
BASELINE_KEYS = ("rms", "heldout_rms", "residual_rms_sample_mv", "white_noise_mv", "v0_se_mv")


def dps_key(key: str) -> str:
    """The °/s key beside an mV key: ``size_mv`` → ``size_dps``, ``rms_before`` → ``rms_before_dps``."""
    return key[:-3] + "_dps" if key.endswith("_mv") else key + "_dps"


def fitted_scale_factor(d: list | np.ndarray, temp_c: np.ndarray) -> dict:
    """The baseline's local slope ∂V/∂Ω at zero rate, k(0,T), over the temperatures ``temp_c``:
    its mean (the conversion used) and its range, in mV/(°/s)."""
    temp = np.asarray(temp_c, dtype=float)
    k = scale_factor(np.asarray(d, dtype=float), np.zeros_like(temp), temp)
    return {
        "mv_per_dps": float(np.mean(k)),
        "min_mv_per_dps": float(np.min(k)),
        "max_mv_per_dps": float(np.max(k)),
        "temperature_c": [float(np.min(temp)), float(np.max(temp))],
        "note": "the baseline's k(0,T) = d00 + d01·T + d02·T² (∂V/∂Ω at zero rate), averaged over the settled "
        "samples' DUT temperatures; every *_dps value is the mV value divided by mv_per_dps",
    }


def _param_dps(p: dict, k: float) -> None:
    unit = p.get("unit") or ""
    if not unit.startswith("mV"):
        return
    p["value_dps"] = p["value"] / k if p.get("value") is not None else None
    p["se_dps"] = p["se"] / k if p.get("se") is not None else None
    p["unit_dps"] = "°/s" + unit[2:]


def _located_dps(row: dict, full: dict | None, k: float) -> None:
    """°/s sizes of a located row and its where text (``full``: the locate() row it came from)."""
    for key in ("size_mv", "se_mv"):
        if key in row:
            row[dps_key(key)] = row[key] / k
    for b in row.get("bins", []):
        b["mean_dps"] = b["mean_mv"] / k
    src = full if full is not None else row
    if "where" in row and "description" in src and src.get("variable") != "noise_spectrum":
        row["where"] = where_text(src, k)


def add_user_terms(result: dict) -> dict:
    """Add the °/s fields, the where texts with units and sizes in °/s, and ``summary`` to a
    `diagnose_recording` result (in place); returns it."""
    res = result["json"]
    plot = result.get("_plot") or {}
    data = plot.get("data")
    temp = data.temp if data is not None else np.array([25.0])
    sf = fitted_scale_factor(res["baseline"]["d"], temp)
    k = sf["mv_per_dps"]
    res["scale_factor"] = sf
    b = res["baseline"]
    for key in BASELINE_KEYS:
        if key in b and b[key] is not None:
            b[dps_key(key)] = b[key] / k
    before = {r["variable"]: r for r in plot.get("located_before", [])}
    after = {r["variable"]: r for r in plot.get("located_after", [])}
    for row in res.get("located", []):
        _located_dps(row, before.get(row["variable"]), k)
    for f in res["findings"]:
        for key in RMS_KEYS:
            f[dps_key(key)] = f[key] / k
        for p in f["params"].values():
            _param_dps(p, k)
        loc = f["located"]
        _located_dps(loc, before.get(loc["variable"]), k)
        if loc["variable"] != "noise_spectrum":
            f["where"] = loc["where"]
            f["size_mv"] = loc["size_mv"]
            f["size_dps"] = loc["size_dps"]
    for u in res["unexplained"]["where"]:
        u["size_dps"] = u["size_mv"] / k
        if u["variable"] in after:
            u["where"] = where_text(after[u["variable"]], k)
    res["summary"] = summary(res)
    return result


def _size(mv: float, k: float) -> str:
    return f"{abs(mv) / k:.3g} °/s ({abs(mv):.3g} mV)"


def summary(res: dict) -> dict:
    """What is missing from the simulation, its size in °/s and the held-out residual before and after
    modelling it, in plain language (``text``) and as numbers."""
    k = res["scale_factor"]["mv_per_dps"]
    b = res["baseline"]
    before = b["heldout_rms"]
    after = min([f["heldout_rms_after"] for f in res["findings"]], default=before)
    parts = []
    for f in res["findings"]:
        what = PLAIN.get(f["effect"], f["effect"])
        if "size_mv" in f:
            parts.append(
                f"{what} ({f['effect']}), up to {_size(f['size_mv'], k)} at {f['located']['description']} "
                f"{f['located']['worst_bin']}"
            )
        else:
            parts.append(f"{what} ({f['effect']})")
    un = res["unexplained"]["where"]
    if parts:
        text = "Missing from the simulation: " + "; ".join(parts) + ". "
        text += (
            f"The held-out calibrated residual is {before / k:.3g} °/s ({before:.3g} mV) with the paper's model and "
            f"{after / k:.3g} °/s ({after:.3g} mV) with {'it' if len(parts) == 1 else 'them'} modelled."
        )
    elif un:
        text = (
            "Something is missing from the simulation that no effect of the library explains: it is largest at "
            f"{un[0]['where'].split(':')[0]}, {_size(un[0]['size_mv'], k)}. The held-out calibrated residual "
            f"stays {before / k:.3g} °/s ({before:.3g} mV)."
        )
    else:
        text = (
            "Nothing is missing from the simulation: the paper's model explains this recording to within its "
            f"noise (held-out calibrated residual {before / k:.3g} °/s, {before:.3g} mV)."
        )
    if parts and un:
        text += f" Still unexplained: {un[0]['where'].split(':')[0]}, {_size(un[0]['size_mv'], k)}."
    return {
        "text": text,
        "missing": [f["effect"] for f in res["findings"]],
        "heldout_rms_before": before,
        "heldout_rms_after": after,
        "heldout_rms_before_dps": before / k,
        "heldout_rms_after_dps": after / k,
        "scale_factor_mv_per_dps": k,
    }
