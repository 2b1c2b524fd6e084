"""The live terminal display of `bench run` (bench/cli/display.py), rendered by rich's recording console.

No real time: the panel is rendered from Progress values, its wall clock is the test's.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import pytest
from rich.console import Console

from bench.cli.display import TREND_POINTS, TREND_WIDTH, RichDisplay
from bench.control.engine import Progress

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "procedures" / "smoke.yaml"
NOW = datetime(2026, 12, 14, 6, 0, 0, tzinfo=timezone.utc).timestamp()
DIM = "\x1b[2m"


@pytest.fixture
def utc(monkeypatch):
    monkeypatch.setenv("TZ", "UTC")
    time.tzset()
    yield
    monkeypatch.undo()
    time.tzset()


def _display() -> RichDisplay:
    return RichDisplay(
        "bench run: smoke",
        virtual=True,
        console=Console(record=True, width=120, color_system="standard"),
        wall_clock=lambda: NOW,
    )


def _text(d: RichDisplay, p: Progress, styles: bool = False) -> str:
    d.console.print(d.render(p))
    return d.console.export_text(styles=styles)


RUNNING = Progress(
    step=5,
    steps=23,
    step_text="dwell +10 °/s at 25 °C",
    t_bench=900.0,
    eta_bench_s=75_400.0,
    elapsed_wall_s=9.0,
    eta_wall_s=754.0,
    chamber_pv_c=24.9,
    chamber_sp_c=25.0,
    table_rate_dps=10.0,
    dut_temp_c=26.31,
    dut_powered=True,
    dwells_done=2,
    dwells_total=10,
    state="running",
)


def test_a_paced_run_shows_when_it_ends_on_the_wall_clock(utc):
    text = _text(_display(), RUNNING)
    assert "≈ 06:12:34" in text and "in 0:12:34 wall time" in text  # NOW + 754 s
    assert "ETA 20:56:40 bench time" in text


def test_an_end_days_away_carries_its_date(utc):
    text = _text(_display(), replace(RUNNING, eta_wall_s=2 * 86400 + 60.0))
    assert "≈ Wed 16 Dec 06:01" in text


@pytest.mark.parametrize("state,pct", [("completed", "100.0 %"), ("aborted", " 21.7 %")])
def test_no_eta_is_left_once_the_run_has_ended(state, pct):
    """The last update of a run keeps the last step's left-over estimate: it must not show as an ETA."""
    text = _text(_display(), replace(RUNNING, state=state, eta_bench_s=20.0, eta_wall_s=0.2))
    assert pct in text and "ETA" not in text and "≈" not in text and "ends" not in text and "(ended)" in text


def test_the_dut_temperature_is_greyed_out_while_the_dut_is_unpowered():
    on = _text(_display(), RUNNING, styles=True)
    row = next(line for line in on.splitlines() if "DUT temperature" in line)
    assert "26.31 °C" in row and "unpowered" not in row and DIM not in row
    off = _text(_display(), replace(RUNNING, dut_powered=False), styles=True)
    row = next(line for line in off.splitlines() if "DUT temperature" in line)
    assert f"{DIM}26.31 °C  (DUT unpowered: last reading)" in row
    d = _display()  # switched on again: the value held from before is no reading until the first samples
    d.observe(replace(RUNNING, dut_powered=False))
    d.observe(RUNNING)
    assert "first samples to come" in next(line for line in _text(d, RUNNING).splitlines() if "DUT temperature" in line)
    d.observe(replace(RUNNING, dut_temp_c=26.40))
    row = next(line for line in _text(d, replace(RUNNING, dut_temp_c=26.40)).splitlines() if "DUT temperature" in line)
    assert "26.40 °C" in row and "first samples" not in row and "unpowered" not in row
    ended = _text(_display(), replace(RUNNING, state="completed"), styles=True)  # the safe state switched it off
    assert "unpowered" in next(line for line in ended.splitlines() if "DUT temperature" in line)


