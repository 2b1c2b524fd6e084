"""From a recording to what the diagnosis tests against: per-sample context and 10-s blocks.

Everything is derived from the recording's own columns, so a CSV from any source works:
- power-on: the first sample after a gap of more than ``POWER_GAP_S`` in ``time_s``;
- dwells: runs of constant ``rate_cmd_dps`` and ``chamber_setpoint_c`` within a power-on;
- settled samples: the ``in_dwell`` column, or else the timing rule of the fits (docs/report.md);
- the DUT temperature: ``gyro_temp_c`` smoothed over 10 s (the raw output is noisy and quantised);
  its rate of change as the least-squares slope over a centred 2-minute window;
- the thermal branch of each temperature stage: heating if its setpoint is above the previous
  stage's (the first stage is compared with 23 °C room temperature).

Models are fitted on block means (10 s of settled samples each). A model that is linear in its
columns is fitted exactly by averaging the columns over the same blocks, so nothing is lost by
working with blocks, and the noise of a block mean is close to Gaussian.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bench.analysis.dwells import csv_settle_s
from bench.errors import InputError, Place
from bench.physics import GyroContext
from bench.recording import Recording

POWER_GAP_S = 10.0
BLOCK_S = 10.0
SMOOTH_S = 10.0
SLOPE_HALF_S = 60.0
ROOM_C = 23.0


@dataclass
class DiagnosisData:
    """Settled samples of one DUT with their context, and the 10-s blocks they fall in."""

    source: str
    dut: int
    rate_hz: float
    t: np.ndarray  # campaign time, s
    v: np.ndarray  # rate output, mV
    omega: np.ndarray  # commanded rate, °/s
    temp: np.ndarray  # smoothed DUT temperature output, °C
    dtdt: np.ndarray  # its rate of change, °C/s
    since_power: np.ndarray  # s since the DUT was powered
    in_dwell_t: np.ndarray  # s since the dwell's settled part began
    branch: np.ndarray  # +1 heating, −1 cooling
    setpoint: np.ndarray
    dwell: np.ndarray  # dwell number (0…)
    seq_in_sweep: np.ndarray  # position of the dwell within its power-on
    block_start: np.ndarray  # index of each block's first sample
    block_n: np.ndarray
    block_dwell: np.ndarray
    white_sigma_mv: float  # white-noise σ of one sample, from first differences

    @property
    def n_blocks(self) -> int:
        return len(self.block_start)

    def ctx(self) -> GyroContext:
        return GyroContext(t_s=self.t, omega_dps=self.omega, temp_c=self.temp, since_power_s=self.since_power,
                           dtemp_dt_c_per_s=self.dtdt, heating_branch=self.branch)

    def block_ctx(self) -> GyroContext:
        """The context at block means: exact for terms that are smooth over 10 s."""
        if getattr(self, "_block_ctx", None) is None:
            bm = self.block_mean
            self._block_ctx = GyroContext(t_s=bm(self.t), omega_dps=bm(self.omega), temp_c=bm(self.temp),
                                          since_power_s=bm(self.since_power), dtemp_dt_c_per_s=bm(self.dtdt),
                                          heating_branch=bm(self.branch))
        return self._block_ctx

    def block_power_on(self) -> np.ndarray:
        """Which power-on (0…) each block belongs to."""
        return np.cumsum(np.concatenate([[1], np.diff(self.block_mean(self.since_power)) < 0])) - 1

    def block_mean(self, x: np.ndarray) -> np.ndarray:
        """Mean of a per-sample array over each block."""
        return np.add.reduceat(np.asarray(x, dtype=float), self.block_start) / self.block_n

    def block_of(self, x: np.ndarray) -> np.ndarray:
        """A per-block array spread back to the samples."""
        return np.repeat(x, self.block_n)


def _moving_mean(x: np.ndarray, seg_start: np.ndarray, seg_end: np.ndarray, half: int) -> np.ndarray:
    """Centred moving mean within each segment (the window shrinks at segment edges)."""
    out = np.empty_like(x)
    for a, b in zip(seg_start, seg_end):
        c = np.concatenate([[0.0], np.cumsum(x[a:b])])
        i = np.arange(b - a)
        lo = np.maximum(i - half, 0)
        hi = np.minimum(i + half + 1, b - a)
        out[a:b] = (c[hi] - c[lo]) / (hi - lo)
    return out


def _slope(t: np.ndarray, x: np.ndarray, seg_start: np.ndarray, seg_end: np.ndarray, half: int) -> np.ndarray:
    """Local least-squares slope over a centred window of 2·half+1 samples (shrinking at segment edges).

    A difference of two noisy readings would make dT/dt noisy everywhere while the real transient
    lasts minutes, and a noisy regressor biases its coefficient toward zero; the regression slope
    over two minutes keeps the noise two orders of magnitude below a typical transient.
    """
    out = np.zeros_like(x)
    for a, b in zip(seg_start, seg_end):
        tt = t[a:b] - t[a]
        xx = x[a:b] - x[a]
        c = [np.concatenate([[0.0], np.cumsum(v)]) for v in (np.ones_like(tt), tt, xx, tt * tt, tt * xx)]
        i = np.arange(b - a)
        lo = np.maximum(i - half, 0)
        hi = np.minimum(i + half + 1, b - a)
        n, st, sx, stt, stx = ((cc[hi] - cc[lo]) for cc in c)
        den = n * stt - st * st
        with np.errstate(invalid="ignore", divide="ignore"):
            out[a:b] = np.where(den > 0, (n * stx - st * sx) / np.where(den > 0, den, 1.0), 0.0)
    return out


def prepare(rec: Recording, dut: int | None = None) -> DiagnosisData:
    """Derive the diagnosis data of one DUT (the first in the recording unless ``dut`` is given)."""
    duts = rec.duts()
    if dut is None:
        dut = duts[0]
    if dut not in duts:
        raise InputError(Place(rec.source), "dut", dut, f"one of {duts}", "no such DUT in the recording")
    r = rec.for_dut(dut)
    t_all = r["time_s"]
    if len(t_all) < 100:
        raise InputError(Place(rec.source), None, f"{len(t_all)} samples", "a recording of at least 100 samples")
    period = 1.0 / r.sample_rate_hz if r.sample_rate_hz else float(np.median(np.diff(t_all)))
    rate_hz = 1.0 / period
    cmd, sp = r["rate_cmd_dps"], r["chamber_setpoint_c"]
    gap = np.diff(t_all) > POWER_GAP_S
    power_id = np.concatenate([[0], np.cumsum(gap)])
    new_dwell = np.concatenate([[True], (np.diff(cmd) != 0) | (np.diff(sp) != 0) | gap])
    dwell_all = np.cumsum(new_dwell) - 1
    seg_start = np.flatnonzero(np.concatenate([[True], gap]))
    seg_end = np.append(seg_start[1:], len(t_all))

    # settled samples
    if "in_dwell" in r.columns:
        settled = r["in_dwell"] > 0.5
    else:
        d_start = np.flatnonzero(new_dwell)
        prev_cmd = np.concatenate([[0.0], cmd[d_start[:-1]]])
        prev_cmd[np.isin(d_start, seg_start)] = 0.0
        drop = csv_settle_s(cmd[d_start] - prev_cmd)
        settled = t_all >= (t_all[d_start] + drop)[dwell_all]

    half = max(int(round(SMOOTH_S * rate_hz / 2)), 1)
    temp_s = _moving_mean(r["gyro_temp_c"], seg_start, seg_end, half)
    dtdt = _slope(t_all, r["gyro_temp_c"], seg_start, seg_end, max(int(round(SLOPE_HALF_S * rate_hz)), 1))
    since = t_all - t_all[seg_start][power_id]

    # thermal branch per stage (setpoint changes)
    stage_sp = sp[seg_start]
    branch_seg = np.empty(len(seg_start))
    prev = ROOM_C
    current = 1.0
    for i, s in enumerate(stage_sp):
        if s != prev:
            current = 1.0 if s > prev else -1.0
        branch_seg[i] = current
        prev = s
    branch = branch_seg[power_id]

    first_dwell_of_seg = dwell_all[seg_start][power_id]
    seq_in_sweep = (dwell_all - first_dwell_of_seg).astype(float)

    keep = np.flatnonzero(settled)
    if len(keep) < 100:
        raise InputError(Place(rec.source), "in_dwell", f"{len(keep)} settled samples", "at least 100 settled samples")
    t = t_all[keep]
    v = r["gyro_mv"][keep]
    dwell = dwell_all[keep]
    # renumber dwells 0.. over what is kept
    _, dwell = np.unique(dwell, return_inverse=True)
    d_first = np.flatnonzero(np.concatenate([[True], np.diff(dwell) != 0]))
    in_dwell_t = t - t[d_first][dwell]

    # blocks of BLOCK_S within each dwell
    bsize = max(int(round(BLOCK_S * rate_hz)), 1)
    pos = np.arange(len(t)) - d_first[dwell]
    d_len = np.diff(np.append(d_first, len(t)))[dwell]
    full_blocks = np.maximum(d_len // bsize, 1)
    blk_in_dwell = np.minimum(pos // bsize, full_blocks - 1)  # a short tail joins the last block
    new_block = np.concatenate([[True], (np.diff(dwell) != 0) | (np.diff(blk_in_dwell) != 0)])
    block_start = np.flatnonzero(new_block)
    block_n = np.diff(np.append(block_start, len(t)))
    block_dwell = dwell[block_start]

    # white noise from first differences of consecutive settled samples in the same dwell
    dv = np.diff(v)
    same = (np.diff(dwell) == 0) & (np.diff(t) < 1.5 * period)
    dv = dv[same]
    mad = np.median(np.abs(dv - np.median(dv))) * 1.4826
    white = float(np.sqrt(np.mean(dv**2) / 2)) if len(dv) else 1.0
    if mad > 0:
        white = min(white, float(np.sqrt(np.mean(dv[np.abs(dv) < 6 * mad] ** 2) / 2)) * 1.0)
    return DiagnosisData(
        source=rec.source, dut=dut, rate_hz=rate_hz, t=t, v=v, omega=cmd[keep], temp=temp_s[keep], dtdt=dtdt[keep],
        since_power=since[keep], in_dwell_t=in_dwell_t, branch=branch[keep], setpoint=sp[keep], dwell=dwell,
        seq_in_sweep=seq_in_sweep[keep], block_start=block_start, block_n=block_n, block_dwell=block_dwell,
        white_sigma_mv=max(white, 1e-6))
