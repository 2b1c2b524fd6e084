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
from bench.data.store import NOT_RECORDED, mask_channels
from bench.physics.model import ADC_MAX, AdcSpec, TempSensorSpec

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
    t_start_s: float
    since_power_s: float
    lost_frames: int
    clipped: int
    flags: list[str] = field(default_factory=list)


@dataclass
class SoakStats:
    """What a powered soak shows of one DUT at zero rate: the warm-up and the bias during the thermal transient.

    Not a dwell: the output is still moving (the DUT warms up and follows the chamber), so it never
    enters the dwell table nor the k(Ω,T) fit. ``end`` is the last ``SOAK_END_S`` of the soak, the
    zero-rate bias at the sweep's start; ``first`` the first ``SOAK_FIRST_S`` after power-on."""

    dut: int
    step: int
    temperature_sp_c: float
    power_on_s: float  # bench time of the power-on (the soak's first sample)
    duration_s: float
    n: int
    first_mv: float
    end_mv: float
    end_se_mv: float
    change_mv: float  # end − first: warm-up and temperature together
    temp_first_c: float
    temp_end_c: float


SOAK_FIRST_S = 60.0
SOAK_END_S = 300.0


def soak_stats(dut: int, step: int, sp: float, t: np.ndarray, mv: np.ndarray, temp: np.ndarray) -> SoakStats | None:
    """The summary of one powered soak's samples (time order), or None if too short to say anything."""
    if len(t) < 20:
        return None
    first = t <= t[0] + SOAK_FIRST_S
    end = t >= t[-1] - SOAK_END_S
    x = mv[end]
    se = float(np.std(x, ddof=1) * np.sqrt(integrated_autocorr_time(x) / len(x))) if len(x) > 2 else float("nan")
    return SoakStats(
        dut,
        step,
        sp,
        float(t[0]),
        float(t[-1] - t[0]),
        len(t),
        float(np.mean(mv[first])),
        float(np.mean(x)),
        se,
        float(np.mean(x) - np.mean(mv[first])),
        float(np.mean(temp[first])),
        float(np.mean(temp[end])),
    )


def soaks_from_store(store, dut: int) -> list[SoakStats]:
    """The powered soaks of a run store for one DUT (none in a store without soak samples)."""
    daq = (store.meta("bench_config") or {}).get("daq", {})
    adc = AdcSpec(daq.get("adc_full_scale_mv", 5000.0))
    sensor = TempSensorSpec(daq.get("temp_offset_mv", 500.0), daq.get("temp_slope_mv_per_c", 10.0))
    groups: dict[tuple, list] = {}
    for rec, seq, raw, _status in store.iter_soak_samples():
        if len(seq) == 0 or dut not in mask_channels(rec.channel_mask):
            continue
        rate_counts, temp_counts = store.channel_counts(rec, raw, dut)
        g = groups.setdefault((rec.step, rec.power_on_t, rec.stream_t0), [rec.temperature_sp_c, [], [], []])
        g[1].append(rec.stream_t0 + seq / rec.sample_rate_hz)
        g[2].append(adc.to_mv(rate_counts))
        g[3].append(sensor.to_c(adc.to_mv(temp_counts)))
    out = [soak_stats(dut, key[0], g[0], *(np.concatenate(x) for x in g[1:])) for key, g in groups.items()]
    return sorted((s for s in out if s is not None), key=lambda s: s.power_on_s)


def soaks_from_recording(rec) -> list[SoakStats]:
    """The powered soaks (rows with ``soak`` 1) of a one-DUT recording, split at power cycles and steps."""
    soak = rec.soak_mask()
    if not soak.any():
        return []
    t, mv, temp, sp = rec["time_s"], rec["gyro_mv"], rec["gyro_temp_c"], rec["chamber_setpoint_c"]
    idx = np.flatnonzero(soak)
    step = rec["step"][idx] if "step" in rec.columns else np.zeros(len(idx))
    period = 1.0 / rec.sample_rate_hz if rec.sample_rate_hz else float(np.median(np.diff(t)))
    cut = np.flatnonzero((np.diff(idx) != 1) | (np.diff(step) != 0) | (np.diff(t[idx]) > 1.5 * period)) + 1
    dut = rec.duts()[0]
    out = []
    for part in np.split(idx, cut):
        s = soak_stats(dut, int(step[np.searchsorted(idx, part[0])]), float(sp[part[0]]), t[part], mv[part], temp[part])
        if s is not None:
            out.append(s)
    return out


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


