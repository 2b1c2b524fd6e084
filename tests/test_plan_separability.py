"""`bench plan --separability`: experiment design from the diagnosis' own model (docs/effects.md,
"Experiment design"): the docs table is the command's output, the paper's order confounds bias
against temperature with drift, the separating procedure separates every pair of the confounding
table, and the detection amplitude agrees with the diagnosis."""

from __future__ import annotations

import json

import pytest

from tests.conftest import ROOT
from tests.test_bad_inputs import call_cli

PAPER = ROOT / "procedures" / "paper-2014.yaml"
SEPARATING = ROOT / "procedures" / "paper-2014-separating.yaml"


@pytest.mark.parametrize(
    "args, option",
    [
        (["--noise-mv", "3"], "--noise-mv"),
        (["--separability", "--noise-mv", "-1"], "--noise-mv"),
        (["--separability", "--noise-mv", "x"], "--noise-mv"),
    ],
)
def test_bad_options_exit_2_naming_the_option(args, option, capsys):
    try:
        rc, err = call_cli(["plan", str(PAPER), *args], capsys)
    except SystemExit as exc:  # argparse refuses a value outside the option's range
        rc, err = exc.code, capsys.readouterr().err
    assert rc == 2, err
    assert option in err, err


@pytest.fixture(scope="module")
def results():
    from bench.diagnosis.separability import DOC_PROCEDURES, separability_for

    return [separability_for(str(ROOT / p)) for p in DOC_PROCEDURES]


@pytest.mark.slow
def test_the_docs_table_is_the_commands_output(results):
    from bench.diagnosis.separability import docs_block, render_docs

    assert [r["procedure"] for r in results] == ["paper-2014", "paper-2014-separating"]
    assert docs_block(ROOT / "docs" / "effects.md") == render_docs(results), (
        "docs/effects.md is stale: python -m bench.diagnosis.separability --write-docs"
    )


@pytest.mark.slow
def test_the_paper_order_confounds_bias_temperature_with_drift_and_the_separating_one_separates_the_table(results):
    from bench.diagnosis.separability import TABLE_PAIRS, pair

    paper, separating = results
    assert not pair(paper, "bias_temperature", "time_drift")["separated"]
    assert not pair(paper, "thermal_lag", "warmup_transient")["separated"]
    for a, b in TABLE_PAIRS:
        p = pair(separating, a, b)
        assert p["separated"], (a, b, p)
        assert p["confounding_table"]


@pytest.mark.slow
def test_the_command_prints_the_table_and_json(capsys):
    from bench.cli import main

    assert main(["plan", str(SEPARATING), "--separability", "--json", "--noise-mv", "4"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["noise_mv"] == 4.0 and len(out["pairs"]) == len(out["effects"]) * (len(out["effects"]) - 1) // 2


# -- the detection amplitude against the diagnosis ------------------------------------------------------


def _diagnosed_with(factor: float) -> tuple[set[str], float]:
    from bench.config.procedure import load_procedure
    from bench.config.simconfig import validate_sim_dict
    from bench.diagnosis.diagnose import diagnose_recording
    from bench.diagnosis.separability import separability_for
    from bench.sim.synth import synthesize

    r = separability_for(str(SEPARATING))
    a = next(e for e in r["effects"] if e["effect"] == "bias_temperature")["detection_amplitude"]
    cfg = validate_sim_dict({"seed": 7, "gyro": {"effects": {"bias_temperature": {"b1_mv_per_c": factor * a}}}}, "t")
    res = diagnose_recording(synthesize(load_procedure(SEPARATING), cfg))["json"]
    named = {f["effect"] for f in res["findings"]} | {b["effect"] for b in res["below_materiality"]}
    return named, a


@pytest.mark.slow
def test_an_effect_at_three_times_its_detection_amplitude_is_detected():
    named, a = _diagnosed_with(3.0)
    assert "bias_temperature" in named, (a, named)


@pytest.mark.slow
def test_an_effect_at_a_third_of_its_detection_amplitude_is_not():
    named, a = _diagnosed_with(0.3)
    assert "bias_temperature" not in named, (a, named)
