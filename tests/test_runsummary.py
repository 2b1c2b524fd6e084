"""One run at a glance from its store (bench/control/runsummary.py): status, progress, what ended it, DUT power."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.cli import main
from bench.config.procedure import DutPower, load_procedure
from bench.control.runsummary import list_runs, read_run, summarize
from bench.data.store import RunStore

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "procedures" / "smoke.yaml"


def _run(runs: Path, name: str, *extra: str) -> int:
    return main(["run", str(SMOKE), "--sim", "--runs", str(runs), "--name", name, "--quiet", *extra])


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """A completed smoke run, one aborted by the stuck-sensor interlock, and a damaged store."""
    runs = tmp_path_factory.mktemp("runs")
    assert _run(runs, "done") == 0
    cfg = runs.parent / "stuck.yaml"
    cfg.write_text("faults:\n  events: [{at: 8 min, kind: stuck_temp_sensor}]\n")
    assert _run(runs, "stuck", "--sim-config", str(cfg)) == 4
    (runs / "broken").mkdir()
    (runs / "broken" / "run.sqlite").write_bytes(b"not a database at all, but long enough to look like one")
    (runs / "notes").mkdir()  # a folder without a store is no run
    return runs


@pytest.mark.slow
def test_a_completed_run_is_whole_with_no_eta_and_nothing_that_ended_it(runs):
    s = summarize(runs / "done")
    plan = load_procedure(SMOKE)
    assert (s.status, s.procedure, s.mode) == ("completed", plan.name, "sim")
    assert (s.steps_done, s.steps_total, s.dwells_done, s.dwells_total) == (
        len(plan.steps),
        len(plan.steps),
        len(plan.dwells),
        len(plan.dwells),
    )
    assert s.progress == 1.0 and s.eta_bench_s is None and s.finish_wall is None and s.ended_by is None
    assert s.ended_wall is not None and s.started_wall <= s.ended_wall


def test_an_aborted_run_names_the_interlock_that_ended_it_and_its_progress(runs):
    s = summarize(runs / "stuck")
    store = RunStore.open(runs / "stuck", readonly=True)
    try:
        trips = store.events("interlock")
        done = len(store.steps_done())
    finally:
        store.close()
    assert s.status == "aborted" and s.interlock_trips == len(trips) == 1
    assert s.ended_by == f"interlock: {trips[0]['message']}" and "stuck" in s.ended_by
    assert 0 < s.progress < 1 and s.steps_done == done and s.eta_bench_s is None


def test_the_list_holds_every_store_newest_first_and_a_damaged_one_with_its_error(runs):
    listed = list_runs(runs)
    assert sorted(s.name for s in listed) == ["broken", "done", "stuck"]  # "notes" holds no store
    broken = next(s for s in listed if s.name == "broken")
    assert broken.status == "unreadable" and "not an SQLite database" in broken.error
    good = [s for s in listed if s.error is None]
    assert [s.name for s in good] == ["stuck", "done"]  # started later first


def test_dut_power_intervals_follow_the_procedures_power_steps(runs):
    view = read_run(runs / "done")
    plan = load_procedure(SMOKE)
    ons = [
        e["t_bench"]
        for e in view.events
        if e["kind"] == "dut_power" and isinstance(plan.steps[e["step"]], DutPower) and plan.steps[e["step"]].on
    ]
    assert [a for a, _ in view.dut_power] == ons and len(ons) == sum(
        isinstance(s, DutPower) and s.on for s in plan.steps
    )
    assert all(b is not None and b > a for a, b in view.dut_power)  # all switched off by the end
    # every dwell (the DUT measured) lies inside a powered interval
    for d in view.dwells:
        assert any(a <= d.t_dwell_start and d.t_end <= b for a, b in view.dut_power), d.step
