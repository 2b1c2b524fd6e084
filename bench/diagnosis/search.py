"""Candidates of an effect: its block columns, every form and amplitude subset, shapes on the form's
grid then refined, and the one-pass scan of a change time."""

from __future__ import annotations

import itertools

import numpy as np
from scipy import optimize

from bench.diagnosis.problem import Candidate, Fit, Problem, Projector
from bench.physics.effects import EFFECTS, Effect, Form

# --- candidate columns --------------------------------------------------------------------------


def effect_block_cols(problem: Problem, effect: str, shape: dict) -> dict[str, np.ndarray]:
    """Block means of an effect's columns (cached by the baseline they depend on, and an output stage's by
    the predicted output it compresses, ``problem.about``)."""
    about = problem.about if EFFECTS[effect].on_output and problem.about is not None else None
    key = (effect, tuple(sorted(shape.items())), id(problem.gyro), None if about is None else hash(about.tobytes()))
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
    ctx.prediction_mv = problem.about if EFFECTS[effect].on_output else None
    try:
        return {k: np.asarray(v, dtype=float) for k, v in EFFECTS[effect].columns(ctx, shape, problem.gyro).items()}
    finally:
        ctx.prediction_mv = None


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


def make_candidate(
    effect: str, form: Form, var: tuple[str, ...], shape: dict, cols: dict[str, np.ndarray]
) -> Candidate | None:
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


def best_of_form(
    problem: Problem,
    proj: Projector,
    eff: Effect,
    form: Form,
    start: Candidate | None,
    near: Candidate | None = None,
) -> Candidate | None:
    """The best variant and shape of one form, given the model (lowest projected BIC). With ``near`` (the
    form's optimum of a slightly different problem), the shapes the refinement places continue from
    ``near``'s; the grid alone searches the others."""
    if form.grid is None:
        grid = [{}]
    elif start is not None and form.extends:
        held = {k: v for k, v in start.shape.items() if k in form.shapes}
        # a new shape within a factor of two of one already held would only duplicate its column
        grid = [
            {**held, **g}
            for g in form.grid(problem.data.block_ctx())
            if form.refine != "log"
            or all(abs(np.log(v / h)) > np.log(2.0) for v in g.values() for h in held.values() if v > 0 and h > 0)
        ]
    else:
        ctx = problem.data.block_ctx()
        ctx.gyro = problem.gyro
        grid = form.grid(ctx)
    if near is not None and form.grid is not None and not form.subsets:
        # (a form with amplitude subsets keeps its whole grid: its variant is chosen with the grid's shapes)
        placed = {n: near.shape[n] for n in _refined(form) if n in near.shape}
        grid = list({tuple(sorted({**g, **placed}.items())): {**g, **placed} for g in grid}.values())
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
        bics = _scores(problem, proj, eff, group)
        if not np.isfinite(bics).any():
            continue
        j = int(np.argmin(bics))
        if best is None or bics[j] < best[0]:
            best = (float(bics[j]), group[j])
    if best is None:
        return None
    cand = best[1]
    if form.shapes:
        cand = refine_shape(problem, proj, eff, form, cand, near=near is not None)
    if eff.on_output:
        cand.about = problem.about
    return cand


def _scores(problem: Problem, proj: Projector, eff: Effect, group: list[Candidate]) -> np.ndarray:
    """BIC of the model plus each candidate; a candidate whose amplitude has the sign its physics excludes
    (a compression fitted as an expansion) is not one of the effect's shapes (infinite). Every subset of
    the amplitudes is tried, so the best admissible subset is the sign-constrained least squares."""
    bound = [[eff.nonnegative(p) for p in c.params] for c in group]
    if not any(any(b) for b in bound):
        return problem.score_many(proj, group)
    signs: list = []
    bics = problem.score_many(proj, group, signs)
    if signs:
        bad = np.any((signs[0] < 0) & np.asarray(bound, dtype=bool), axis=1)
        bics = np.where(bad, np.inf, bics)
    return bics


def best_candidate(
    problem: Problem, effect: str, terms: list[Candidate], proj: Projector | None = None, forms: list[str] | None = None
) -> Candidate | None:
    """The best form, variant and shape of ``effect`` given the model so far (lowest BIC)."""
    found = form_candidates(problem, effect, terms, proj, forms)
    return found[0] if found else None


def form_candidates(
    problem: Problem, effect: str, terms: list[Candidate], proj: Projector | None = None, forms: list[str] | None = None
) -> list[Candidate]:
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
        if eff.on_output:
            c = _linearised_best(problem, terms, proj, eff, form, found.get(form.extends) if form.extends else None)
        else:
            c = best_of_form(problem, proj, eff, form, found.get(form.extends) if form.extends else None)
        if c is None:
            continue
        found[form.name] = c
        if forms is not None and form.name not in forms:
            continue
        scored.append((problem.score(proj, c), c))
    return [c for _, c in sorted(scored, key=lambda x: x[0])]


LINEARISE_ROUNDS = 3  # an output stage's columns recomputed about the model's prediction with it; the
# prediction moves by the leverage of the compressed blocks on the baseline each round (a few % of it)


def predicted_output(problem: Problem, terms: list[Candidate], cand: Candidate | None = None) -> np.ndarray:
    """The block means the model of ``terms`` (with ``cand``, fitted) predicts, without ``cand``'s own part:
    what an output stage in ``cand`` compresses (the baseline and every other term)."""
    model = terms + ([cand] if cand is not None else [])
    f = problem.fit(model, with_cv=False)
    pred = problem.design(model) @ f.coef
    if cand is not None and cand.cols.shape[1]:
        pred = pred - cand.cols @ f.coef[problem.columns_of(model, cand)]
    for c in problem.fixed + terms:
        if c.offset is not None:
            pred = pred + c.offset
    return pred


