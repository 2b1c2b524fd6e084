"""Fitting candidate effects jointly with the baseline, and choosing among them.

The baseline is the paper's model, V = Σ d_ij Ω^(i+1) T^j + V0 (eq. 1 with eq. 13), refitted with
every candidate. A candidate is an effect from ``bench.effects`` with a subset of its amplitude
parameters (fitted linearly) and its shape parameters (searched on a grid, then refined).

Selection is forward and greedy. A candidate is accepted only when both hold:
- its information criterion improves by more than ``DELTA_BIC`` (BIC on block means, with the
  effective number of independent blocks when the noise is correlated): for one parameter that
  is a likelihood-ratio p below 1e-5, strict enough for a dozen candidates in several steps;
- its held-out error improves in every scheme of ``heldout_schemes`` (whole rate levels held out;
  whole temperature stages held out).
Two candidates are reported as confounded when both pass, their criteria are within
``CONFOUND_BIC`` of each other, and the second no longer passes once the first is in the model.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats

from bench.diagnosis.data import DiagnosisData
from bench.effects import EFFECTS
from bench.physics import GyroParams

K_FOLDS = 5
DELTA_BIC = -10.0
CONFOUND_BIC = 10.0
MAX_EFFECTS = 6

SAMPLE_LEVEL = {"warmup_transient"}  # varies within a block; the others are evaluated at block means
DETERMINISTIC = [name for name, e in EFFECTS.items() if e.columns is not None]
WARMUP_TAU_GRID = tuple(float(x) for x in np.geomspace(10.0, 3000.0, 11))
SAT_RAIL_FACTORS = (0.8, 0.9, 1.0, 1.1, 1.25, 1.5, 2.0, 3.0)
SAT_SHARPNESS = (2.0, 4.0, 8.0, 16.0)


def wls(X: np.ndarray, y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted least squares on column-scaled data (the columns span many decades)."""
    sw = np.sqrt(w)
    A = X * sw[:, None]
    norms = np.linalg.norm(A, axis=0)
    norms[norms == 0] = 1.0
    coef, *_ = np.linalg.lstsq(A / norms, y * sw, rcond=None)
    return coef / norms


def baseline_columns(data: DiagnosisData) -> tuple[np.ndarray, list[str]]:
    """Block means of Ω^(i+1)·T^j (i, j = 0…2) and 1: the paper model's columns."""
    cols, names = [], []
    for i in range(3):
        for j in range(3):
            cols.append(data.block_mean(data.omega ** (i + 1) * data.temp**j))
            names.append(f"d{i}{j}")
    cols.append(np.ones(data.n_blocks))
    names.append("v0_mv")
    return np.column_stack(cols), names


def gyro_from_baseline(coef: np.ndarray, noise_mv: float) -> GyroParams:
    d = np.asarray(coef[:9], dtype=float).reshape(3, 3)
    return GyroParams(d=d, v0_mv=float(coef[9]), noise_mv=noise_mv, effects={})


@dataclass
class Candidate:
    effect: str
    params: tuple[str, ...]  # fitted amplitude names
    shape: dict[str, float]
    cols: np.ndarray  # block means, one column per amplitude (may have no columns)
    n_shape: int = 0
    offset: np.ndarray | None = None  # block means of a contribution with no free amplitude

    @property
    def n_params(self) -> int:
        return len(self.params) + self.n_shape

    @property
    def key(self) -> str:
        return f"{self.effect}[{','.join(self.params)}]"


@dataclass
class Fit:
    coef: np.ndarray
    resid: np.ndarray
    rss: float
    bic: float
    cv_resid: np.ndarray  # held-out residuals, first scheme (rate levels)
    cov: np.ndarray | None = None
    cv_other: list[np.ndarray] = field(default_factory=list)  # the other schemes