def _trend_rows(text: str) -> tuple[str, str]:
    rows = {}
    for line in text.splitlines():
        for key in ("trend chamber", "trend DUT"):
            if key in line:
                rows[key] = line.split("│")[2][1 : 1 + TREND_WIDTH]
    return rows["trend chamber"], rows["trend DUT"]


def test_the_trend_spans_the_whole_run_and_blanks_the_dut_while_unpowered():
    d = _display()
    hours = 40
    for i in range(hours * 120 + 1):  # a 40-hour run, one update per 30 s: far more than the trend keeps
        t = 30.0 * i
        chamber = -20.0 + 70.0 * t / (hours * 3600)
        d.observe(
            replace(
                RUNNING, t_bench=t, chamber_pv_c=chamber, dut_temp_c=chamber - 0.5, dut_powered=t >= hours * 3600 / 2
            )
        )
    assert len(d.trend.points) <= TREND_POINTS and d.trend.points[0][0] == 0.0
    assert d.trend.span_s() >= 0.99 * hours * 3600
    chamber, dut = _trend_rows(_text(d, RUNNING))
    assert chamber[0] == "▁" and chamber[-1] == "█" and list(chamber) == sorted(chamber)  # rising all along
    assert dut[: TREND_WIDTH // 2 - 1].strip() == "" and dut[TREND_WIDTH // 2 + 1 :].strip() != ""
    assert "-20.0…50.0 °C over 40:00:00" in _text(d, RUNNING)


def test_the_final_panel_names_the_event_that_ended_the_run(tmp_path):
    with _display() as d:
        d.finish(
            None,
            "aborted",
            "DUT 1 temperature sensor stuck",
            tmp_path / "r",
            None,
            "interlock: DUT 1 temperature sensor stuck at 26.30 °C (255 identical readings)",
        )
    text = d.console.export_text()
    assert "ended by" in text and "interlock: DUT 1 temperature sensor stuck at 26.30" in text
    with _display() as d:
        d.finish(None, "completed", "", tmp_path / "r", None, None)
    assert "ended" in d.console.export_text() and "ended by" not in d.console.export_text()


def test_bench_run_reports_the_interlock_that_aborted_it(tmp_path, capsys):
    from bench.cli import main

    cfg = tmp_path / "stuck.yaml"
    cfg.write_text("faults:\n  events: [{at: 8 min, kind: stuck_temp_sensor}]\n")
    code = main(
        ["run", str(SMOKE), "--sim", "--sim-config", str(cfg), "--runs", str(tmp_path), "--name", "s", "--json"]
    )
    assert code == 4
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    end = next(x for x in lines if x["type"] == "safe_state")
    assert end["status"] == "aborted" and end["ended_by"].startswith("interlock: DUT 1 temperature sensor stuck")


@pytest.mark.slow
def test_the_engine_says_whether_the_dut_is_powered_as_the_events_do(tmp_path):
    """The flag the panel greys out by agrees with the power intervals read back from the store's events."""
    from bench.config.procedure import load_procedure
    from bench.control.runsummary import dut_power_intervals
    from tests.test_engine import run_smoke

    seen: list[tuple[float, bool, str]] = []

    def record(engine, sim):
        engine.on_progress = lambda p: seen.append((p.t_bench, p.dut_powered, str(p.state)))

    status, store, _, _ = run_smoke(tmp_path, "p", before=record)
    try:
        intervals = dut_power_intervals(load_procedure(SMOKE), store.events())
    finally:
        store.close()
    assert status == "completed" and len(intervals) == 2
    assert any(on for _, on, _ in seen) and any(not on for _, on, _ in seen)
    for t, on, state in seen:
        if state != "running":
            continue
        inside = any(a < t < b for a, b in intervals)
        edge = any(abs(t - x) < 1e-6 for ab in intervals for x in ab)
        assert edge or on == inside, (t, on, intervals)
