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
    fit: WalkFit | None  # the walk, when it replaced findings and is a wander (not stage-level leftovers)
    white: WalkFit  # the same model without the walk (its "before")
    vs_stage_offsets: float | None = None  # BIC of the walk minus that of free offsets per power-on

    def public(self) -> dict:
        """What the JSON says of the check."""
        return {"replaced": [c.effect for c in self.replaced], "confounded": list(self.confounded),
                "named": self.fit is not None,
                "walk_mv_per_sqrt_h": self.fit.walk_mv_per_sqrt_h if self.fit is not None else None,
                "delta_bic_vs_stage_offsets": self.vs_stage_offsets}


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

    def fit(self, terms: list[Candidate], walk: bool, stage_offsets: bool = False) -> WalkFit:
        p = self.problem
        X = self.mean(p.design(terms))
        if stage_offsets:  # a free offset per power-on: leftovers that sit on the stages, not a wander
            stage = p.data.block_power_on()
            X = np.column_stack([X] + [self.mean((stage == s).astype(float)) for s in np.unique(stage)[1:]])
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
    """Compare the findings with a random walk (module docstring).

    The walk is considered only when the residual of the findings still wanders: a walk on top of
    them must improve BIC by more than |ΔBIC|. Then each finding that the walk makes unnecessary
    (dropping it, with the walk in, costs less than |ΔBIC|) is replaced, the weakest first. The walk
    is named only when it also beats a free offset per power-on by more than |ΔBIC|: leftovers of a
    form error sit on the stages, a wandering bias moves within them too; otherwise the replaced
    findings are still dropped (they were not supported) and nothing is claimed for the wander. Without
    a wandering residual, a finding is confounded with the walk when the walk in its place is
    within |ΔBIC| of it."""
    level = DwellLevel(problem)
    kept = list(terms)
    white = level.fit(kept, walk=False)
    on_top = level.fit(kept, walk=True)
    replaced: list[Candidate] = []
    confounded: list[str] = []
    if on_top.lam > 0 and on_top.bic - white.bic < DELTA_BIC:
        current = on_top
        while kept:
            fit, t = min(((level.fit([u for u in kept if u is not t], walk=True), t) for t in kept),
                         key=lambda x: x[0].bic)
            if fit.bic - current.bic >= -DELTA_BIC:
                break
            kept.remove(t)
            replaced.append(t)
            current = fit
        if not replaced:
            return WalkVerdict([], [], None, white)
        staged = level.fit(kept, walk=False, stage_offsets=True)
        wander = current.bic - staged.bic < DELTA_BIC
        return WalkVerdict(replaced, [], current if wander else None, level.fit(kept, walk=False),
                           float(current.bic - staged.bic))
    for t in kept:
        alt = level.fit([u for u in kept if u is not t], walk=True)
        if alt.lam > 0 and alt.bic - white.bic < -DELTA_BIC:
            confounded.append(t.effect)
    return WalkVerdict([], confounded, None, white)
