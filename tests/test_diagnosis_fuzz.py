"""The randomised diagnosis proof (benchmarks/diagnosis_fuzz.py): its draws, a fixed set of its seeds,
and the example of docs/effects.md on both paper procedures.

The seeded cases and the docs' example are real assertions of what the diagnosis must get right;
the full fuzz (300 cases) and its goals are the benchmark's output (benchmarks/README.md).
"""

from __future__ import annotations

import importlib.util
import sys
from collections import Counter

import numpy as np
import pytest
from conftest import ROOT

if "diagnosis_fuzz" in sys.modules:
    fuzz = sys.modules["diagnosis_fuzz"]
else:
    _spec = importlib.util.spec_from_file_location("diagnosis_fuzz", ROOT / "benchmarks" / "diagnosis_fuzz.py")
    fuzz = importlib.util.module_from_spec(_spec)
    sys.modules["diagnosis_fuzz"] = fuzz
    _spec.loader.exec_module(fuzz)
matrix = fuzz.matrix

# a null, 1- and 2-effect cases on the paper procedure, 1- and 2-effect cases on the separating one,
# and a 1-effect case on the short one (layout: i % 4 effects, procedure (i // 4) % 3)
# Known failures of the diagnosis, kept visible (strict: a fix makes them fail until they are moved back):
KNOWN_WRONG = {}
FUZZ_SEEDS = [
    pytest.param(
        fuzz.SEED0 + i,
        marks=[pytest.mark.xfail(strict=True, reason=KNOWN_WRONG[fuzz.SEED0 + i])]
        if fuzz.SEED0 + i in KNOWN_WRONG
        else [],
    )
    for i in (0, 1, 2, 5, 6, 9)
]
DOCS_EXAMPLE = {
    "gyro": {
        "effects": {"warmup_transient": {"amplitude_mv": 3.0, "tau_s": 240}, "bias_temperature": {"b1_mv_per_c": 0.02}}
    }
}


def test_fuzz_seeds_are_its_own_and_cover_every_cell():
    todo = fuzz.seeds(fuzz.DEFAULT_N)
    fuzz.check_seeds(todo)  # asserts they are disjoint from the matrix's cases()
    assert min(todo) >= fuzz.SEED0 > 10_000
    lays = [fuzz.layout(s) for s in todo]
    assert lays == [fuzz.layout(s) for s in todo]  # the same seed, the same case
    per_cell = Counter((lay.n_effects, lay.procedure) for lay in lays)
    assert set(per_cell) == {(n, p) for n in range(4) for p in fuzz.PROCEDURES}
    assert min(per_cell.values()) >= 20
    assert {lay.rate_hz for lay in lays} == {10, 25} and {lay.sf for lay in lays} == {8.0, 24.0, 40.0}
    kinds = Counter()
    for s in todo:
        lay = fuzz.layout(s)
        chosen = fuzz.choose_sources(np.random.default_rng([s, 19, 1]), lay.n_effects)
        assert len(chosen) == lay.n_effects
        truths = [t for c in chosen for t in c.truth]
        assert len(truths) == len(set(truths)), (s, [c.key for c in chosen])  # never two with the same truth
        kinds.update(c.kind for c in chosen)
    assert kinds["plant"] > 100 and kinds["library"] > 100


def test_every_source_draws_valid_sim_configs():
    from bench.config.simconfig import validate_sim_dict

    assert {s.name for s in fuzz.SOURCES.values() if s.kind == "plant"} == set(fuzz.PARTS)
    for proc, fs, sf in ((fuzz.PAPER, 48.0, 8.0), (fuzz.SEPARATING, 60.0, 40.0), (fuzz.SHORT, 48.0, 24.0)):
        design = fuzz.Design(proc, 10, sf, fs * sf, 40.0)
        for key, src in fuzz.SOURCES.items():
            assert 0 < src.lo < src.hi <= src.cap, key
            assert (
                fuzz.fuzz_case(
                    fuzz.Layout(fuzz.SEED0, 1, proc, 10, sf),
                    design,
                    [fuzz.Drawn(src, src.shape(np.random.default_rng(0), design), src.lo)],
                ).truth
                == src.truth
            )
        rng = np.random.default_rng(len(proc))
        for end in ("lo", "hi"):  # every source at once (plant parts and library effects are separate sections)
            drawn = [fuzz.Drawn(src, src.shape(rng, design), getattr(src, end)) for src in fuzz.SOURCES.values()]
            validate_sim_dict(
                fuzz.fuzz_case(fuzz.Layout(fuzz.SEED0, 3, proc, 10, sf), design, drawn).sim_config(), f"{proc} {end}"
            )


@pytest.mark.slow
@pytest.mark.parametrize("seed", FUZZ_SEEDS)
def test_fuzz_seed_is_diagnosed_right(seed):
    row = fuzz.run_seed(seed)
    assert not row.get("error"), row["error"]
    assert row["r2"] > matrix.R2_FLOOR
    assert all(e["alone_rms_mv"] >= e["floor_mv"] >= row["floor_mv"] for e in row["effects"])
    assert row["right"], (
        f"seed {seed} ({row['procedure']}, {row['rate_hz']} Hz, {row['sf_mv_per_dps']:g} mV/(°/s)): "
        f"truth {row['truth']}, named {row['named']}, confounded {row['confounded']}"
    )


def _docs_example(procedure: str) -> dict:
    from bench.config.simconfig import validate_sim_dict
    from bench.diagnosis.diagnose import diagnose_recording
    from bench.sim.synth import synthesize

    rec = synthesize(matrix.plan_for(procedure, 10), validate_sim_dict(DOCS_EXAMPLE, "docs example"))
    return diagnose_recording(rec)["json"]


@pytest.mark.slow
def test_docs_example_on_the_separating_procedure_is_named_and_measured():
    res = _docs_example(matrix.SEPARATING)
    found = {f["effect"]: f for f in res["findings"]}
    assert set(found) == {"warmup_transient", "bias_temperature"}, (list(found), res.get("confounded"))
    amp = found["warmup_transient"]["params"]["amplitude_mv"]["value"]
    b1 = found["bias_temperature"]["params"]["b1_mv_per_c"]["value"]
    assert amp == pytest.approx(3.0, rel=0.10)
    assert b1 == pytest.approx(0.02, rel=0.10)


@pytest.mark.slow
def test_docs_example_on_the_paper_procedure_is_named_or_confounded():
    # the paper's order cannot separate bias_temperature from time_drift: a confounded set holding it is right
    res = _docs_example(matrix.PAPER)
    named = {f["effect"] for f in res["findings"]}
    conf = matrix.confounded_sets(res)
    assert matrix.score(frozenset(DOCS_EXAMPLE["gyro"]["effects"]), named, conf), (sorted(named), conf)
