"""The noise model: white noise, or white plus first-order Gauss–Markov bias noise (bias_instability).

The test uses the Allan variance of the settled samples within each dwell, pooled over dwells.
Within a dwell the deterministic model is nearly constant, so the test does not depend on it, and
the Allan variance ignores offsets and slow trends. For white noise of σ² per sample,
m·AVAR(m)/σ² = 1 at every averaging length m; correlated bias noise raises it at m around its
correlation time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize, stats

M_GRID = (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000)  # averaging lengths in samples at 10 Hz
TEST_S = (5.0, 20.0)  # averaging times tested
TEST_M = (50, 200)  # …as samples at 10 Hz


def m_grid_for(rate_hz: float) -> tuple[int, ...]:
    """The averaging lengths (samples) at a sample rate: the same averaging times as M_GRID at 10 Hz."""
    return tuple(sorted({1} | {max(int(round(m * rate_hz / 10.0)), 1) for m in M_GRID}))  # noqa: RUF046  numpy<2 round() returns a float


def test_lengths(rate_hz: float) -> tuple[int, ...]:
    return tuple(max(int(round(s * rate_hz)), 1) for s in TEST_S)  # noqa: RUF046  numpy<2 round() returns a float


TAU_GRID_S = tuple(float(x) for x in np.geomspace(1.0, 3000.0, 25))
BANK_TAU_S = tuple(float(x) for x in np.geomspace(1.0, 3e4, 14))  # flicker: Gauss–Markov terms over decades
FLICKER_HORIZON_S = 1500.0  # the bank is continued to about the length of a dwell block of a sweep, not beyond
Z_CRIT = 5.0


@dataclass(frozen=True)
class NoiseTerms:
    """What a covariance needs of a noise model: white variance, (σ, τ) of each Gauss–Markov term, Δt."""

    white2: float
    gm: tuple[tuple[float, float], ...]
    dt: float


@dataclass
class NoiseModel:
    white_mv: float
    bi_sigma_mv: float = 0.0
    bi_tau_s: float = 0.0
    dt_s: float = 0.1
    bank: tuple[tuple[float, float], ...] = ()  # (σ, τ) of Gauss–Markov terms over decades (flicker), if fitted

    @property
    def correlated(self) -> bool:
        return self.bi_sigma_mv > 0 and self.bi_tau_s > 0

    def _terms(self) -> tuple[tuple[float, float], ...]:
        if self.bank:
            return self.bank
        return ((self.bi_sigma_mv, self.bi_tau_s),) if self.correlated else ()

    def terms(self) -> NoiseTerms | None:
        """The white variance and the Gauss–Markov terms per sample (None: white noise only)."""
        gm = tuple((s, t) for s, t in self._terms() if s > 0 and t > 0)
        return NoiseTerms(self.white_mv**2, gm, self.dt_s) if gm else None

    def block_variance(self, m: int) -> float:
        """Variance of the mean of m consecutive samples."""
        return self.white_mv**2 / m + sum(_gm_mean_var(s, t, self.dt_s, m) for s, t in self._terms())

    def block_corr(self, m: int) -> float:
        """Correlation of consecutive m-sample means."""
        if not self.correlated:
            return 0.0
        v = self.block_variance(m)
        return _gm_lag_cov(self.bi_sigma_mv, self.bi_tau_s, self.dt_s, m) / v if v > 0 else 0.0

    def tau_int_blocks(self, m: int) -> float:
        """Integrated autocorrelation time of block means (1 for independent blocks): 1 + 2·Σ ρ(L) over
        all lags, in closed form for each Gauss–Markov term (a flicker bank's slow terms count fully)."""
        v = self.block_variance(m)
        if v <= 0 or not self._terms():
            return 1.0
        total = 0.0
        for s, t in self._terms():
            a = np.exp(-self.dt_s / t)
            total += s * s / m**2 * a * (1 - a**m) / (1 - a) ** 2
        return float(min(1.0 + 2.0 * total / v, 1000.0))


def _gm_mean_var(sigma: float, tau: float, dt: float, m: int) -> float:
    a = np.exp(-dt / tau)
    h = np.arange(1, m)
    return sigma**2 * (m + 2 * np.sum((m - h) * a**h)) / m**2


def _gm_lag_cov(sigma: float, tau: float, dt: float, m: int) -> float:
    a = np.exp(-dt / tau)
    h = np.arange(-(m - 1), m)
    return sigma**2 * float(np.sum((m - np.abs(h)) * a ** (h + m))) / m**2


def gm_avar(sigma: float, tau: float, dt: float, m: int) -> float:
    return _gm_mean_var(sigma, tau, dt, m) - _gm_lag_cov(sigma, tau, dt, m)


def pooled_avar(
    resid: np.ndarray, dwell: np.ndarray, m_grid=M_GRID, select: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Allan variance of ``resid`` at each m, pooled over dwells; and the number of differences."""
    starts = np.flatnonzero(np.concatenate([[True], np.diff(dwell) != 0]))
    ends = np.append(starts[1:], len(resid))
    if select is not None:
        keep = select[dwell[starts]]
        starts, ends = starts[keep], ends[keep]
    avar = np.zeros(len(m_grid))
    count = np.zeros(len(m_grid))
    for i, m in enumerate(m_grid):
        ss, k = 0.0, 0
        for a, b in zip(starts, ends, strict=True):
            nb = (b - a) // m
            if nb < 2:
                continue
            means = resid[a : a + nb * m].reshape(nb, m).mean(axis=1)
            d = np.diff(means)
            ss += float(d @ d)
            k += len(d)
        avar[i] = ss / (2 * k) if k else np.nan
        count[i] = k
    return avar, count


def quantisation_allowance(white_mv: float, lsb_mv: float) -> float:
    """Allan variance an ADC step can add at any averaging length when the noise does not dither it.

    Undithered, the quantisation error follows the slow signal (not white); it is bounded, so its
    Allan variance is at most q²/6 (twice its q²/12 variance). Gaussian noise of σ dithers it: the
    error's dependence on the signal falls as exp(−2π²σ²/q²) (negligible once σ ≳ q/2)."""
    if lsb_mv <= 0:
        return 0.0
    return float(lsb_mv**2 / 6.0 * np.exp(-2.0 * np.pi**2 * (white_mv / lsb_mv) ** 2))


def white_ratio_test(avar: np.ndarray, count: np.ndarray, m_grid=M_GRID, test_m=TEST_M, lsb_mv: float = 0.0) -> dict:
    """m·AVAR(m)/AVAR(1) against 1 (white noise) at the tested lengths: z-scores and a p-value.

    ``lsb_mv`` (the ADC step) adds q²/12 to the white floor and allows for undithered quantisation
    (`quantisation_allowance`), so a DUT quieter than the ADC step is not taken for correlated noise."""
    white2 = avar[0]
    s2 = white2 + lsb_mv**2 / 12.0
    allow = quantisation_allowance(float(np.sqrt(max(white2, 0.0))), lsb_mv)
    out = {}
    for m in test_m:
        if m not in m_grid:
            continue
        i = m_grid.index(m)
        if not count[i]:
            continue
        ratio = m * max(avar[i] - allow, 0.0) / s2 + (1.0 - white2 / s2)
        # consecutive differences of block means share a block: Var(ratio) ≈ 3/K under white noise
        z = (ratio - 1.0) / np.sqrt(3.0 / count[i])
        out[m] = {"ratio": float(ratio), "z": float(z)}
    zmax = max((v["z"] for v in out.values()), default=0.0)
    p = float(min(1.0, len(out) * stats.norm.sf(zmax))) if out else 1.0
    return {"ratios": out, "z": float(zmax), "p": p}


def fit_noise(avar: np.ndarray, count: np.ndarray, dt: float, m_grid=M_GRID) -> NoiseModel:
    """White + Gauss–Markov fitted to a pooled Allan variance curve (weighted, in relative terms)."""
    ms = np.asarray(m_grid)
    ok = count > 0
    best = None
    for tau in TAU_GRID_S:
        g = np.array([gm_avar(1.0, tau, dt, int(m)) for m in ms])
        A = np.column_stack([1.0 / ms, g])[ok]
        w = 1.0 / avar[ok]  # relative errors
        coef, _ = optimize.nnls(A * w[:, None], avar[ok] * w)
        r = (A @ coef - avar[ok]) * w * np.sqrt(count[ok])
        cost = float(r @ r)
        if best is None or cost < best[0]:
            best = (cost, tau, coef)
    _, tau, coef = best
    # the same curve as white + a bank of Gauss–Markov terms over decades: what the criteria use. The
    # bank reaches one term past the longest averaging time measured: beyond it a term's Allan variance
    # is a straight rise that fixes only σ²/τ, not σ² (a slow term of any variance would fit it), and a
    # term's variance is a dwell offset in the within-dwell covariance. Slower wander is between dwells:
    # the walk's (gls), or the flicker continuation below when the floor is flat.
    t_max = float(ms[count > 0].max()) * dt
    taus = [t for t in BANK_TAU_S if t < t_max] + [min(t for t in BANK_TAU_S if t >= t_max)]
    cols = [1.0 / ms] + [np.array([gm_avar(1.0, t, dt, int(m)) for m in ms]) for t in taus]
    A = np.column_stack(cols)[ok]
    w = 1.0 / avar[ok] * np.sqrt(count[ok] / count[ok].max())
    cb, _ = optimize.nnls(A * w[:, None], avar[ok] * w)
    bank = tuple((float(np.sqrt(c)), t) for c, t in zip(cb[1:], taus, strict=True) if c > 0)
    bank = _extend_flicker(bank, avar, count, ms)
    return NoiseModel(float(np.sqrt(coef[0])), float(np.sqrt(coef[1])), float(tau), dt, bank)


def _extend_flicker(bank: tuple, avar: np.ndarray, count: np.ndarray, ms: np.ndarray) -> tuple:
    """Flicker is scale-free: when the Allan variance still has a floor at the longest averaging time
    a dwell allows (the correlated part flat, not falling), the same noise goes on at longer times,
    where no dwell can see it. The bank is continued at the same variance per term out to the
    campaign scale, so the criteria do not take slow 1/f wander for a deterministic effect."""
    ok = np.flatnonzero(count > 20)
    if len(ok) < 3 or not bank:
        return bank
    white = avar[ok[0]] * ms[ok[0]]
    excess = avar[ok] - white / ms[ok]
    if excess[-1] <= 0 or excess[-2] <= 0 or excess[-1] < 0.7 * excess[-2]:
        return bank  # the excess falls off: a finite correlation time, already fitted
    top = max(t for _, t in bank)
    sig2 = float(np.mean([s * s for s, t in bank if t >= top / 30]))
    extra = tuple((float(np.sqrt(sig2)), t) for t in BANK_TAU_S if top < t <= FLICKER_HORIZON_S)
    return bank + extra


def block_innovations(
    r: np.ndarray, block_dwell: np.ndarray, block_n: np.ndarray, model: NoiseModel
) -> tuple[np.ndarray, np.ndarray]:
    """One-step-ahead prediction errors of block residuals under the noise model, and their variances.

    Each dwell starts from the prior (nothing carried across dwells). With a white model the
    prediction is zero and the innovations are the residuals themselves.
    """
    m = int(np.median(block_n))
    model = NoiseModel(model.white_mv, model.bi_sigma_mv, model.bi_tau_s, model.dt_s)  # the single term
    vb = model.block_variance(m)
    if not model.correlated:
        return r.copy(), np.full(len(r), vb)
    v_bias = vb - model.white_mv**2 / m
    rho = model.block_corr(m) * vb / v_bias if v_bias > 0 else 0.0
    rho = float(np.clip(rho, 0.0, 0.9999))
    q = v_bias * (1 - rho**2)
    nu = np.empty(len(r))
    s = np.empty(len(r))
    x, p = 0.0, v_bias
    prev = -1
    for j in range(len(r)):
        if block_dwell[j] != prev:
            x, p = 0.0, v_bias
            prev = block_dwell[j]
        rv = model.white_mv**2 / block_n[j]
        s[j] = p + rv
        nu[j] = r[j] - x
        k = p / s[j]
        x = x + k * nu[j]
        p = (1 - k) * p
        x, p = rho * x, rho * rho * p + q
    return nu, s
