"""Dwell extraction: from raw samples to per-dwell statistics.

Settle rule (docs/report.md): a dwell's statistics use only samples taken at or after its dwell
start (the table at rate and the settle time elapsed); the acceleration and settle samples are
kept in the store but excluded. From a recording CSV without ``in_dwell`` the rule is applied from
the timing: samples from the first 30 s after each change of ``rate_cmd_dps`` (plus the
acceleration time at 10 °/s²) are dropped.

The standard error accounts for correlated noise: SE² = s²/n · τ_int, with the integrated
autocorrelation time τ_int summed over lags until the autocorrelation first turns negative.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bench.analysis.kalman import kalman_filter
from bench.physics import ADC_MAX

SETTLE_S_CSV = 30.0
ACCEL_CSV_DPS2 = 10.0


def csv_settle_s(rate_change_dps):
    """Seconds dropped at a dwell's start when a recording has no ``in_dwell`` column (docs/report.md)."""
    return SETTLE_S_CSV + abs(rate_change_dps) / ACCEL_CSV_DPS2


@dataclass
class DwellStats:
    dut: int
    temperature_sp_c: float
    rate_dps: float
    mean_mv: float
    se_mv: float
    std_mv: float
    n: int
    tau_int: float
    temp_c: float
    t_mid_s: float
    t_start_s: float
    since_power_s: float
    lost_frames: int
    clipped: int
    flags: list[str] = field(default_factory=list)


def integrated_autocorr_time(x: np.ndarray, max_lag: int = 200) -> float:
    x = np.asarray(x, dtype=float) - np.mean(x)
    n = len(x)
    if n < 20 or not np.any(x):
        return 1.0
    f = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[: min(max_lag, n // 4)]
    ac = ac / ac[0]
    tau = 1.0
    for k in range(1, len(ac)):
        if ac[k] <= 0:
            break
        tau += 2 * ac[k]
    return float(tau)


def dwell_stats(dut: int, sp: float, rate: float, t: np.ndarray, mv: np.ndarray, temp: np.ndarray,
                power_on_t: float, lost: int, clipped: int, kalman: bool, extra_flags=()) -> DwellStats | None:
    if len(mv) < 3:
        return None
    signal = kalman_filter(mv) if kalman else mv
    tau = integrated_autocorr_time(mv)  # noise correlation of the raw signal
    mean = float(np.mean(signal))
    std = float(np.std(mv, ddof=1))
    se = std * np.sqrt(tau / len(mv))
    flags = list(extra_flags)
    if lost:
        flags.append(f"lost_frames={lost}")
    if clipped:
        flags.append(f"clipped={clipped}")
    return DwellStats(dut, sp, rate, mean, float(se), std, len(mv), tau, float(np.mean(temp)), float(np.mean(t)),
                      float(t[0]), float(np.mean(t) - power_on_t), lost, clipped, flags)


def dwells_from_store(store, kalman: bool = False, channels=None) -> list[DwellStats]:
    """Per-dwell statistics of a run store's DUTs (``channels``: only those; None: all)."""
    from bench.physics import AdcSpec, TempSensorSpec
    from bench.store import mask_channels

    bench = store.meta("bench_config") or {}
    daq = bench.get("daq", {})
    adc = AdcSpec(daq.get("adc_full_scale_mv", 5000.0))
    sensor = TempSensorSpec(daq.get("temp_offset_mv", 500.0), daq.get("temp_slope_mv_per_c", 10.0))
    out = []
    for rec, seq, raw, _status in store.iter_samples():
        if "not_recorded" in rec.flags or len(seq) == 0:
            continue
        t = rec.stream_t0 + seq / rec.sample_rate_hz
        sel = t >= rec.t_dwell_start - 1e-9
        for ch in mask_channels(rec.channel_mask):
            if channels is not None and ch not in channels:
                continue
            rate_counts, temp_counts = store.channel_counts(rec, raw, ch)
            counts = rate_counts[sel]
            clipped = int(np.count_nonzero((counts == 0) | (counts >= ADC_MAX)))
            s = dwell_stats(ch, rec.temperature_sp_c, rec.rate_cmd_dps, t[sel], adc.to_mv(counts),
                            sensor.to_c(adc.to_mv(temp_counts[sel])), rec.power_on_t, rec.lost_frames,
                            clipped, kalman)
            if s is not None:
                out.append(s)
    return out


def dwells_from_recording(rec, kalman: bool = False) -> list[DwellStats]:
    out = []
    for dut in rec.duts():
        r = rec.for_dut(dut)
        t = r["time_s"]
        cmd = r["rate_cmd_dps"]
        sp = r["chamber_setpoint_c"]
        if len(t) < 2:  # one sample is no dwell, and has no sample interval
            continue
        period = 1.0 / r.sample_rate_hz if r.sample_rate_hz else np.median(np.diff(t))
        gap = np.diff(t) > 1.5 * period
        power_cycle = np.concatenate([[0], np.cumsum(gap)])
        change = np.concatenate([[True], (np.diff(cmd) != 0) | (np.diff(sp) != 0) | gap])
        seg_id = np.cumsum(change) - 1
        starts = np.flatnonzero(change)
        ends = np.append(starts[1:], len(t))
        power_on = {}
        for pc in np.unique(power_cycle):
            power_on[int(pc)] = float(t[np.argmax(power_cycle == pc)])
        prev_rate = 0.0
        for a, b in zip(starts, ends):
            seg_t = t[a:b]
            if "in_dwell" in r.columns:
                sel = r["in_dwell"][a:b] > 0.5
            else:
                drop = csv_settle_s(cmd[a] - prev_rate)
                sel = seg_t >= seg_t[0] + drop
            prev_rate = cmd[a]
            if sel.sum() < 3:
                continue
            expected = int(round((seg_t[-1] - seg_t[0]) / period)) + 1
            lost = max(expected - len(seg_t), 0)
            mv = r["gyro_mv"][a:b][sel]
            if "raw_rate" in r.columns:
                raw = r["raw_rate"][a:b][sel]
                clipped = int(np.count_nonzero((raw <= 0) | (raw >= ADC_MAX)))
            else:
                clipped = 0
            s = dwell_stats(dut, float(sp[a]), float(cmd[a]), seg_t[sel], mv, r["gyro_temp_c"][a:b][sel],
                            power_on[int(power_cycle[a])], lost, clipped, kalman)
            if s is not None:
                out.append(s)
    return out
