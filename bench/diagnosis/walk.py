"""The random walk of the noise model and the deterministic terms, estimated in turn in one likelihood."""

from __future__ import annotations

import numpy as np

from bench.diagnosis.selection import (
    CONFOUND_MARGIN,
    DELTA_BIC,
    Candidate,
    Confounded,
    Problem,
    best_candidate,
    forward_select,
)

WALK_ROUNDS = 3  # the walk and the findings estimated in turn; they agree within a factor 1.5 after two here


def select_with_walk(problem: Problem, pool: list[str]):
    """The deterministic findings under the noise model's random walk. Every fit maximises its own
    walk (``Problem.fit``), so every decision compares models each with its walk, in one likelihood;
    the screening of shapes and forms uses one walk at a time, which the selected model's own then
    replaces, until it no longer changes (a factor 1.5 in variance is within its own uncertainty);
    the best of the selected models by BIC is kept.
    The first screening is without a walk: a deterministic drift is a mean, and its shape is found
    before any walk can take it for a wander (a walk the model does not need then goes back to 0)."""
    lam = 0.0
    found = []
    for _ in range(WALK_ROUNDS):
        problem.set_walk(lam)
        terms, steps, rivals = forward_select(problem, pool)
        fit = problem.fit(terms, with_cv=False)
        found.append((fit.bic, lam, terms, steps, rivals))
        new = fit.walk
        if new == lam or (lam > 0 and new > 0 and abs(np.log(new / lam)) < np.log(1.5)):
            break
        lam = new
    # the rounds are steps towards one maximum of one likelihood: of the models they selected, the
    # best by that likelihood (each with its own walk) is the answer, not merely the last
    _, lam, terms, steps, rivals = min(found, key=lambda x: x[0])
    problem.set_walk(lam)
    return terms, steps, rivals


def walk_test(problem: Problem, terms: list[Candidate]) -> dict:
    """The noise model's random walk, with every supported term in: named when the likelihood needs it
    against independent dwell offsets (a nugget: a deterministic leftover at single dwells), the walk
    continuing through the stands between power-ons as the physics does."""
    fit = problem.fit(terms, with_cv=False)
    problem.set_walk(fit.walk)  # the screening walk of what follows is the final model's own
    lam, delta = problem.estimate_walk(terms, per_power_on=False)
    k = float(np.sqrt(max(fit.walk, 0.0)))
    return {
        "replaced": [],
        "confounded": [],
        "named": bool(fit.walk > 0 and lam > 0 and delta < DELTA_BIC),
        "walk_mv_per_sqrt_h": k,
        "delta_bic": delta,
        "note": "the random walk is part of the noise model: its variance is fitted with every model, and it "
        "never replaces a deterministic finding",
    }


def walk_rivals(problem: Problem, terms: list[Candidate], pool: list[str]) -> Confounded | None:
    """The effects the named walk may stand in for, as a confounded set with the walk first: each is
    strongly supported by the likelihood without a walk (ΔBIC < −10 with the walk held at 0 in both
    models: it explains the wander), and its model, with its own walk, is within ``CONFOUND_MARGIN``
    of the chosen one's BIC. On such a design one realisation of a wander and a deterministic law
    predict the recording about as well; a design that separates them (a temperature or a rate
    visited again late in the campaign, where a walk has moved on) gives the wrong one a worse BIC."""
    final = problem.fit(terms, with_cv=False)
    if final.walk <= 0:
        return None
    ln_n = np.log(problem.n)
    bic0 = final.m2ll_no_walk + problem.n_params(terms) * ln_n
    near = []
    for effect in pool:
        if any(t.effect == effect for t in terms):
            continue
        c = best_candidate(problem, effect, terms)
        if c is None:
            continue
        f = problem.fit(terms + [c], with_cv=False)
        without_walk = f.m2ll_no_walk + problem.n_params(terms + [c]) * ln_n - bic0
        if without_walk < DELTA_BIC and f.bic - final.bic < CONFOUND_MARGIN:
            near.append((f.bic, effect))
    if not near:
        return None
    near.sort()
    return Confounded(["bias_instability"] + [e for _, e in near], [final.bic] + [b for b, _ in near])