def dwell_stats(
    dut: int,
    sp: float,
    rate: float,
    t: np.ndarray,
    mv: np.ndarray,
    temp: np.ndarray,
    power_on_t: float,
    lost: int,
    clipped: int,
    kalman: bool,
    extra_flags=(),
) -> DwellStats | None:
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
    return DwellStats(
        dut,
        sp,
        rate,
        mean,
        float(se),
        std,
        len(mv),
        tau,
        float(np.mean(temp)),
        float(t[0]),
        float(np.mean(t) - power_on_t),
        lost,
        clipped,
        flags,
    )


def dwells_from_store(store, kalman: bool = False, channels=None) -> list[DwellStats]:
    """Per-dwell statistics of a run store's DUTs (``channels``: only those; None: all)."""
    bench = store.meta("bench_config") or {}
    daq = bench.get("daq", {})
    adc = AdcSpec(daq.get("adc_full_scale_mv", 5000.0))
    sensor = TempSensorSpec(daq.get("temp_offset_mv", 500.0), daq.get("temp_slope_mv_per_c", 10.0))
    out = []
    for rec, seq, raw, _status in store.iter_samples():
        if NOT_RECORDED in rec.flags or len(seq) == 0:
            continue
        t = rec.stream_t0 + seq / rec.sample_rate_hz
        sel = t >= rec.t_dwell_start - 1e-9
        for ch in mask_channels(rec.channel_mask):
            if channels is not None and ch not in channels:
                continue
            rate_counts, temp_counts = store.channel_counts(rec, raw, ch)
            counts = rate_counts[sel]
            clipped = int(np.count_nonzero((counts == 0) | (counts >= ADC_MAX)))
            s = dwell_stats(
                ch,
                rec.temperature_sp_c,
                rec.rate_cmd_dps,
                t[sel],
                adc.to_mv(counts),
                sensor.to_c(adc.to_mv(temp_counts[sel])),
                rec.power_on_t,
                rec.lost_frames,
                clipped,
                kalman,
            )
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
        soak = r.soak_mask()  # a powered soak: the power-on is its first sample, but it is no dwell
        change = np.concatenate([[True], (np.diff(cmd) != 0) | (np.diff(sp) != 0) | gap | (np.diff(soak) != 0)])
        starts = np.flatnonzero(change)
        ends = np.append(starts[1:], len(t))
        power_on = {}
        for pc in np.unique(power_cycle):
            power_on[int(pc)] = float(t[np.argmax(power_cycle == pc)])
        prev_rate = 0.0
        for a, b in zip(starts, ends, strict=True):
            if soak[a]:
                prev_rate = 0.0
                continue
            seg_t = t[a:b]
            if "in_dwell" in r.columns:
                sel = r["in_dwell"][a:b] > 0.5
            else:
                drop = csv_settle_s(cmd[a] - prev_rate)
                sel = seg_t >= seg_t[0] + drop
            prev_rate = cmd[a]
            if sel.sum() < 3:
                continue
            expected = int(round((seg_t[-1] - seg_t[0]) / period)) + 1  # noqa: RUF046  a numpy float rounds to a float under numpy < 2
            lost = max(expected - len(seg_t), 0)
            mv = r["gyro_mv"][a:b][sel]
            if "raw_rate" in r.columns:
                raw = r["raw_rate"][a:b][sel]
                clipped = int(np.count_nonzero((raw <= 0) | (raw >= ADC_MAX)))
            else:
                clipped = 0
            s = dwell_stats(
                dut,
                float(sp[a]),
                float(cmd[a]),
                seg_t[sel],
                mv,
                r["gyro_temp_c"][a:b][sel],
                power_on[int(power_cycle[a])],
                lost,
                clipped,
                kalman,
            )
            if s is not None:
                out.append(s)
    return out
