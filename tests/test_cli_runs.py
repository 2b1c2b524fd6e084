"""Run names on the command line: a bare name is looked up in the runs directory; ambiguity is refused."""

from __future__ import annotations

import pytest

from bench.cli.common import resolve_run
from bench.errors import InputError
from tests.test_bad_inputs import _cli

TINY = ("procedure: tiny\ntemperatures_c: [25]\nsoak: {duration: 1 min}\n"
        "sweep: {rates_dps: [0, 10], settle: 1 s, dwell: 2 s}\n")


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    """A runs directory with one finished tiny dry run named 'alpha-tiny'."""
    from bench.cli import main

    root = tmp_path_factory.mktemp("runs-root")
    proc = root / "tiny.yaml"
    proc.write_text(TINY)
    runs = root / "runs"
    assert main(["run", str(proc), "--sim", "--runs", str(runs), "--name", "alpha-tiny", "--quiet"]) == 0
    return runs


def test_a_bare_name_resolves_by_full_name_start_or_procedure_end(tmp_path):
    runs = tmp_path / "runs"
    for name in ("20261214T063000Z-paper-2014", "20261214T070000Z-smoke", "demo-paper-2014-adaptive"):
        (runs / name).mkdir(parents=True)
    assert resolve_run("20261214T070000Z-smoke", runs) == str(runs / "20261214T070000Z-smoke")
    assert resolve_run("20261214T0630", runs) == str(runs / "20261214T063000Z-paper-2014")
    assert resolve_run("smoke", runs) == str(runs / "20261214T070000Z-smoke")
    assert resolve_run("paper-2014", runs) == str(runs / "20261214T063000Z-paper-2014")  # not '-adaptive'
    assert resolve_run(str(tmp_path / "elsewhere"), runs) == str(tmp_path / "elsewhere")  # a path stays a path


def test_an_ambiguous_bare_name_is_refused_naming_the_candidates(tmp_path):
    runs = tmp_path / "runs"
    for name in ("20261214T063000Z-smoke", "20261214T070000Z-smoke"):
        (runs / name).mkdir(parents=True)
    with pytest.raises(InputError) as exc:
        resolve_run("smoke", runs)
    text = str(exc.value)
    assert "ambiguous run name" in text and "20261214T063000Z-smoke" in text and "20261214T070000Z-smoke" in text


def test_a_missing_name_says_what_was_tried_and_the_closest_run(tmp_path):
    runs = tmp_path / "runs"
    (runs / "demo-paper-2014").mkdir(parents=True)
    with pytest.raises(InputError) as exc:
        resolve_run("demo-paper-2041", runs)
    text = str(exc.value)
    assert f"{runs}/demo-paper-2041" in text and "did you mean 'demo-paper-2014'?" in text


def test_status_of_a_bare_name_reads_the_run_in_runs(tiny_runs, capsys):
    rc, out = _cli(["status", "alpha", "--runs", str(tiny_runs), "--json"], capsys)
    assert rc == 0, out
    assert '"status": "completed"' in out and "alpha-tiny" in out


def test_fit_and_status_of_an_unknown_name_exit_2_naming_what_was_tried(tiny_runs, capsys):
    for command in ("status", "fit", "export"):
        extra = ["--csv", str(tiny_runs.parent / "x.csv")] if command == "export" else []
        rc, err = _cli([command, "beta", "--runs", str(tiny_runs), *extra], capsys)
        assert rc == 2, err
        assert "no such run or file" in err and f"{tiny_runs}/beta" in err, err
    assert not (tiny_runs.parent / "x.csv").exists()