@dataclass
class Problem:
    """Block-level data, the baseline columns, folds and the noise scaling of the criterion."""

    data: DiagnosisData
    y: np.ndarray
    w: np.ndarray
    base: np.ndarray
    base_names: list[str]
    folds: np.ndarray  # by dwell (used for the noise model)
    schemes: list[np.ndarray]  # held-out schemes for effects: by rate level, by temperature stage
    tau_int: float = 1.0
    gyro: GyroParams | None = None
    fixed: list[Candidate] = field(default_factory=list)  # terms of a given sim model, always in
    cache: dict = field(default_factory=dict)

    @classmethod
    def build(cls, data: DiagnosisData) -> "Problem":
        base, names = baseline_columns(data)
        y = data.block_mean(data.v)
        w = data.block_n / np.mean(data.block_n)
        folds = data.block_dwell % K_FOLDS
        return cls(data, y, w, base, names, folds, heldout_schemes(data))

    @property
    def n_eff(self) -> float:
        return self.data.n_blocks / self.tau_int

    def design(self, terms: list[Candidate]) -> np.ndarray:
        parts = [self.base] + [c.cols for c in self.fixed] + [c.cols for c in terms]
        return np.column_stack(parts)

    def columns_of(self, terms: list[Candidate], term: Candidate) -> slice:
        """Where ``term``'s amplitudes sit among the coefficients of a fit of ``terms``."""
        start = self.base.shape[1] + sum(c.cols.shape[1] for c in self.fixed)
        for t in terms:
            if t is term:
                return slice(start, start + t.cols.shape[1])
            start += t.cols.shape[1]
        raise ValueError(f"{term.key} is not among the terms")

    def n_params(self, terms: list[Candidate]) -> int:
        return self.base.shape[1] + sum(c.n_params for c in self.fixed) + sum(c.n_params for c in terms)

    def target(self, terms: list[Candidate]) -> np.ndarray:
        y = self.y
        for c in self.fixed + terms:
            if c.offset is not None:
                y = y - c.offset
        return y

    def rss_of(self, terms: list[Candidate]) -> float:
        X, y = self.design(terms), self.target(terms)
        r = y - X @ wls(X, y, self.w)
        return float(np.sum(self.w * r * r))

    def bic_from_rss(self, rss: float, k: int) -> float:
        n = self.data.n_blocks
        return self.n_eff * np.log(rss / n) + k * np.log(self.n_eff)

    def fit(self, terms: list[Candidate], with_cv: bool = True, with_cov: bool = False) -> Fit:
        X, y = self.design(terms), self.target(terms)
        coef = wls(X, y, self.w)
        r = y - X @ coef
        rss = float(np.sum(self.w * r * r))
        cvs = []
        if with_cv:
            for folds in self.schemes:
                cv = np.empty_like(r)
                for f in np.unique(folds):
                    test = folds == f
                    c = wls(X[~test], y[~test], self.w[~test])
                    cv[test] = y[test] - X[test] @ c
                cvs.append(cv)
        else:
            cvs = [np.full_like(r, np.nan)]
        cov = self._cluster_cov(X, r) if with_cov else None
        return Fit(coef, r, rss, self.bic_from_rss(rss, self.n_params(terms)), cvs[0], cov, cvs[1:])

    def _cluster_cov(self, X: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Cluster-robust (by dwell) covariance of the coefficients: honest under correlated noise."""
        A = X * self.w[:, None]
        norms = np.linalg.norm(X, axis=0)
        norms[norms == 0] = 1.0
        Xs = X / norms
        bread = np.linalg.pinv((Xs * self.w[:, None]).T @ Xs)
        g = self.data.block_dwell
        scores = np.zeros((g.max() + 1, X.shape[1]))
        np.add.at(scores, g, (A / norms) * r[:, None])
        G = len(np.unique(g))
        meat = scores.T @ scores * G / max(G - 1, 1)
        cov_s = bread @ meat @ bread
        return cov_s / np.outer(norms, norms)

    def heldout_gain_fits(self, before: Fit, after: Fit) -> tuple[float, float]:
        """The weaker of the held-out gains over all schemes (an effect must predict in each)."""
        pairs = [(before.cv_resid, after.cv_resid)] + list(zip(before.cv_other, after.cv_other))
        return min((self.heldout_gain(a, b) for a, b in pairs), key=lambda zp: zp[0])

    def heldout_gain(self, cv_before: np.ndarray, cv_after: np.ndarray) -> tuple[float, float]:
        """z-score of the per-dwell reduction in held-out squared error, and its one-sided p."""
        g = self.data.block_dwell
        d = np.bincount(g, weights=self.w * (cv_before**2 - cv_after**2))
        d = d[np.bincount(g) > 0]
        if len(d) < 3 or np.std(d) == 0:
            return 0.0, 1.0
        z = float(np.mean(d) / (np.std(d, ddof=1) / np.sqrt(len(d))))
        return z, float(stats.norm.sf(z))


def heldout_schemes(data: DiagnosisData) -> list[np.ndarray]:
    """Fold labels per block for the held-out checks of effects.

    - by rate level: every dwell at one rate is held out together (a fifth of the levels per fold),
      so structure peculiar to one rate cannot be learned from the same rate at other temperatures;
    - by temperature stage (when there are three or more): leave one stage out, so structure
      peculiar to one stage (or one stretch of campaign time) cannot be learned either.
    An effect of the library that is really there predicts held-out data in both.
    """
    omega = data.block_mean(data.omega)
    levels, idx = np.unique(np.round(omega, 6), return_inverse=True)
    k = min(K_FOLDS, len(levels))
    schemes = [idx % k if k >= 2 else data.block_dwell % K_FOLDS]
    stage = data.block_power_on()
    if stage.max() >= 2:
        schemes.append(stage)
    return schemes


def rms(x: np.ndarray, w: np.ndarray) -> float:
    return float(np.sqrt(np.sum(w * x * x) / np.sum(w)))


# --- candidate columns --------------------------------------------------------------------------

def _effect_block_cols(problem: Problem, effect: str, shape: dict) -> dict[str, np.ndarray]:
    """Block means of an effect's columns (cached: the baseline they depend on is fixed by then)."""
    key = (effect, tuple(sorted(shape.items())), id(problem.gyro))
    hit = problem.cache.get(key)
    if hit is not None:
        return hit
    data = problem.data
    if effect in SAMPLE_LEVEL:
        cols = EFFECTS[effect].columns(data.ctx(), shape, problem.gyro)
        out = {k: data.block_mean(v) for k, v in cols.items()}
    else:
        out = {k: np.asarray(v, dtype=float) for k, v in EFFECTS[effect].columns(data.block_ctx(), shape, problem.gyro).items()}
    problem.cache[key] = out
    return out


def shape_grid(problem: Problem, effect: str) -> list[dict[str, float]]:
    if effect == "warmup_transient":
        return [{"tau_s": t} for t in WARMUP_TAU_GRID]
    if effect == "saturation":
        g = problem.gyro
        x = np.abs(np.asarray(g.d)[0, 0] * problem.data.omega).max() if problem.data.n_blocks else 1.0
        span = float(np.max(np.abs(problem.y - g.v0_mv)))
        span = max(span, x)
        return [{"rail_mv": f * span, "sharpness": s} for f in SAT_RAIL_FACTORS for s in SAT_SHARPNESS]
    return [{}]


def variants(effect: str) -> list[tuple[str, ...]]:
    lin = [p.name for p in EFFECTS[effect].params if p.linear]
    if effect == "saturation":
        return [()]  # the compression follows from the rail and sharpness alone
    return [c for k in range(1, len(lin) + 1) for c in itertools.combinations(lin, k)]


def candidates_for(problem: Problem, effect: str, terms: list[Candidate]) -> Candidate | None:
    """The best variant and shape of ``effect`` given the model so far (lowest BIC)."""
    grid = shape_grid(problem, effect)
    n_shape = len([p for p in EFFECTS[effect].params if not p.linear])
    best: tuple[float, Candidate] | None = None
    base_k = problem.n_params(terms)
    for shape in grid:
        cols = _effect_block_cols(problem, effect, shape)
        for var in variants(effect):
            c = _make(effect, var, shape, cols, n_shape)
            if c is None:
                continue
            rss = problem.rss_of(terms + [c])
            bic = problem.bic_from_rss(rss, base_k + c.n_params)
            if best is None or bic < best[0]:
                best = (bic, c)
    if best is None:
        return None
    cand = best[1]
    if n_shape:
        cand = _refine_shape(problem, cand, terms)
    return cand


def _make(effect: str, var: tuple[str, ...], shape: dict, cols: dict[str, np.ndarray], n_shape: int) -> Candidate | None:
    """A candidate from block columns; offsets (names starting with _) enter with a fixed amplitude of 1."""
    offset = None
    for k, v in cols.items():
        if k.startswith("_"):
            offset = v if offset is None else offset + v
    if var:
        mat = np.column_stack([cols[p] for p in var])
        if not np.any(np.ptp(mat, axis=0) > 0):
            return None
    else:
        if offset is None or not np.any(offset):
            return None
        mat = np.zeros((len(offset), 0))
    return Candidate(effect, var, dict(shape), mat, n_shape, offset)


def _refine_shape(problem: Problem, cand: Candidate, terms: list[Candidate]) -> Candidate:
    names = sorted(cand.shape)
    x0 = np.log([cand.shape[n] for n in names])

    def make(x) -> Candidate:
        shape = {n: float(np.exp(v)) for n, v in zip(names, x)}
        cols = _effect_block_cols(problem, cand.effect, shape)
        return _make(cand.effect, cand.params, shape, cols, cand.n_shape) or cand

    def cost(x) -> float:
        return problem.rss_of(terms + [make(x)])

    if len(names) == 1:
        res = optimize.minimize_scalar(lambda v: cost([v]), bounds=(x0[0] - 0.7, x0[0] + 0.7), method="bounded",
                                       options={"xatol": 0.01, "maxiter": 25})
        x = [res.x]
    else:
        res = optimize.minimize(cost, x0, method="Nelder-Mead", options={"xatol": 0.01, "fatol": 1e-6, "maxiter": 60})
        x = res.x
    best = make(x)
    return best if cost(x) <= cost(x0) else cand


def shape_uncertainty(problem: Problem, cand: Candidate, terms_without: list[Candidate], fit: Fit) -> dict[str, float]:
    """1-σ of each shape parameter from the curvature of the profile χ² (Δχ² = 1)."""
    out = {}
    dof = max(problem.data.n_blocks - problem.n_params(terms_without + [cand]), 1)
    s2 = fit.rss / dof * problem.tau_int
    for name, val in cand.shape.items():
        h = 0.05
        vals = []
        for f in (-h, 0.0, h):
            shape = dict(cand.shape, **{name: val * np.exp(f)})
            cols = _effect_block_cols(problem, cand.effect, shape)
            c = _make(cand.effect, cand.params, shape, cols, cand.n_shape) or cand
            vals.append(problem.rss_of(terms_without + [c]))
        curv = (vals[0] - 2 * vals[1] + vals[2]) / h**2 / s2
        out[name] = float(val / np.sqrt(curv / 2)) if curv > 0 else float("inf")
    return out


@dataclass
class Step:
    chosen: Candidate
    fit: Fit
    delta_bic: float
    z: float
    p: float
    qualified: list[tuple[Candidate, float, float]]  # (candidate, delta_bic, z) of every passing effect


def passes(delta_bic: float, gain_z: float) -> bool:
    """Significant (BIC) and better at predicting held-out dwells.

    The held-out gain is required to be positive, not tested against a level: an effect confined to
    a few dwells (a warm-up) improves those a lot and the rest not at all, and a paired test across
    all dwells would cap its z-score near the square root of their number.
    """
    return delta_bic < DELTA_BIC and gain_z > 0


def forward_select(problem: Problem, pool: list[str]) -> tuple[list[Candidate], list[Step], list[tuple[str, str]]]:
    """Greedy forward selection; returns the accepted terms, the steps and the confounded pairs."""
    terms: list[Candidate] = []
    steps: list[Step] = []
    confounded: list[tuple[str, str]] = []
    current = problem.fit(terms)
    remaining = list(pool)
    while remaining and len(terms) < MAX_EFFECTS:
        scored = []
        for eff in remaining:
            c = candidates_for(problem, eff, terms)
            if c is None:
                continue
            f = problem.fit(terms + [c])
            dbic = f.bic - current.bic
            z, p = problem.heldout_gain_fits(current, f)
            scored.append((c, f, dbic, z, p))
        ok = [s for s in scored if passes(s[2], s[3])]
        if not ok:
            break
        ok.sort(key=lambda s: s[2])
        c, f, dbic, z, p = ok[0]
        steps.append(Step(c, f, dbic, z, p, [(s[0], s[2], s[3]) for s in ok]))
        for other in ok[1:]:
            if other[2] - dbic < CONFOUND_BIC:
                c2 = candidates_for(problem, other[0].effect, terms + [c])
                if c2 is None:
                    confounded.append((c.effect, other[0].effect))
                    continue
                f2 = problem.fit(terms + [c, c2])
                z2, p2 = problem.heldout_gain_fits(f, f2)
                if not passes(f2.bic - f.bic, z2):
                    confounded.append((c.effect, other[0].effect))
        terms.append(c)
        current = f
        remaining.remove(c.effect)
        remaining = [e for e in remaining if (c.effect, e) not in confounded]
    return terms, steps, confounded
