"""Soak criteria beyond a fixed time: stability (band + slope over a window) and adaptive
(model-based: fit the observed first-order thermal response and stop when the predicted residual
error is below a bound). Both are bounded by the soak's min and max time.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from bench.core.errors import SafetyTrip
from bench.core.states import EventKind

if TYPE_CHECKING:
    from bench.config.procedure import Soak
    from bench.control.engine import Engine


def filtered(values: np.ndarray, alpha: float = 0.3) -> np.ndarray:
    """A first-order low-pass (exponential smoothing) of the monitored temperature."""
    from scipy.signal import lfilter  # lazy: start-up time (scipy.signal only when a soak's temperature is filtered)

    if len(values) == 0:
        return values
    y, _ = lfilter([alpha], [1.0, alpha - 1.0], values, zi=np.array([(1 - alpha) * values[0]]))
    return y


def stable(times: np.ndarray, temps: np.ndarray, band_c: float, slope_c_per_min: float, window_s: float) -> bool:
    """Within ±band of the window mean and |slope| below the threshold, over the last window."""
    if len(times) < 3 or times[-1] - times[0] < window_s:
        return False
    sel = times >= times[-1] - window_s
    t, y = times[sel], filtered(temps)[sel]
    slope = np.polyfit(t - t[0], y, 1)[0] * 60.0
    return bool(np.ptp(y) <= 2 * band_c and abs(slope) <= slope_c_per_min)


def predicted_residual(times: np.ndarray, temps: np.ndarray) -> tuple[float, float, float]:
    """Fit T(t) = T∞ + A·exp(−(t − t_last)/τ); return (|A| now, τ, T∞) for the best τ on a grid."""
    t = times - times[-1]
    best = (math.inf, math.nan, math.nan, math.inf)
    for tau in np.geomspace(60.0, 20000.0, 40):
        X = np.column_stack([np.ones_like(t), np.exp(-t / tau)])
        coef, _res, *_ = np.linalg.lstsq(X, temps, rcond=None)
        sse = float(np.sum((X @ coef - temps) ** 2))
        if sse < best[3]:
            best = (abs(coef[1]), tau, coef[0], sse)
    return best[0], best[1], best[2]


def criterion_met(mode: str, c: dict, times: np.ndarray, temps: np.ndarray, elapsed: float) -> str | None:
    """Why a stability or adaptive soak may end now (None: keep soaking). Shared by the engine and the estimate."""
    if mode == "stable" and stable(times, temps, c["band_c"], c["slope_c_per_min"], c["window"]):
        return "stable"
    if mode == "adaptive" and times[-1] - times[0] >= c["window"]:
        residual, tau, _t_inf = predicted_residual(times, temps)
        if residual <= c["residual_c"] and stable(
            times, temps, c["band_c"], c["slope_c_per_min"], min(c["window"], elapsed)
        ):
            return f"predicted residual {residual:.3f} °C (τ {tau:.0f} s)"
    return None


def run_stability_soak(engine: Engine, step: Soak) -> None:
    """Soak until the criterion holds (or its time-out); watches the DUT or the chamber."""
    c = step.criterion
    start = engine.clock.now()
    times: list[float] = []
    temps: list[float] = []
    use_dut = c["signal"] == "dut"
    daq = engine.daq  # every command through the engine's comm-loss path
    if use_dut:
        daq.set_sample_rate(engine.settings["sample_rate_hz"])
        daq.power(engine.plan.channels)
        engine.dut_powered_since = engine.clock.now()
        daq.start()
        t0 = engine.clock.now()
        engine.note_stream_start()
        seq_next = 0
    rate = engine.settings["sample_rate_hz"]
    channel = engine.plan.channels[0]
    reason = "time-out"
    try:
        while True:
            pv = engine.tick()
            now = engine.clock.now()
            if use_dut:
                seq_to = math.floor((now - t0) * rate)
                block = engine.collect(seq_next, seq_to)
                seq_next = seq_to + 1
                daq.discard_before(seq_next)
                engine.note_frames(t0 + float(block.seq[-1]) / rate if len(block.seq) else None)
                if len(block.seq) == 0:
                    continue
                value = float(np.median(block.temp_c(channel)))
                engine.check_dut_temperature(value)
            else:
                value = pv
            times.append(now)
            temps.append(value)
            elapsed = now - start
            if elapsed < c["min"]:
                continue
            met = criterion_met(step.mode, c, np.array(times), np.array(temps), elapsed)
            if met is not None:
                reason = met
                break
            if elapsed >= c["max"]:
                if c["on_timeout"] == "abort":
                    raise SafetyTrip(f"soak at {step.temperature_c} °C not stable within {c['max'] / 60:.0f} min")
                break
    finally:
        if use_dut:
            daq.stop()
            engine.note_stream_stop()
    engine.log(
        EventKind.SOAK_END,
        f"soak at {step.temperature_c} °C ended after {(engine.clock.now() - start) / 60:.1f} min: {reason}",
        step.index,
        seconds=engine.clock.now() - start,
        reason=reason,
        last_temp_c=temps[-1] if temps else None,
    )
