"""Fitting candidate effects jointly with the baseline, and choosing among them.

The baseline is the paper's model, V = Σ d_ij Ω^(i+1) T^j + V0 (eq. 1 with eq. 13), refitted with
every candidate. A candidate is one form of an effect (``bench.effects``: its amplitudes fitted
linearly, its shape parameters searched on the form's grid, then refined).

Selection (docs/effects.md, "Order of work"):
- forward: at each step every effect's best form is scored; it qualifies when its BIC improves by
  more than ``DELTA_BIC`` and its held-out gain is material in every held-out scheme
  (``material``); it must also qualify against the model whose earlier findings are refitted in
  their most flexible forms, so that a leftover of one effect's form error is not new physics;
- backward: after every acceptance each earlier finding is re-tested against the current model
  (ΔBIC and materiality without it) and dropped when it fails;
- confounding is measured, not listed: the best and a rival are confounded when the best adds
  nothing material once the rival is in the model, or their fitted contributions (after the
  rest of the model is projected out) are almost collinear.

Speed: the baseline columns are orthonormalised once; candidates are scored by projecting their
columns on the current model's orthonormal basis (no refit), and a full fit with both
cross-validation schemes is made only for each effect's best candidate, from per-fold Gram
matrices (one pass over the blocks per scheme).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats

from bench.diagnosis.data import DiagnosisData
from bench.effects import EFFECTS, Effect, Form
from bench.physics import GyroParams

K_FOLDS = 5
DELTA_BIC = -10.0
HELDOUT_MIN_CHI2 = 10.0  # held-out gain, in units of the noise floor of one block (see ``material``)
HELDOUT_MIN_FLOOR = 0.01  # …at least this fraction of the noise floor of the held-out error
HELDOUT_MIN_FRACTION = 0.25  # …and at least this fraction of the in-sample gain
CONFOUND_CORR = 0.95
RIVAL_FRACTION = 0.5  # a rival explaining less than this fraction of the best's gain cannot replace it
ABSORB_CORR = 0.5  # a rival this alike in shape that the finding absorbs may be present as well
MAX_EFFECTS = 6
MAX_STEPS = 10

DETERMINISTIC = [name for name, e in EFFECTS.items() if e.columns is not None]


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
    form: str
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
        return f"{self.effect}/{self.form}[{','.join(self.params)}]"


@dataclass
class Fit:
    coef: np.ndarray  # in the original (unweighted, unscaled) columns: baseline first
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
    sigma_floor2: float = 1.0  # weighted variance of a block residual from noise alone

    @classmethod
    def build(cls, data: DiagnosisData) -> "Problem":
        base, names = baseline_columns(data)
        y = data.block_mean(data.v)
        w = data.block_n / np.mean(data.block_n)
        folds = data.block_dwell % K_FOLDS
        p = cls(data, y, w, base, names, folds, heldout_schemes(data))
        p.sw = np.sqrt(w)
        bw = base * p.sw[:, None]
        p.base_norms = np.linalg.norm(bw, axis=0)
        p.base_norms[p.base_norms == 0] = 1.0
        q, r = np.linalg.qr(bw / p.base_norms)
        p.qb, p.rb = q, r
        p.sigma_floor2 = data.white_sigma_mv**2 / float(np.mean(data.block_n))
        p.fold_masks = [[s == f for f in np.unique(s) if f >= 0] for s in p.schemes]
        p.heldout_w = [np.where(s >= 0, w, 0.0) for s in p.schemes]
        return p

    @property
    def n_eff(self) -> float:
        return self.data.n_blocks / self.tau_int

    # -- design ------------------------------------------------------------------------------------
    def _extra(self, terms: list[Candidate]) -> np.ndarray:
        parts = [c.cols for c in self.fixed] + [c.cols for c in terms]
        return np.column_stack(parts) if parts and sum(p.shape[1] for p in parts) else np.zeros((len(self.y), 0))

    def design(self, terms: list[Candidate]) -> np.ndarray:
        return np.column_stack([self.base, self._extra(terms)])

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

    def bic_from_rss(self, rss: float, k: int) -> float:
        n = self.data.n_blocks
        return self.n_eff * np.log(max(rss, 1e-300) / n) + k * np.log(self.n_eff)

    def chi2(self, delta_rss: float, rss: float) -> float:
        """An RSS reduction in units of the noise: what BIC's likelihood term sees."""
        return self.n_eff * delta_rss / max(rss, 1e-300)

    # -- the whitened system: orthonormal baseline + scaled extra columns ---------------------------
    def _system(self, terms: list[Candidate]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        E = self._extra(terms) * self.sw[:, None]
        norms = np.linalg.norm(E, axis=0)
        norms[norms == 0] = 1.0
        Z = np.column_stack([self.qb, E / norms])
        return Z, self.target(terms) * self.sw, norms

    def _coef(self, beta: np.ndarray, enorms: np.ndarray) -> np.ndarray:
        """Coefficients of the original columns from the whitened system's."""
        nb = self.qb.shape[1]
        cb = np.linalg.solve(self.rb, beta[:nb]) / self.base_norms
        return np.concatenate([cb, beta[nb:] / enorms])

    def rss_of(self, terms: list[Candidate]) -> float:
        Z, yw, _ = self._system(terms)
        beta = _solve(Z.T @ Z, Z.T @ yw)
        r = yw - Z @ beta
        return float(r @ r)

    def fit(self, terms: list[Candidate], with_cv: bool = True, with_cov: bool = False) -> Fit:
        Z, yw, enorms = self._system(terms)
        G, b = Z.T @ Z, Z.T @ yw
        beta = _solve(G, b)
        rw = yw - Z @ beta
        r = rw / self.sw
        rss = float(rw @ rw)
        cvs = []
        if with_cv:
            for masks in self.fold_masks:
                cv = r.copy()  # blocks never held out keep their in-sample residual (weight 0 in the gains)
                for m in masks:
                    Zf = Z[m]
                    bf = _solve_pinv(G - Zf.T @ Zf, b - Zf.T @ yw[m])
                    cv[m] = (yw[m] - Zf @ bf) / self.sw[m]
                cvs.append(cv)
        else:
            cvs = [np.full_like(r, np.nan)]
        coef = self._coef(beta, enorms)
        cov = self._cluster_cov(self.design(terms), r) if with_cov else None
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

    # -- fast scoring: project candidates on the current model ---------------------------------------
    def projector(self, terms: list[Candidate]) -> "Projector":
        Z, yw, _ = self._system(terms)
        q = _orthonormal(Z)
        r = yw - q @ (q.T @ yw)
        return Projector(q, r, float(r @ r), self.n_params(terms))

    def score(self, proj: "Projector", cand: Candidate) -> float:
        """BIC of the current model plus ``cand``, without refitting it."""
        return float(self.score_many(proj, [cand])[0])

    def score_many(self, proj: "Projector", cands: list[Candidate]) -> np.ndarray:
        """BIC of the current model plus each candidate (same number of amplitudes), in one batch:
        the candidates' columns are projected on the model's orthonormal basis and the residual
        regressed on what is left (Frisch–Waugh), so nothing is refitted."""
        J = len(cands)
        q, r = proj.q, proj.r
        R = np.repeat(r[:, None], J, axis=1)
        offs = [j for j, c in enumerate(cands) if c.offset is not None]
        if offs:
            O = np.column_stack([cands[j].offset * self.sw for j in offs])
            R[:, offs] -= O - q @ (q.T @ O)
        m = cands[0].cols.shape[1]
        rss = np.einsum("ij,ij->j", R, R)
        if m:
            C = np.stack([c.cols for c in cands], axis=2) * self.sw[:, None, None]  # n × m × J
            nrm = np.sqrt(np.einsum("imj,imj->mj", C, C))
            nrm[nrm == 0] = 1.0
            C = C / nrm[None]
            flat = C.reshape(C.shape[0], -1)
            flat = flat - q @ (q.T @ flat)
            C = flat.reshape(C.shape)
            G = np.einsum("imj,inj->jmn", C, C)
            b = np.einsum("imj,ij->jm", C, R)
            G = G + np.eye(m)[None] * 1e-10
            coef = np.linalg.solve(G, b[..., None])[..., 0]
            rss = rss - np.einsum("jm,jm->j", coef, b)
        k = np.array([proj.k + c.n_params for c in cands])
        n = self.data.n_blocks
        return self.n_eff * np.log(np.maximum(rss, 1e-300) / n) + k * np.log(self.n_eff)

    # -- held-out gains -------------------------------------------------------------------------------
    def heldout_gains(self, before: Fit, after: Fit) -> list[float]:
        """Held-out gain in each scheme: the reduction of the held-out weighted squared error, in units of
        the noise floor of one block (a held-out Δχ², corrected for correlated noise)."""
        pairs = [(before.cv_resid, after.cv_resid)] + list(zip(before.cv_other, after.cv_other))
        return [float(np.sum(w * (a * a - b * b))) / self.sigma_floor2 / self.tau_int
                for w, (a, b) in zip(self.heldout_w, pairs)]

    def heldout_gain(self, cv_before: np.ndarray, cv_after: np.ndarray) -> tuple[float, float]:
        """z-score of the per-dwell reduction in held-out squared error, and its one-sided p."""
        g = self.data.block_dwell
        d = np.bincount(g, weights=self.w * (cv_before**2 - cv_after**2))
        d = d[np.bincount(g) > 0]
        if len(d) < 3 or np.std(d) == 0:
            return 0.0, 1.0
        z = float(np.mean(d) / (np.std(d, ddof=1) / np.sqrt(len(d))))
        return z, float(stats.norm.sf(z))


@dataclass
class Projector:
    q: np.ndarray
    r: np.ndarray
    rss: float
    k: int


def _orthonormal(Z: np.ndarray) -> np.ndarray:
    """An orthonormal basis of the columns of Z (by Cholesky of the Gram matrix: Z is already well
    conditioned, its baseline part orthonormal and the rest scaled, and this avoids a slow QR)."""
    G = Z.T @ Z
    try:
        L = np.linalg.cholesky(G + np.eye(len(G)) * 1e-12 * np.trace(G) / len(G))
        q = np.linalg.solve(L, Z.T).T
        return q
    except np.linalg.LinAlgError:
        return np.linalg.qr(Z)[0]


def _solve_pinv(G: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Least-squares solution of a training fold's normal equations. A column the fold does not
    support (a warm-up seen only at a held-out rate, one power-on's state: less than 0.1 % of its
    norm on the whole recording, where every column has unit norm) gets no weight, so the held-out
    prediction says "unknown" (zero) instead of extrapolating it."""
    keep = np.diag(G) > 1e-6
    out = np.zeros(len(b))
    out[keep] = np.linalg.lstsq(G[np.ix_(keep, keep)], b[keep], rcond=None)[0]
    return out


def _solve(G: np.ndarray, b: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.solve(G, b)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(G, b, rcond=None)[0]


def heldout_schemes(data: DiagnosisData) -> list[np.ndarray]:
    """Fold labels per block for the held-out checks of effects.

    - by rate level: every dwell at one rate is held out together (a fifth of the levels per fold),
      so structure peculiar to one rate cannot be learned from the same rate at other temperatures.
      The lowest and the highest rate are never held out (label −1): the check is of interpolation
      within the calibrated range; extrapolating an effect that lives at full scale (saturation)
      past the last rate the fit saw would test the form's tail, not whether the effect is there;
    - by temperature stage (when there are three or more): leave one stage out, so structure
      peculiar to one stage (or one stretch of campaign time) cannot be learned either.
    An effect of the library that is really there predicts held-out data in both.
    """
    omega = data.block_mean(data.omega)
    levels, idx = np.unique(np.round(omega, 6), return_inverse=True)
    inner = len(levels) - 2
    k = min(K_FOLDS, inner)
    if k >= 2:
        rate_folds = np.where((idx == 0) | (idx == len(levels) - 1), -1, (idx - 1) % k)
    else:
        rate_folds = data.block_dwell % K_FOLDS
    schemes = [rate_folds]
    stage = data.block_power_on()
    if stage.max() >= 2:
        schemes.append(stage)
    return schemes


def rms(x: np.ndarray, w: np.ndarray) -> float:
    return float(np.sqrt(np.sum(w * x * x) / np.sum(w)))


# --- candidate columns --------------------------------------------------------------------------

def effect_block_cols(problem: Problem, effect: str, shape: dict) -> dict[str, np.ndarray]:
    """Block means of an effect's columns (cached: the baseline they depend on is fixed by then)."""
    key = (effect, tuple(sorted(shape.items())), id(problem.gyro))
    hit = problem.cache.get(key)
    if hit is not None:
        return hit
    out = _raw_block_cols(problem, effect, shape)
    out = {k: v for k, v in out.items() if k.startswith("_") or np.ptp(v) > 0}  # a constant is the baseline's V0
    problem.cache[key] = out
    return out


def _raw_block_cols(problem: Problem, effect: str, shape: dict) -> dict[str, np.ndarray]:
    ctx = problem.data.block_ctx()
    ctx.gyro = problem.gyro
    return {k: np.asarray(v, dtype=float) for k, v in EFFECTS[effect].columns(ctx, shape, problem.gyro).items()}


def amplitude_names(form: Form, cols: dict[str, np.ndarray]) -> list[str]:
    names = []
    for a in form.amplitudes:
        if a.endswith("[*]"):
            names += [k for k in cols if k.startswith(a[:-3] + "[")]
        else:
            names.append(a)
    return names


def form_variants(form: Form, cols: dict[str, np.ndarray]) -> list[tuple[str, ...]]:
    """The amplitude sets a form is tried with (every subset, or all together)."""
    lin = amplitude_names(form, cols)
    has_offset = any(k.startswith("_") for k in cols)
    if not form.subsets:
        return [tuple(lin)]
    out = [c for k in range(1, len(lin) + 1) for c in itertools.combinations(lin, k)]
    return ([()] if has_offset else []) + out


def make_candidate(effect: str, form: Form, var: tuple[str, ...], shape: dict, cols: dict[str, np.ndarray]) -> Candidate | None:
    """A candidate from block columns; offsets (names starting with _) enter with a fixed amplitude of 1."""
    offset = None
    for k, v in cols.items():
        if k.startswith("_"):
            offset = v if offset is None else offset + v
    if var:
        if any(p not in cols for p in var):
            return None  # a column that does not vary on this recording (left out by effect_block_cols)
        mat = np.column_stack([cols[p] for p in var])
    else:
        if offset is None or not np.any(offset):
            return None
        mat = np.zeros((len(offset), 0))
    return Candidate(effect, form.name, var, dict(shape), mat, len(form.shapes), offset)


def _shape_of(form: Form, s: dict) -> dict:
    return {**form.fixed, **s}


def best_of_form(problem: Problem, proj: Projector, eff: Effect, form: Form, start: Candidate | None) -> Candidate | None:
    """The best variant and shape of one form, given the model (lowest projected BIC)."""
    if form.grid is None:
        grid = [{}]
    elif start is not None and form.extends:
        held = {k: v for k, v in start.shape.items() if k in form.shapes}
        # a new shape within a factor of two of one already held would only duplicate its column
        grid = [{**held, **g} for g in form.grid(problem.data.block_ctx())
                if form.refine != "log"
                or all(abs(np.log(v / h)) > np.log(2.0) for v in g.values() for h in held.values() if v > 0 and h > 0)]
    else:
        ctx = problem.data.block_ctx()
        ctx.gyro = problem.gyro
        grid = form.grid(ctx)
    by_size: dict[int, list[Candidate]] = {}
    for g in grid:
        shape = _shape_of(form, g)
        cols = effect_block_cols(problem, eff.name, shape)
        for var in form_variants(form, cols):
            if any(p not in cols for p in var):
                continue
            c = make_candidate(eff.name, form, var, shape, cols)
            if c is not None:
                by_size.setdefault(c.cols.shape[1], []).append(c)
    best: tuple[float, Candidate] | None = None
    for group in by_size.values():
        bics = problem.score_many(proj, group)
        j = int(np.argmin(bics))
        if best is None or bics[j] < best[0]:
            best = (float(bics[j]), group[j])
    if best is None:
        return None
    cand = best[1]
    if form.shapes:
        cand = refine_shape(problem, proj, eff, form, cand)
    return cand


def best_candidate(problem: Problem, effect: str, terms: list[Candidate], proj: Projector | None = None,
                   forms: list[str] | None = None) -> Candidate | None:
    """The best form, variant and shape of ``effect`` given the model so far (lowest BIC)."""
    found = form_candidates(problem, effect, terms, proj, forms)
    return found[0] if found else None


def form_candidates(problem: Problem, effect: str, terms: list[Candidate], proj: Projector | None = None,
                    forms: list[str] | None = None) -> list[Candidate]:
    """The best variant and shape of each form of ``effect`` given the model, best BIC first."""
    eff = EFFECTS[effect]
    proj = proj or problem.projector(terms)
    found: dict[str, Candidate] = {}
    scored: list[tuple[float, Candidate]] = []
    needed = None
    if forms is not None:
        needed = set(forms)
        for f in reversed(eff.forms):
            if f.name in needed and f.extends:
                needed.add(f.extends)
    for form in eff.forms:
        if needed is not None and form.name not in needed:
            continue
        c = best_of_form(problem, proj, eff, form, found.get(form.extends) if form.extends else None)
        if c is None:
            continue
        found[form.name] = c
        if forms is not None and form.name not in forms:
            continue
        scored.append((problem.score(proj, c), c))
    return [c for _, c in sorted(scored, key=lambda x: x[0])]


def refine_shape(problem: Problem, proj: Projector, eff: Effect, form: Form, cand: Candidate) -> Candidate:
    """Continuous refinement of the shape parameters (log scale), or a finer search of a change time."""
    names = list(form.shapes[:1]) if form.refine == "first" else list(form.shapes)

    def make(shape: dict) -> Candidate:
        cols = effect_block_cols(problem, eff.name, shape)
        wild = any(a.endswith("[*]") for a in form.amplitudes)
        return make_candidate(eff.name, form, tuple(amplitude_names(form, cols)) if wild else cand.params,
                              shape, cols) or cand

    if form.refine == "steps":
        return scan_change_time(problem, proj, eff, form, cand)
    if form.refine == "none":
        return cand
    x0 = np.log([cand.shape[n] for n in names])
    lo, hi = _grid_span(problem, form, names)  # the form's grid spans the shapes its physics allows

    def shaped(x) -> Candidate:
        return make({**cand.shape, **{n: float(np.exp(np.clip(v, a, b))) for n, v, a, b in zip(names, x, lo, hi)}})

    def cost(x) -> float:
        return problem.score(proj, shaped(x))

    if len(names) == 1:
        res = optimize.minimize_scalar(lambda v: cost([v]), bounds=(max(x0[0] - 0.7, lo[0]), min(x0[0] + 0.7, hi[0])),
                                       method="bounded",
                                       options={"xatol": 0.01, "maxiter": 25})
        x = [res.x]
    else:
        res = optimize.minimize(cost, x0, method="Nelder-Mead",
                                options={"xatol": 0.01, "fatol": 1e-3, "maxiter": 40 * len(names)})
        x = res.x
    return shaped(x) if cost(x) <= cost(x0) else cand


def _grid_span(problem: Problem, form: Form, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Log bounds of each shape over the form's grid (unbounded without a grid)."""
    lo, hi = np.full(len(names), -np.inf), np.full(len(names), np.inf)
    if form.grid is None:
        return lo, hi
    ctx = problem.data.block_ctx()
    ctx.gyro = problem.gyro
    grid = form.grid(ctx)
    for i, n in enumerate(names):
        vals = [g[n] for g in grid if n in g and g[n] > 0]
        if vals:
            lo[i], hi[i] = np.log(min(vals)), np.log(max(vals))
    return lo, hi


def scan_change_time(problem: Problem, proj: Projector, eff: Effect, form: Form, cand: Candidate) -> Candidate:
    """The best time of an abrupt change, at every block boundary, in one pass.

    The form's columns are a template switched on at the change time (``columns`` at a time before
    the recording gives the template). For a change at block i the columns are the template's rows
    from i on, so every product the projected regression needs is a reverse cumulative sum over
    the blocks: the whole scan costs one pass instead of one fit per block.
    """
    name = form.shapes[0]
    tmpl = _raw_block_cols(problem, eff.name, {**cand.shape, name: -1e9})  # switched on throughout: a
    # bias step's template is a constant, which the filtered columns would drop
    var = tuple(amplitude_names(form, tmpl)) if form.subsets else cand.params
    if not var or any(p not in tmpl for p in var):
        return cand
    A = np.column_stack([tmpl[p] for p in var]) * problem.sw[:, None]
    A = A / np.maximum(np.linalg.norm(A, axis=0), 1e-300)
    q, r = proj.q, proj.r

    def rev(x: np.ndarray) -> np.ndarray:
        return np.cumsum(x[::-1], axis=0)[::-1]

    qa = rev(q[:, :, None] * A[:, None, :])  # n × p × m: Qᵀ C_i
    cc = rev(A[:, :, None] * A[:, None, :])  # n × m × m: C_iᵀ C_i
    cr = rev(A * r[:, None])  # n × m: C_iᵀ r (Qᵀr = 0)
    G = cc - np.einsum("ipm,ipn->imn", qa, qa) + np.eye(len(var))[None] * 1e-12
    margin = 3
    idx = np.arange(margin, len(r) - margin)
    gain = np.einsum("im,im->i", cr[idx], np.linalg.solve(G[idx], cr[idx][..., None])[..., 0])
    i = int(idx[int(np.argmax(gain))])
    t = problem.data.block_ctx().t_s
    t0 = 0.5 * (t[i - 1] + t[i]) / 3600.0
    shape = {**cand.shape, name: t0}
    cols = effect_block_cols(problem, eff.name, shape)
    variants = [c for v in form_variants(form, cols) if all(p in cols for p in v)
                for c in [make_candidate(eff.name, form, v, shape, cols)] if c is not None]
    if not variants:
        return cand
    by_size: dict[int, list[Candidate]] = {}
    for c in variants:
        by_size.setdefault(c.cols.shape[1], []).append(c)
    best = min(((float(b), c) for group in by_size.values() for b, c in zip(problem.score_many(proj, group), group)),
               key=lambda x: x[0])
    return best[1]


def shape_uncertainty(problem: Problem, cand: Candidate, terms_without: list[Candidate], fit: Fit) -> dict[str, float]:
    """1-σ of each shape parameter from the curvature of the profile χ² (Δχ² = 1)."""
    out = {}
    eff = EFFECTS[cand.effect]
    form = eff.form(cand.form)
    dof = max(problem.data.n_blocks - problem.n_params(terms_without + [cand]), 1)
    s2 = fit.rss / dof * problem.tau_int
    for name in form.shapes:
        val = cand.shape[name]
        h = 0.05
        vals = []
        for f in (-h, 0.0, h):
            shape = dict(cand.shape, **{name: val * np.exp(f)})
            cols = effect_block_cols(problem, cand.effect, shape)
            c = make_candidate(cand.effect, form, cand.params, shape, cols) or cand
            vals.append(problem.rss_of(terms_without + [c]))
        curv = (vals[0] - 2 * vals[1] + vals[2]) / h**2 / s2
        out[name] = float(val / np.sqrt(curv / 2)) if curv > 0 else float("inf")
    return out


# --- the criteria ------------------------------------------------------------------------------------

@dataclass
class Verdict:
    """How one candidate does against one model."""

    cand: Candidate
    fit: Fit
    delta_bic: float
    gains: list[float]  # held-out gain per scheme (noise-floor units)
    chi2_in: float  # in-sample gain (noise units)
    n_eff: float = 1.0

    @property
    def passes(self) -> bool:
        return self.delta_bic < DELTA_BIC and material(self.gains, self.chi2_in, self.n_eff)


def material(gains: list[float], chi2_in: float, n_eff: float) -> bool:
    """The held-out gain is material (docs/effects.md, "Materiality"). In every held-out scheme:
    - the held-out mean squared error falls by at least HELDOUT_MIN_FLOOR of its noise floor (the
      variance of a 10-s block mean from noise alone): the effect's out-of-sample RMS is at least a
      tenth of the block noise, below which it changes no calibrated number;
    - and by at least HELDOUT_MIN_CHI2 noise-floor units in total (the evidence BIC asks of one
      parameter, on data the fit did not see);
    - and by at least HELDOUT_MIN_FRACTION of the in-sample gain: an effect that is there predicts
      held-out data about as well as it fits; a leftover that only fits does not."""
    g = min(gains) if gains else 0.0
    return g >= max(HELDOUT_MIN_CHI2, HELDOUT_MIN_FLOOR * n_eff) and g >= HELDOUT_MIN_FRACTION * chi2_in


def judge(problem: Problem, base_terms: list[Candidate], base_fit: Fit, cand: Candidate) -> Verdict:
    f = problem.fit(base_terms + [cand])
    gains = problem.heldout_gains(base_fit, f)
    chi2_in = problem.chi2(base_fit.rss - f.rss, f.rss)
    return Verdict(cand, f, f.bic - base_fit.bic, gains, chi2_in, problem.n_eff)


@dataclass
class Step:
    chosen: Candidate
    fit: Fit
    delta_bic: float
    gains: list[float]
    qualified: list[tuple[Candidate, float, float]]  # (candidate, delta_bic, weakest held-out gain)
    dropped: list[str] = field(default_factory=list)

    @property
    def z(self) -> float:
        return min(self.gains) if self.gains else 0.0


def flexible(problem: Problem, terms: list[Candidate]) -> list[Candidate]:
    """The terms with each one refitted in its most flexible form, the others held."""
    out = list(terms)
    for i, t in enumerate(terms):
        eff = EFFECTS[t.effect]
        rich = eff.richest
        if rich.name == t.form and not rich.shapes:
            continue
        others = out[:i] + out[i + 1:]
        c = best_candidate(problem, t.effect, others, forms=[rich.name])
        if c is not None:
            out[i] = c
    return out


def reoptimise(problem: Problem, terms: list[Candidate]) -> list[Candidate]:
    """Each term's form and shape chosen again given the others (they were chosen before the others
    came): the best-fitting form that still passes the held-out checks against the others, or else
    the accepted form with its shape refitted."""
    out = list(terms)
    for i, t in enumerate(terms):
        others = out[:i] + out[i + 1:]
        proj = problem.projector(others)
        base = problem.fit(others)
        chosen = None
        for c in form_candidates(problem, t.effect, others, proj):
            if c.form == t.form or judge(problem, others, base, c).passes:
                chosen = c
                break
        if chosen is not None and problem.score(proj, chosen) < problem.score(proj, t):
            out[i] = chosen
    return out


def _contribution(problem: Problem, proj: Projector, cand: Candidate) -> np.ndarray:
    """The candidate's fitted contribution after the current model is projected out (whitened)."""
    v = np.zeros(len(problem.y))
    r = proj.r
    if cand.offset is not None:
        ow = cand.offset * problem.sw
        v = ow - proj.q @ (proj.q.T @ ow)
    if cand.cols.shape[1]:
        C = cand.cols * problem.sw[:, None]
        C = C - proj.q @ (proj.q.T @ C)
        coef, *_ = np.linalg.lstsq(C, r - v, rcond=None)
        v = v + C @ coef
    return v


def relinearise(problem: Problem, terms: list[Candidate], rounds: int = 2) -> list[Candidate]:
    """Terms whose columns depend on the baseline's own prediction (saturation's compression, the lag's
    ∂V/∂T) are computed from the baseline fitted without them; once one is in, the baseline is refitted
    with it and the columns computed again, so a compression does not bias the k it compresses."""
    if not any(t.offset is not None for t in terms):
        return terms
    for _ in range(rounds):
        f = problem.fit(terms, with_cv=False)
        problem.gyro = gyro_from_baseline(f.coef, problem.gyro.noise_mv)
        terms = reoptimise(problem, terms)
    return terms


def _adds_to(problem: Problem, terms: list[Candidate], rival: Candidate, effect: str) -> bool:
    """With the rival in the model (both refitted in their best forms), does ``effect`` still add
    something material? If not, the recording cannot tell the two apart."""
    c = best_candidate(problem, effect, terms + [rival])
    if c is None:
        return False
    joint = reoptimise(problem, terms + [rival, c])
    with_fit = problem.fit(joint)
    without = problem.fit(joint[:-1])
    v = Verdict(c, with_fit, with_fit.bic - without.bic, problem.heldout_gains(without, with_fit),
                problem.chi2(without.rss - with_fit.rss, with_fit.rss), problem.n_eff)
    return v.passes


def forward_select(problem: Problem, pool: list[str]) -> tuple[list[Candidate], list[Step], list[list[str]]]:
    """Forward selection with backward elimination; returns the accepted terms, the steps and the
    confounded groups (each group: the finding first, then the alternatives that fit equally well)."""
    terms: list[Candidate] = []
    steps: list[Step] = []
    groups: list[list[str]] = []
    excluded: set[str] = set()
    absorbed: list[Candidate] = []  # rivals the findings absorbed: they may be present as well
    current = problem.fit(terms)
    for _ in range(MAX_STEPS):
        if len(terms) >= MAX_EFFECTS:
            break
        proj = problem.projector(terms)
        flex = flexible(problem, terms) if terms else []
        flex_fit = problem.fit(flex) if terms else current
        flex_proj = problem.projector(flex) if terms else proj
        verdicts: list[Verdict] = []
        near: list[Verdict] = []  # pass BIC but not the held-out checks: alternatives, not findings
        for eff in pool:
            if eff in excluded or any(t.effect == eff for t in terms):
                continue
            judged = [judge(problem, terms, current, c) for c in form_candidates(problem, eff, terms, proj)]
            ok = [v for v in judged if v.passes]
            if not ok:
                near += [v for v in judged[:1] if v.delta_bic < DELTA_BIC]
                continue
            v = min(ok, key=lambda x: x.delta_bic)
            if terms:  # must survive the earlier findings in their flexible forms
                flex_ok = any(judge(problem, flex, flex_fit, cf).passes
                              for cf in form_candidates(problem, eff, flex, flex_proj))
                if not flex_ok:
                    continue
            verdicts.append(v)
        if not verdicts:
            break
        verdicts.sort(key=lambda v: v.delta_bic)
        best = verdicts[0]
        group = [best.cand.effect] + _hidden_by(problem, flex, absorbed, best.cand.effect)
        cont_best = _contribution(problem, proj, best.cand)
        for rival in verdicts[1:] + near:
            if rival.chi2_in < RIVAL_FRACTION * best.chi2_in:
                continue  # explains too little of what the best explains to stand in for it
            corr = _corr(_contribution(problem, proj, rival.cand), cont_best)
            if corr >= CONFOUND_CORR or (rival.passes and not _adds_to(problem, terms, rival.cand, best.cand.effect)):
                group.append(rival.cand.effect)
        terms = reoptimise(problem, terms + [best.cand])
        terms = relinearise(problem, terms)
        current = problem.fit(terms)
        alike = [v for v in verdicts[1:] if _corr(_contribution(problem, proj, v.cand), cont_best) >= ABSORB_CORR]
        for rival in _absorbed_rivals(problem, terms, alike, group):
            group.append(rival.effect)
            absorbed.append(rival)
        if len(group) > 1:
            groups.append(group)
            excluded.update(group[1:])
        terms, dropped = eliminate(problem, terms)
        excluded.update(dropped)
        for g in [g for g in groups if g[0] in dropped and len(g) > 1]:
            groups.remove(g)  # a dropped finding's alternatives are offered again, all but the closest
            excluded.difference_update(x for x in g[2:] if x not in dropped)
            absorbed = [a for a in absorbed if a.effect not in g]
        current = problem.fit(terms)
        steps.append(Step(best.cand, current, best.delta_bic, best.gains,
                          [(v.cand, v.delta_bic, min(v.gains)) for v in verdicts], dropped))
    return terms, steps, groups


def _hidden_by(problem: Problem, flex: list[Candidate], absorbed: list[Candidate], effect: str) -> list[str]:
    """The absorbed rivals (possibly present, hidden by earlier findings) without which ``effect``
    would not qualify: it cannot be told apart from them."""
    out = []
    for a in absorbed:
        model = flex + [a]
        fit = problem.fit(model)
        proj = problem.projector(model)
        if not any(judge(problem, model, fit, c).passes for c in form_candidates(problem, effect, model, proj)):
            out.append(a.effect)
    return out


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    """|cos| of the angle between two fitted contributions."""
    den = float(np.linalg.norm(a) * np.linalg.norm(b))
    return abs(float(a @ b)) / den if den > 0 else 0.0


def _absorbed_rivals(problem: Problem, terms: list[Candidate], rivals: list[Verdict], group: list[str]) -> list[Candidate]:
    """Rivals alike in shape (``ABSORB_CORR``) that were findings on their own at this step and add
    nothing material once the step's finding is in: the finding's form absorbs them, so the recording cannot say whether they are
    there too. They join the finding's confounded set, and a later finding that would not qualify
    with one of them in the model is confounded with it (``_hidden_by``)."""
    current = problem.fit(terms)
    proj = problem.projector(terms)
    out = []
    for rival in rivals:
        if rival.cand.effect in group:
            continue
        if not any(judge(problem, terms, current, c).passes for c in form_candidates(problem, rival.cand.effect, terms, proj)):
            out.append(rival.cand)
    return out


def eliminate(problem: Problem, terms: list[Candidate]) -> tuple[list[Candidate], list[str]]:
    """Backward elimination: every finding must keep ΔBIC < −10 and a material held-out gain in the
    current model; the weakest that fails is dropped, and the rest re-tested."""
    dropped = []
    while terms:
        full = problem.fit(terms)
        worst = None
        for t in terms:
            others = [u for u in terms if u is not t]
            without = problem.fit(others)
            v = Verdict(t, full, full.bic - without.bic, problem.heldout_gains(without, full),
                        problem.chi2(without.rss - full.rss, full.rss), problem.n_eff)
            if not v.passes and (worst is None or v.delta_bic > worst[0]):
                worst = (v.delta_bic, t)
        if worst is None:
            break
        terms = [u for u in terms if u is not worst[1]]
        dropped.append(worst[1].effect)
    return terms, dropped
