"""A wandering bias or a slow effect: the random-walk check of the findings.

A rate random walk (or flicker far below the dwell rate) moves the bias over hours. Within a
dwell it is invisible (the Allan test of ``noise.py`` sees minutes at most), but over a 40-h
campaign it wanders by about a millivolt, and slow deterministic effects (a drift, a lag, a
branch offset) fit part of one realisation. The two are told apart by what they predict between
dwells: a deterministic effect predicts every dwell from the design, a random walk predicts each
dwell only from the dwells before it, with an uncertainty that grows with the time between them.

So each finding is compared, on dwell means in campaign-time order, with a random walk in its
place: a Gaussian likelihood of the residual of the model with the finding and white dwell noise,
against the model without the finding and white noise plus a random walk (covariance
σ²·(D + λ·min(tᵢ, tⱼ)), the baseline and the other findings fitted by generalised least squares,
σ² and λ by maximum likelihood). BIC decides with the diagnosis' threshold:
- the walk is better by more than |ΔBIC|: the finding was a piece of the walk, and is replaced by
  ``bias_instability`` (a random walk);
- neither is better by that much: the two are confounded on this recording (one realisation
  cannot tell a drift from a walk; a repeated temperature at the end of the campaign can);
- the finding is better: it stays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg, optimize

from bench.diagnosis.selection import DELTA_BIC, Candidate, Problem

HOUR_S = 3600.0
LOG_LAMBDA_RANGE = (-12.0, 8.0)  # walk variance per hour relative to a dwell mean's white variance


@dataclass
class WalkFit:
    """The likelihood fit of one model on dwell means."""

    bic: float
    sigma2: float  # white variance of a dwell mean of median length (mV²)
    lam: float  # walk variance per hour, relative to sigma2 (0: no walk)
    innovations: np.ndarray  # one-step prediction errors of the dwell residuals (mV)
    resid: np.ndarray  # GLS residuals (mV)

    @property
    def walk_mv_per_sqrt_h(self) -> float:
        return float(np.sqrt(self.sigma2 * self.lam))


@dataclass
class WalkVerdict:
    """What the check concludes: findings the walk replaces, findings it is confounded with."""

    replaced: list[Candidate]
    confounded: list[str]
    fit: WalkFit | None  # the walk model finally chosen, when the walk replaced a finding
    white: WalkFit  # the same model without the walk (its "before")


class DwellLevel:
    """A problem's blocks averaged per dwell, in campaign-time order."""

    def __init__(self, problem: Problem):
        data = problem.data
        g = data.block_dwell
        self.problem = problem
        self.dwells, self.index = np.unique(g, return_inverse=True)
        self.wsum = np.bincount(self.index, weights=problem.w)
        n = np.bincount(self.index, weights=data.block_n)
        t = np.bincount(self.index, weights=problem.w * data.block_ctx().t_s) / self.wsum / HOUR_S
        order = np.argsort(t, kind="stable")
        self.order = order
        self.t_h = t[order]
        self.d = (np.median(n) / n)[order]  # white variance of each dwell mean, relative to a median one
        self.k = np.minimum.outer(self.t_h - self.t_h[0], self.t_h - self.t_h[0])
        # D^-1/2 K D^-1/2 = U diag(ev) Uᵀ once: every λ's likelihood is then a diagonal scaling
        root = 1.0 / np.sqrt(self.d)
        ev, self.u = np.linalg.eigh(self.k * root[:, None] * root[None, :])
        self.ev = np.maximum(ev, 0.0)
        self.root = root

    def mean(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            return (np.bincount(self.index, weights=self.problem.w * x) / self.wsum)[self.order]
        return np.column_stack([self.mean(x[:, j]) for j in range(x.shape[1])])

    def fit(self, terms: list[Candidate], walk: bool) -> WalkFit:
        p = self.problem
        X = self.mean(p.design(terms))
        y = self.mean(p.target(terms))
        n = len(y)
        scale = np.linalg.norm(X, axis=0)
        scale[scale == 0] = 1.0
        Xs = X / scale

        xr = self.u.T @ (Xs * self.root[:, None])
        yr = self.u.T @ (y * self.root)
        logdet_d = float(np.sum(np.log(self.d)))

        def m2ll_of(log_lam: float | None) -> tuple[float, float, float]:
            lam = 0.0 if log_lam is None else float(np.exp(log_lam))
            s = 1.0 / np.sqrt(1.0 + lam * self.ev)
            beta, *_ = np.linalg.lstsq(xr * s[:, None], yr * s, rcond=None)
            e = (yr - xr @ beta) * s
            sigma2 = float(e @ e) / n
            return n * np.log(max(sigma2, 1e-300)) + logdet_d + float(np.sum(np.log1p(lam * self.ev))) + n, sigma2, lam

        def profile(log_lam: float | None):
            m2ll, sigma2, lam = m2ll_of(log_lam)
            cov = np.diag(self.d) + lam * self.k
            chol = linalg.cholesky(cov, lower=True)
            wx = linalg.solve_triangular(chol, Xs, lower=True)
            wy = linalg.solve_triangular(chol, y, lower=True)
            beta, *_ = np.linalg.lstsq(wx, wy, rcond=None)
            e = wy - wx @ beta
            return m2ll, sigma2, lam, e * np.diag(chol), y - Xs @ beta

        log_lam = None
        if walk:
            res = optimize.minimize_scalar(lambda x: m2ll_of(x)[0], bounds=LOG_LAMBDA_RANGE, method="bounded",
                                           options={"xatol": 1e-3})
            if m2ll_of(float(res.x))[0] < m2ll_of(None)[0]:
                log_lam = float(res.x)
        m2ll, sigma2, lam, innov, resid = profile(log_lam)
        k = X.shape[1] + 1 + int(walk)
        return WalkFit(m2ll + k * np.log(n), sigma2, lam, innov, resid)


def check(problem: Problem, terms: list[Candidate]) -> WalkVerdict:
    """Compare each finding with a random walk in its place (module docstring)."""
    level = DwellLevel(problem)
    kept = list(terms)
    replaced: list[Candidate] = []
    white = level.fit(kept, walk=False)
    current = white
    while kept:
        trials = [(level.fit([u for u in kept if u is not t], walk=True), t) for t in kept]
        fit, t = min(trials, key=lambda x: x[0].bic)
        if fit.bic - current.bic >= DELTA_BIC or fit.lam <= 0:
            break
        kept.remove(t)
        replaced.append(t)
        current = fit
    walk_in = bool(replaced)
    confounded = []
    for t in kept:
        alt = level.fit([u for u in kept if u is not t], walk=True)
        if alt.lam > 0 and alt.bic - current.bic < -DELTA_BIC:
            confounded.append(t.effect)
    return WalkVerdict(replaced, confounded, current if walk_in else None, white)
