"""Command-line options and run names: what a run refuses before it starts, and names that cannot collide."""

from __future__ import annotations

import pytest

from tests.conftest import ROOT
from tests.test_bad_inputs import call_cli

SMOKE = ROOT / "procedures" / "smoke.yaml"
BENCH = ROOT / "tests" / "bad_inputs" / "bench_unknown_key.yaml"  # never read: the option is refused first


@pytest.mark.parametrize(
    "option",
    [
        ["--fault", "lossy-daq"],
        ["--seed", "5"],
        ["--sim-config", "x.yaml"],
        ["--fault-rate", "50"],
        ["--sim-bench", "x.yaml"],
    ],
)
def test_a_sim_only_option_on_a_hardware_run_is_refused_before_anything_is_written(option, tmp_path, capsys):
    runs = tmp_path / "runs"
    rc, err = call_cli(["run", str(SMOKE), "--bench", str(BENCH), "--runs", str(runs), *option], capsys)
    assert rc == 2, err
    assert f"option {option[0]} is only for dry runs (--sim)" in err, err
    assert not runs.exists()


def test_a_default_run_name_taken_meanwhile_moves_to_the_next_suffix(tmp_path):
    from bench.cli.run import lock_new_run

    taken = tmp_path / "20260101T000000Z-smoke"
    taken.mkdir()
    (taken / "keep").write_text("another run's file")
    lock, run_dir = lock_new_run(taken, default_name=True)
    try:
        assert run_dir.name == "20260101T000000Z-smoke-2" and run_dir.is_dir()
        assert (taken / "keep").read_text() == "another run's file"
    finally:
        lock.release()


def test_a_given_run_name_taken_meanwhile_is_refused_without_mentioning_a_replace_nobody_asked_for(tmp_path):
    from bench.cli.run import lock_new_run
    from bench.core.errors import InputError

    taken = tmp_path / "mine"
    taken.mkdir()
    with pytest.raises(InputError) as exc:
        lock_new_run(taken, default_name=False)
    assert "run directory exists" in str(exc.value)


@pytest.mark.slow
def test_two_dry_runs_with_the_default_name_in_one_second_both_complete(tmp_path, capsys, monkeypatch):
    import bench.cli.run as cli

    monkeypatch.setattr(cli, "_default_run_name", lambda runs, procedure: "same-second")
    proc = tmp_path / "tiny.yaml"
    proc.write_text(
        "procedure: tiny\ntemperatures_c: [25]\nsoak: {duration: 1 min}\n"
        "sweep: {rates_dps: [0], settle: 1 s, dwell: 2 s}\n"
    )
    runs = tmp_path / "runs"
    for _ in range(2):
        rc, err = call_cli(["run", str(proc), "--sim", "--runs", str(runs), "--quiet"], capsys)
        assert rc == 0, err
        assert "--replace" not in err
    assert sorted(p.name for p in runs.iterdir()) == ["same-second", "same-second-2"]


TINY = (
    "procedure: tiny\ntemperatures_c: [25]\nsoak: {duration: 1 min}\nsweep: {rates_dps: [0], settle: 1 s, dwell: 2 s}\n"
)


def _signal_during(monkeypatch, module, name, signum=None):
    """Deliver a signal to this process from inside ``module.name`` (a step of `bench run`), then go on."""
    import os
    import signal

    original = getattr(module, name)

    def wrapped(*a, **k):
        os.kill(os.getpid(), signum or signal.SIGINT)
        return original(*a, **k)

    monkeypatch.setattr(module, name, wrapped)


@pytest.mark.parametrize("where", ["procedure", "store"])
def test_a_signal_while_a_run_is_set_up_is_a_clean_stop_with_the_exit_code_of_its_status(
    where, tmp_path, capsys, monkeypatch
):
    import signal

    import bench.config.procedure
    from bench.data.store import RunStore

    if where == "procedure":
        _signal_during(monkeypatch, bench.config.procedure, "load_procedure", signal.SIGTERM)
    else:
        _signal_during(monkeypatch, RunStore, "set_meta")
    proc = tmp_path / "tiny.yaml"
    proc.write_text(TINY)
    runs = tmp_path / "runs"
    rc, err = call_cli(["run", str(proc), "--sim", "--runs", str(runs), "--name", "r", "--quiet"], capsys)
    assert "Traceback" not in err and "the run did not start" in err, err
    if where == "procedure":
        assert rc == 128 + signal.SIGTERM and not runs.exists()
    else:
        assert rc == 128 + signal.SIGINT
        store = RunStore.open(runs / "r", readonly=True)
        try:
            assert store.meta("status") == "not_started" and "SIGINT" in store.meta("status_message")
        finally:
            store.close()


def test_a_signal_after_the_run_completed_does_not_change_its_exit_code(tmp_path, capsys, monkeypatch):
    import os
    import signal

    from bench.control.engine import Engine
    from bench.data.store import RunStore

    original = Engine.run

    def run_then_signal(self):
        status = original(self)
        os.kill(os.getpid(), signal.SIGINT)
        return status

    monkeypatch.setattr(Engine, "run", run_then_signal)
    proc = tmp_path / "tiny.yaml"
    proc.write_text(TINY)
    rc, err = call_cli(["run", str(proc), "--sim", "--runs", str(tmp_path / "runs"), "--name", "r", "--quiet"], capsys)
    store = RunStore.open(tmp_path / "runs" / "r", readonly=True)
    try:
        assert store.meta("status") == "completed"
    finally:
        store.close()
    assert rc == 0 and "Traceback" not in err, err


def test_fit_into_a_closed_pipe_still_writes_its_outputs_and_exits_0(tmp_path, capsys, monkeypatch):
    import sys

    import bench.cli as cli
    from bench.cli.common import PipeSafeStdout

    class ClosedPipe:
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            raise BrokenPipeError(32, "Broken pipe")

        def isatty(self):
            return False

    table = tmp_path / "r.csv"
    table.write_text(
        "temperature_c,rate_dps,scale_factor\n"
        + "".join(
            f"{t},{r},{24 + 0.01 * t - 1e-4 * r + 1e-6 * r * r}\n"
            for t in (-20, 0, 25, 50)
            for r in (-48, -24, -6, 6, 24, 48)
        )
    )
    monkeypatch.setattr(sys, "stdout", ClosedPipe())
    monkeypatch.setattr(PipeSafeStdout, "gone", False)
    rc = cli.main(["fit", str(table), "--json", str(tmp_path / "f.json"), "--header", str(tmp_path / "sf.h")])
    assert rc == 0
    assert (tmp_path / "f.json").stat().st_size > 0 and (tmp_path / "sf.h").stat().st_size > 0


@pytest.mark.parametrize(
    "argv, option",
    [
        (["run", str(SMOKE), "--sim", "--runs", "{runs}", "--name", ""], "--name"),
        (["lot", "add", "{db}", "{runs}", "--lot", ""], "--lot"),
        (["lot", "report", "{db}", "-o", "{runs}", "--reference", " "], "--reference"),
        (["fit", str(SMOKE), "--json", ""], "--json"),
    ],
)
def test_an_option_given_an_empty_value_is_refused_not_taken_as_left_out(argv, option, tmp_path, capsys):
    runs, db = tmp_path / "runs", tmp_path / "lot.duckdb"
    with pytest.raises(SystemExit) as exc:
        call_cli([a.format(runs=runs, db=db) for a in argv], capsys)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and f"argument {option}: found an empty value" in err and "allowed:" in err, err
    assert not runs.exists() and not db.exists()
