"""The diagnosis matrix on the high-fidelity plant (benchmarks/diagnosis_matrix.py): its cases, its
scoring, and a fast subset of what the diagnosis must get right on physics it did not generate.

The full matrix and its goal (≥ 95 % right, no null with a finding) are the benchmark's output
(benchmarks/README.md); here, only cases the diagnosis gets right today are asserted, so that it
cannot silently regress on them.
"""

from __future__ import annotations

import importlib.util
import sys

import pytest
from conftest import ROOT

from bench.physics.effects import EFFECTS
from bench.physics.plant import PARTS

_spec = importlib.util.spec_from_file_location("diagnosis_matrix", ROOT / "benchmarks" / "diagnosis_matrix.py")
matrix = importlib.util.module_from_spec(_spec)
sys.modules["diagnosis_matrix"] = matrix
_spec.loader.exec_module(matrix)

VOCABULARY = set(EFFECTS) | {"table_periodic", "step_change"}


def test_matrix_covers_what_the_issue_asks():
    cases = matrix.cases()
    names = [c.name for c in cases]
    assert len(set(names)) == len(names)
    singles = {
        (next(iter(c.parts)), c.procedure)
        for c in cases
        if len(c.parts) == 1 and c.rate_hz == 10 and c.sf_mv_per_dps == 24.0
    }
    for part in PARTS:
        assert (part, matrix.PAPER) in singles and (part, matrix.SEPARATING) in singles, part
    assert sum(len(c.parts) == 2 for c in cases) >= 10
    assert sum(not c.parts for c in cases) == 40
    assert len({c.seed for c in cases if not c.parts}) == 40
    assert any(c.rate_hz == 25 and c.parts for c in cases) and any(c.sf_mv_per_dps != 24.0 and c.parts for c in cases)
    truths = set().union(*[c.truth for c in cases])
    assert {"table_periodic", "step_change"} <= truths <= VOCABULARY
    assert set(EFFECTS) <= truths  # every library name is the truth of some case


def test_matrix_recordings_come_from_the_plant_only():
    for case in matrix.cases():
        cfg = case.sim_config()
        assert not cfg["gyro"].get("effects"), case.name
        assert cfg["gyro"]["plant"]["enabled"] is True
        assert set(cfg["gyro"]["plant"]) - {"enabled"} == set(case.parts)


def test_strict_scoring():
    s, t = matrix.score, frozenset
    assert s(t({"warmup_transient"}), {"warmup_transient"}, [])
    assert not s(t({"warmup_transient"}), {"warmup_transient", "rate_high_order"}, [])  # an extra finding
    assert not s(t({"warmup_transient"}), set(), [])
    assert not s(t(), {"time_drift"}, [])  # a null with a finding
    assert s(t(), set(), [])
    # a reported confounded set that contains the truth, nothing named outside it
    assert s(t({"time_drift"}), {"bias_temperature"}, [t({"bias_temperature", "time_drift"})])
    assert not s(t({"time_drift"}), {"bias_temperature", "saturation"}, [t({"bias_temperature", "time_drift"})])
    assert not s(t({"time_drift"}), {"bias_temperature"}, [t({"bias_temperature", "saturation"})])
    assert s(
        t({"warmup_transient", "time_drift"}),
        {"warmup_transient", "bias_temperature"},
        [t({"bias_temperature", "time_drift"})],
    )


def test_readme_section_is_replaced_not_duplicated(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("# Benchmarks\n\nother text\n")
    matrix.write_readme("first", readme)
    matrix.write_readme("second", readme)
    body = readme.read_text()
    assert body.count(matrix.README_START) == 1 and "second" in body and "first" not in body
    assert body.startswith("# Benchmarks\n\nother text\n")


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
        "null 3 / paper-2014-separating",
        "warmup / paper-2014",
        "table_wobble / paper-2014",
        "sense_lag / paper-2014 @25 Hz",
        "sf_asymmetry / paper-2014 / 40 mV/(°/s)",
        "sense_lag / paper-2014",
        "mount_slip / paper-2014",
        "hysteresis / paper-2014",
        "flicker / paper-2014",
        "warmup + aging / paper-2014",
        pytest.param(
            "hysteresis / paper-2014-separating",
            marks=pytest.mark.xfail(
                strict=True,
                reason="a random walk is named beside the hysteresis since every fit maximises its own walk: "
                "the step-size form leaves a leftover that persists between dwells and the walk through the "
                "stands takes it (a regression of the joint walk; issue 19, open)",
            ),
        ),
        "random_walk / paper-2014",
        "output_stage / paper-2014-separating",
        "mount_slip sf / paper-2014",
        pytest.param(
            "output_stage + pickoff_gap / paper-2014",
            marks=pytest.mark.xfail(
                strict=True,
                reason="the knee form's cubic is only the leading term of the plant's tanh "
                "compression; the next (+d⁵) is an expansion like the gap's Ω⁵, so rate_high_order "
                "is supported (ΔBIC −231) but improves the held-out prediction by 1 % (issue 19, open)",
            ),
        ),
    ],
)
def test_diagnosis_is_right_on_plant_cases(name):
    """What the diagnosis gets right today on the plant; the matrix holds the rest of the goal."""
    case = next(c for c in matrix.cases() if c.name == name)
    row = matrix.run_case(case)
    assert row["r2"] > matrix.R2_FLOOR  # the concealed physics is invisible in the fit's R²
    assert row["right"], row
