"""From a recording to what the diagnosis tests against: per-sample context and 10-s blocks.

Everything is derived from the recording's own columns, so a CSV from any source works:
- power-on: the first sample after a gap of more than ``POWER_GAP_S`` in ``time_s``: with a powered
  soak recorded (``soak`` 1, docs/recording-csv.md) that is its first sample, the true power-on;
- dwells: runs of constant ``rate_cmd_dps`` and ``chamber_setpoint_c`` within a power-on; the
  samples of a powered soak are a zero-rate segment of their own, every sample of it kept (the
  warm-up and the bias during the thermal transient are what it shows);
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

from dataclasses import dataclass, field

import numpy as np
from scipy.signal import lfilter

from bench.analysis.dwells import csv_settle_s
from bench.core.errors import InputError, Place
from bench.data.recording import Recording
from bench.physics.model import GyroContext

POWER_GAP_S = 10.0
BLOCK_S = 10.0
SMOOTH_S = 10.0
SLOPE_HALF_S = 60.0
ROOM_C = 23.0
LAG_GRID_S = 1.0
DEFAULT_ACCEL_DPS2 = 10.0


@dataclass
class BlockContext(GyroContext):
    """The context at block means, with what the effects' columns need beyond it.

    Terms smooth over 10 s are exact at block means; for the others (a fast warm-up, the table's
    periodic terms) the block means of the sample-level values are computed here, and a thermal
    lag is an explicit first-order filter of the measured temperature over every recorded sample.
    """

    temp_step_c: np.ndarray | None = None  # signed setpoint step of each block's temperature stage
    power_on: np.ndarray | None = None  # power-on (0…) of each block
    white_sigma_mv: float = 1.0
    gyro: object = None  # the calibrated baseline GyroParams (set by the diagnosis)
    data: DiagnosisData | None = None
    prediction_mv: np.ndarray | None = None  # the rest of the model's predicted output (an output stage's input)
    cache: dict = field(default_factory=dict)

    def block_exp(self, tau_s: float) -> np.ndarray:
        """Exact block means of exp(−t_p/τ) (t_p: time since power-on) over each block's samples."""
        key = ("exp", round(float(tau_s), 9))
        if key not in self.cache:
            d = self.data
            s0 = d.since_power[d.block_start]
            dt = 1.0 / d.rate_hz
            r = np.exp(-dt / tau_s)
            if "sizes" not in self.cache:  # a few block sizes: the factor once each
                self.cache["sizes"] = np.unique(d.block_n, return_inverse=True)
            sizes, which = self.cache["sizes"]
            factor = (
                np.where(sizes > 1, (1.0 - r**sizes) / (sizes * (1.0 - r)), 1.0)[which]
                if r < 1
                else np.ones(len(which))
            )
            self.cache[key] = np.exp(-s0 / tau_s) * factor
        return self.cache[key]

    def lagged_temp(self, tau_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The measured temperature through a first-order lag τ, started equal at each power-on, at the
        blocks; and exp(−t_p/τ), the decay of an unknown initial difference."""
        key = ("lag", round(float(tau_s), 9))
        if key not in self.cache:
            d = self.data
            a = np.exp(-LAG_GRID_S / tau_s)
            out = np.empty(d.n_blocks)
            tb = self.t_s
            for k, (t0, grid) in enumerate(d.lag_grid):
                sel = self.power_on == k
                if not np.any(sel):
                    continue
                y, _ = lfilter([1.0 - a], [1.0, -a], grid, zi=np.array([a * grid[0]]))
                out[sel] = np.interp(tb[sel], t0 + LAG_GRID_S * np.arange(len(grid)), y)
            self.cache[key] = (out, np.exp(-np.asarray(self.since_power_s) / tau_s))
        return self.cache[key]

    def block_periodic(self, harmonic: int) -> tuple[np.ndarray, np.ndarray]:
        """Block means of cos(hθ) and sin(hθ), θ the table angle reconstructed from the rate profile."""
        key = ("per", harmonic)
        if key not in self.cache:
            d = self.data
            th = np.radians(d.angle) * harmonic
            self.cache[key] = (d.block_mean(np.cos(th)), d.block_mean(np.sin(th)))
        return self.cache[key]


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
    seq_in_sweep: np.ndarray  # position of the dwell within its sweep (a powered soak before it: −1)
    block_start: np.ndarray  # index of each block's first sample
    block_n: np.ndarray
    block_dwell: np.ndarray
    white_sigma_mv: float  # white-noise σ of one sample, from first differences
    angle: np.ndarray | None = None  # table angle, °, reconstructed from the rate profile
    temp_step: np.ndarray | None = None  # signed setpoint step of the stage, °C
    lag_grid: list = field(default_factory=list)  # per power-on: (start time, smoothed temperature on a 1-s grid)
    accel_dps2: float = DEFAULT_ACCEL_DPS2  # table acceleration used for the angle
    soak: np.ndarray | None = None  # True at the samples of a powered soak (zero rate, not a dwell)

    @property
    def n_blocks(self) -> int:
        return len(self.block_start)

    def ctx(self) -> GyroContext:
        return GyroContext(
            t_s=self.t,
            omega_dps=self.omega,
            temp_c=self.temp,
            since_power_s=self.since_power,
            dtemp_dt_c_per_s=self.dtdt,
            heating_branch=self.branch,
        )

    def block_ctx(self) -> BlockContext:
        """The context at block means: exact for terms that are smooth over 10 s."""
        if getattr(self, "_block_ctx", None) is None:
            bm = self.block_mean
            self._block_ctx = BlockContext(
                t_s=bm(self.t),
                omega_dps=bm(self.omega),
                temp_c=bm(self.temp),
                since_power_s=bm(self.since_power),
                dtemp_dt_c_per_s=bm(self.dtdt),
                heating_branch=bm(self.branch),
                temp_step_c=bm(self.temp_step) if self.temp_step is not None else None,
                power_on=self.block_power_on(),
                white_sigma_mv=self.white_sigma_mv,
                data=self,
            )
        return self._block_ctx

    def block_power_on(self) -> np.ndarray:
        """Which power-on (0…) each block belongs to."""
        return np.cumsum(np.concatenate([[1], np.diff(self.block_mean(self.since_power)) < 0])) - 1

    def block_v(self) -> np.ndarray:
        """Block means of the output, computed once (the output stage's forms ask for them at every shape)."""
        if getattr(self, "_block_v", None) is None:
            self._block_v = self.block_mean(self.v)
        return self._block_v

    def block_mean(self, x: np.ndarray) -> np.ndarray:
        """Mean of a per-sample array over each block."""
        return np.add.reduceat(np.asarray(x, dtype=float), self.block_start) / self.block_n

    def block_of(self, x: np.ndarray) -> np.ndarray:
        """A per-block array spread back to the samples."""
        return np.repeat(x, self.block_n)


def _moving_mean(x: np.ndarray, seg_start: np.ndarray, seg_end: np.ndarray, half: int) -> np.ndarray:
    """Centred moving mean within each segment (the window shrinks at segment edges)."""
    out = np.empty_like(x)
    for a, b in zip(seg_start, seg_end, strict=True):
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
    for a, b in zip(seg_start, seg_end, strict=True):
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
    soak = r.soak_mask()
    gap = np.diff(t_all) > POWER_GAP_S
    power_id = np.concatenate([[0], np.cumsum(gap)])
    new_dwell = np.concatenate([[True], (np.diff(cmd) != 0) | (np.diff(sp) != 0) | gap | (np.diff(soak) != 0)])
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
    settled = settled | soak  # a powered soak: every sample (the table at rest from its start)

    half = max(int(round(SMOOTH_S * rate_hz / 2)), 1)  # noqa: RUF046  numpy<2 round() returns a float
    temp_s = _moving_mean(r["gyro_temp_c"], seg_start, seg_end, half)
    dtdt = _slope(t_all, r["gyro_temp_c"], seg_start, seg_end, max(int(round(SLOPE_HALF_S * rate_hz)), 1))  # noqa: RUF046  numpy<2 round() returns a float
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
    step_seg = np.empty(len(seg_start))
    prev, last_step = ROOM_C, 0.0
    for i, s in enumerate(stage_sp):
        if s != prev:
            last_step = s - prev
        step_seg[i] = last_step
        prev = s
    temp_step = step_seg[power_id]
    lag_grid = []
    for a, b in zip(seg_start, seg_end, strict=True):
        tg = np.arange(t_all[a], t_all[b - 1] + LAG_GRID_S, LAG_GRID_S)
        lag_grid.append((float(t_all[a]), np.interp(tg, t_all[a:b], temp_s[a:b])))
    d_start_all = np.flatnonzero(new_dwell)
    # the table starts from rest at a power-on's first dwell, and at the first dwell after a powered soak
    after_soak = np.zeros(len(d_start_all), dtype=bool)
    after_soak[1:] = soak[d_start_all[1:] - 1] & ~soak[d_start_all[1:]]
    from_rest = d_start_all[np.isin(d_start_all, seg_start) | after_soak]
    accel = estimate_acceleration(t_all, cmd, r["gyro_mv"], d_start_all, from_rest, settled & ~soak)
    angle_all = table_angle(t_all, cmd, d_start_all, seg_start, accel, period)

    first_dwell_of_seg = dwell_all[seg_start][power_id]
    seq_in_sweep = (dwell_all - first_dwell_of_seg - soak[seg_start][power_id]).astype(float)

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
    bsize = max(int(round(BLOCK_S * rate_hz)), 1)  # noqa: RUF046  numpy<2 round() returns a float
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
        source=rec.source,
        dut=dut,
        rate_hz=rate_hz,
        t=t,
        v=v,
        omega=cmd[keep],
        temp=temp_s[keep],
        dtdt=dtdt[keep],
        since_power=since[keep],
        in_dwell_t=in_dwell_t,
        branch=branch[keep],
        setpoint=sp[keep],
        dwell=dwell,
        seq_in_sweep=seq_in_sweep[keep],
        block_start=block_start,
        block_n=block_n,
        block_dwell=block_dwell,
        white_sigma_mv=max(white, 1e-6),
        angle=angle_all[keep],
        temp_step=temp_step[keep],
        lag_grid=lag_grid,
        accel_dps2=accel,
        soak=soak[keep],
    )


def estimate_acceleration(
    t: np.ndarray, cmd: np.ndarray, v: np.ndarray, d_start: np.ndarray, seg_start: np.ndarray, settled: np.ndarray
) -> float:
    """The table's acceleration from the output's rise at the dwells that start from rest (``seg_start``:
    the first dwell of each power-on, and the first after a powered soak).

    The output is linear in the rate, so its progress from the first sample of the dwell (the
    command) to its settled mean is the rate's. Only steps of at least 10 °/s are used; the median
    over power-ons is returned (the procedure's default 10 °/s² when none qualifies).
    """
    est = []
    ends = np.append(d_start[1:], len(t))
    for a in seg_start:
        j = int(np.searchsorted(d_start, a))
        if j >= len(d_start) or d_start[j] != a or abs(cmd[a]) < 10.0:
            continue
        b = ends[j]
        done = np.flatnonzero(settled[a:b])
        if len(done) < 10:
            continue
        v_end = float(np.mean(v[a + done[0] : b]))
        v0 = float(v[a])
        if abs(v_end - v0) < 1e-9:
            continue
        prog = (v[a : a + done[0]] - v0) / (v_end - v0)
        dt = float(np.median(np.diff(t[a : a + done[0] + 1])))
        # the angle the ramp falls behind an instant step is |Ω|·∫(1 − progress)dt = Ω²/(2a):
        # measured as that integral (left sums, less half a sample), robust to noise and exact for a ramp
        deficit_s = float(np.sum(1.0 - prog)) * dt - 0.5 * dt
        if deficit_s > 0:
            est.append(abs(cmd[a]) / (2 * deficit_s))
    return float(np.median(est)) if est else DEFAULT_ACCEL_DPS2


def table_angle(
    t: np.ndarray, cmd: np.ndarray, d_start: np.ndarray, seg_start: np.ndarray, accel: float, period: float = 0.0
) -> np.ndarray:
    """The table angle (°) at each sample: the integral of the rate, commanded at each dwell's first
    sample and reached at ``accel``; the table stops (at ``accel``) when the last dwell of a power-on
    ends, a sample period after its last sample, and rests until the next power-on."""
    n_d = len(d_start)
    t_c = t[d_start]
    w_new = cmd[d_start]
    first = np.isin(d_start, seg_start)
    w_prev = np.concatenate([[0.0], w_new[:-1]])
    w_prev[first] = 0.0
    dw = w_new - w_prev
    t_ramp = np.abs(dw) / accel

    def advance(k: np.ndarray, tau: np.ndarray) -> np.ndarray:
        tr = np.minimum(tau, t_ramp[k])
        return w_prev[k] * tr + 0.5 * np.sign(dw[k]) * accel * tr * tr + w_new[k] * np.maximum(tau - t_ramp[k], 0.0)

    last = np.append(~first[1:], False)  # dwell followed by another of the same power-on
    span = np.zeros(n_d)
    idx = np.arange(n_d)
    nxt = np.minimum(idx + 1, n_d - 1)
    span[last] = advance(idx[last], (t_c[nxt] - t_c)[last])
    ends = np.append(d_start[1:], len(t))
    end_t = t[ends - 1] + period
    stop = ~last
    span[stop] = advance(idx[stop], (end_t - t_c)[stop]) + np.sign(w_new[stop]) * w_new[stop] ** 2 / (2 * accel)
    theta0 = np.concatenate([[0.0], np.cumsum(span)[:-1]])
    dwell = np.cumsum(np.isin(np.arange(len(t)), d_start)) - 1
    return (theta0[dwell] + advance(dwell, t - t_c[dwell])) % 360.0
