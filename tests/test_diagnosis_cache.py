"""The diagnosis' caches give exactly what computing afresh gives.

The model selection scores thousands of candidate columns; whitened columns (``Problem.whitened``)
and the baseline output a compression acts on (``bench.physics.effects.saturation._baseline_excess``, through the
block context's cache) are remembered between scores. A stale or wrong entry would silently change
every likelihood after it, so each is checked against the uncached computation, also after the walk
or the baseline changes: bit for bit where the same products are formed, and to the rounding of the
matrix products where a column was whitened in a batch with others.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from bench.config.procedure import load_procedure
from bench.config.simconfig import sim_config_from_dict
from bench.diagnosis import problem as problem_mod
from bench.diagnosis.data import prepare
from bench.diagnosis.noise import NoiseModel
from bench.diagnosis.problem import Problem, gyro_from_baseline
from bench.diagnosis.search import best_candidate, effect_block_cols
from bench.physics.effects import EFFECTS
from bench.sim.synth import synthesize

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # a short campaign synthesized and diagnosed: seconds, not the fast tier


@cache
def _data():
    plan = load_procedure(ROOT / "procedures" / "paper-2014-short.yaml")
    rec = synthesize(
        plan,
        sim_config_from_dict(
            {"seed": 11, "gyro": {"effects": {"warmup_transient": {"amplitude_mv": 3.0, "tau_s": 240}}}}
        ),
    )
    return prepare(rec)


def _problem(correlated: bool) -> Problem:
    data = _data()
    noise = (
        NoiseModel(data.white_sigma_mv, bi_sigma_mv=0.3 * data.white_sigma_mv, bi_tau_s=30.0, dt_s=1.0 / data.rate_hz)
        if correlated
        else None
    )
    p = Problem.build(data, noise)
    p.gyro = gyro_from_baseline(p.fit([], with_cv=False).coef, data.white_sigma_mv)
    return p


def _columns(p: Problem) -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    ctx = p.data.block_ctx()
    return [ctx.block_exp(240.0), ctx.block_exp(3000.0), ctx.t_s / 3600.0, rng.normal(size=p.n)]


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal up to the rounding of the matrix products (a batch of columns is whitened together)."""
    return bool(np.max(np.abs(a - b)) <= 1e-12 * np.max(np.abs(b)))


@pytest.mark.parametrize("correlated", [False, True])
def test_whitened_columns_equal_whitening_afresh_at_every_walk(correlated):
    p = _problem(correlated)
    cols = _columns(p)
    for lam in (0.0, 0.05, 0.5):
        p.set_walk(lam)
        first = p.whitened(cols)  # computed, as one batch
        again = p.whitened(cols[::-1])[::-1]  # remembered (in another order)
        batch = p.whiten(np.column_stack(cols))
        for j, (c, a, b) in enumerate(zip(cols, first, again, strict=True)):
            assert np.array_equal(a, batch[:, j]) and np.array_equal(b, a)
            assert _close(a, p.whiten(c[:, None])[:, 0])
    assert not np.array_equal(p.whitened(cols[:1])[0], _problem(correlated).whiten(cols[0][:, None])[:, 0]), (
        "the walk changes the whitening (else this test could not see a stale entry)"
    )


def test_a_full_whitened_cache_starts_again_and_stays_exact(monkeypatch):
    p = _problem(False)
    p.set_walk(0.05)
    cols = _columns(p)
    monkeypatch.setattr(problem_mod, "WHITENED_CACHE", 3)
    p.whitened(cols[:2])
    out = p.whitened(cols)  # overflows: refilled with these four
    batch = p.whiten(np.column_stack(cols))
    assert all(np.array_equal(o, batch[:, j]) for j, o in enumerate(out))
    assert all(np.array_equal(o, batch[:, j]) for j, o in enumerate(p.whitened(cols)))


def test_scores_with_a_warm_cache_equal_scores_with_a_cold_one():
    p = _problem(True)
    p.set_walk(0.05)
    proj = p.projector([])
    cands = [best_candidate(p, e, [], proj) for e in ("warmup_transient", "time_drift", "bias_temperature")]
    cands = [c for c in cands if c is not None]
    assert cands
    warm = [p.score(proj, c) for c in cands]  # their columns were whitened in the grid's batches
    p.set_walk(p.walk)  # empties the cache
    cold = [p.score(proj, c) for c in cands]
    assert np.allclose(warm, cold, rtol=1e-12, atol=0.0)


def test_saturation_columns_follow_the_baseline_they_compress():
    p = _problem(False)
    form = EFFECTS["saturation"].forms[0]
    ctx = p.data.block_ctx()
    shape = {**form.fixed, **form.grid(ctx)[0]}

    def cols(cold: bool) -> dict[str, np.ndarray]:
        p.cache.clear()  # the search's own cache of columns by shape
        if cold:
            ctx.cache.clear()  # the block context's: the baseline output among them
        return effect_block_cols(p, "saturation", shape)

    first = cols(cold=True)
    warm = cols(cold=False)
    assert first and first.keys() == warm.keys() and all(np.array_equal(first[k], warm[k]) for k in first)
    g = p.gyro
    p.gyro = gyro_from_baseline(np.concatenate([np.asarray(g.d).ravel() * 1.001, [g.v0_mv]]), g.noise_mv)
    moved = cols(cold=False)  # a new baseline: its own output, not the one remembered for the old
    assert all(np.array_equal(moved[k], v) for k, v in cols(cold=True).items())
    assert any(not np.array_equal(moved[k], first[k]) for k in first)