def _linearised_best(
    problem: Problem, terms: list[Candidate], proj: Projector, eff: Effect, form: Form, start: Candidate | None
) -> Candidate | None:
    """The best of one form of an effect that acts on the whole output (saturation): its columns are
    computed about the predicted output of the model with it, by fixed-point rounds (the compression is
    fitted about the prediction without it, the model refitted with it, the prediction taken again):
    the baseline a compression distorts, and the other terms, are what the output stage compresses."""
    held = problem.about
    try:
        problem.about = predicted_output(problem, terms)
        c = best_of_form(problem, proj, eff, form, start)
        for _ in range(LINEARISE_ROUNDS):
            if c is None:
                break
            about = predicted_output(problem, terms, c)
            if float(np.max(np.abs(about - problem.about))) < 0.01 * problem.data.white_sigma_mv:
                break  # columns about this prediction would be those already fitted, to well below the noise
            problem.about = about
            # the prediction moved by a few % of the compressed blocks' excess: the optimum moves as little
            c = best_of_form(problem, proj, eff, form, start, near=c)
        return c
    finally:
        problem.about = held


NEAR_LOG = 0.05  # the first step (in log shape) of a search from the previous round's optimum: a round moves
# the prediction by a few % of the compressed excess, so a rail or sharpness by about as much


def _refined(form: Form) -> list[str]:
    """The shapes a form's refinement places continuously (the grid alone chooses the others)."""
    if form.refine in ("none", "steps"):
        return []
    return list(form.shapes[:1]) if form.refine == "first" else list(form.shapes)


def refine_shape(
    problem: Problem, proj: Projector, eff: Effect, form: Form, cand: Candidate, near: bool = False
) -> Candidate:
    """Continuous refinement of the shape parameters (log scale), or a finer search of a change time;
    ``near``: ``cand`` is close to the optimum (a simplex of ``NEAR_LOG`` about it)."""
    names = _refined(form)

    def make(shape: dict) -> Candidate:
        cols = effect_block_cols(problem, eff.name, shape)
        wild = any(a.endswith("[*]") for a in form.amplitudes)
        return (
            make_candidate(eff.name, form, tuple(amplitude_names(form, cols)) if wild else cand.params, shape, cols)
            or cand
        )

    if form.refine == "steps":
        return scan_change_time(problem, proj, eff, form, cand)
    if form.refine == "none":
        return cand
    x0 = np.log([cand.shape[n] for n in names])
    lo, hi = _grid_span(problem, form, names)  # the form's grid spans the shapes its physics allows

    def shaped(x) -> Candidate:
        return make(
            {**cand.shape, **{n: float(np.exp(np.clip(v, a, b))) for n, v, a, b in zip(names, x, lo, hi, strict=True)}}
        )

    worst = problem.score(proj, cand) + 1e6  # a shape whose amplitudes leave the physics: worse than any in it
    seen: dict[tuple[float, ...], float] = {}  # the optimum and the start are scored again below

    def cost(x) -> float:
        key = tuple(float(v) for v in np.atleast_1d(x))
        if key not in seen:
            b = float(_scores(problem, proj, eff, [shaped(x)])[0])
            seen[key] = b if np.isfinite(b) else worst
        return seen[key]

    if len(names) == 1:
        # to 10⁻⁵ in log shape: a clip level of 1 V is then placed within 0.01 mV, below a block mean's noise
        # over the whole bracket even from a previous optimum: a clipped output's BIC is rough in the rail at the
        # scale of the block means' spacing, and a local search would stop in another of its dips
        res = optimize.minimize_scalar(
            lambda v: cost([v]),
            bounds=(max(x0[0] - 0.7, lo[0]), min(x0[0] + 0.7, hi[0])),
            method="bounded",
            options={"xatol": 1e-5, "maxiter": 40},
        )
        x = [res.x]
    else:
        simplex = x0 + np.vstack([np.zeros(len(names)), NEAR_LOG * np.eye(len(names))]) if near else None
        res = optimize.minimize(
            cost,
            x0,
            method="Nelder-Mead",
            options={"xatol": 0.01, "fatol": 1e-3, "maxiter": 40 * len(names), "initial_simplex": simplex},
        )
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
    A = problem.whiten(np.column_stack([tmpl[p] for p in var]))  # rows from i on: exact at dwell starts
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
    variants = [
        c
        for v in form_variants(form, cols)
        if all(p in cols for p in v)
        for c in [make_candidate(eff.name, form, v, shape, cols)]
        if c is not None
    ]
    if not variants:
        return cand
    by_size: dict[int, list[Candidate]] = {}
    for c in variants:
        by_size.setdefault(c.cols.shape[1], []).append(c)
    best = min(
        (
            (float(b), c)
            for group in by_size.values()
            for b, c in zip(problem.score_many(proj, group), group, strict=True)
        ),
        key=lambda x: x[0],
    )
    return best[1]


def shape_uncertainty(problem: Problem, cand: Candidate, terms_without: list[Candidate], fit: Fit) -> dict[str, float]:
    """1-σ of each shape parameter from the curvature of the profile χ² (Δχ² = 1)."""
    eff = EFFECTS[cand.effect]
    form = eff.form(cand.form)
    dof = max(problem.data.n_blocks - problem.n_params(terms_without + [cand]), 1)
    s2 = fit.rss / dof
    held = problem.about
    problem.about = cand.about
    try:
        return _shape_uncertainty(problem, cand, terms_without, form, s2)
    finally:
        problem.about = held


def _shape_uncertainty(
    problem: Problem, cand: Candidate, terms_without: list[Candidate], form: Form, s2: float
) -> dict[str, float]:
    out = {}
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
