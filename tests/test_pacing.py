"""Paced dry runs record the campaign an unpaced one records: same schedule, same samples.

The paced runs here are a tiny procedure (about 150 s of bench time) at high scales, so they take
well under a second of wall time each; the full-campaign figures are in benchmarks/pacing.py.
"""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from bench.config.benchconfig import bench_from_dict
from bench.config.procedure import load_procedure
from bench.config.simconfig import load_sim_config
from bench.control.engine import Engine
from bench.control.instruments import open_instruments
from bench.core.clock import PacedClock, VirtualClock, WallClock, dry_run_clock
from bench.data.store import RunStore
from bench.physics.effects import correlated_noise
from bench.sim.simbench import SimulatedBench
from benchmarks.pacing import compare, schedule
from drivers.daq.driver import DaqDriver
from tests.conftest import bench_cmd

TINY = """\
procedure: tiny
sample_rate_hz: 10
dut: {channels: [1]}
table: {acceleration_dps2: 20}
chamber: {tolerance_c: 0.5, reach_timeout: 1 h}
temperatures_c: [23]
soak: {mode: fixed, duration: 1 min}
sweep:
  rates_dps: [-10, 0, 10]
  settle: 5 s
  dwell: 20 s
after_sweep: {stand: 30 s}
"""


def run_in_process(tmp_path: Path, name: str, clock, seed: int = 3) -> Path:
    """One dry run of TINY through the real drivers on ``clock``; returns the run directory."""
    proc = tmp_path / "tiny.yaml"
    proc.write_text(TINY)
    plan = load_procedure(proc)
    cfg = load_sim_config(None)
    cfg.seed = seed
    sim = SimulatedBench(cfg, clock)
    bench = bench_from_dict(sim.bench_config())
    store = RunStore.create(tmp_path / name)
    store.set_meta("bench_config", bench)
    inst = open_instruments(bench, clock, lambda k, m: None)
    try:
        assert Engine(plan, bench, clock, store, inst).run() == "completed"
    finally:
        inst.close()
        sim.close()
        store.close()
    return tmp_path / name


@pytest.fixture(scope="module")
def unpaced(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("unpaced")
    return schedule(run_in_process(tmp, "unpaced", VirtualClock()))


@pytest.mark.parametrize("scale", [600.0, 3000.0])
@pytest.mark.slow
def test_a_paced_dry_run_records_the_same_schedule_and_samples_as_an_unpaced_one(tmp_path, unpaced, scale):
    t0 = time.monotonic()
    paced = schedule(run_in_process(tmp_path, f"x{scale:g}", PacedClock(scale)))
    wall = time.monotonic() - t0
    diff = compare(unpaced, paced)
    assert diff["steps"][0] == diff["steps"][1] and diff["dwells"] == (3, 3)
    # every step start and end, and every dwell's command, at-rate, settle end and end: the same bench time
    assert diff["max_step_dt_s"] == 0.0 and diff["max_dwell_dt_s"] == 0.0
    assert diff["samples_per_dwell_diff"] == (0, 0) and diff["lost"] == (0, 0)
    assert [d["n"] for d in paced["dwells"]] == [len(d["data"][0]) for d in paced["dwells"]]
    assert diff["dwell_data_identical"]
    assert paced["bench_s"] == unpaced["bench_s"]
    # and it was paced: bench time did not run ahead of the wall clock × scale
    assert wall >= paced["bench_s"] / scale


def test_paced_clock_gives_subscribers_the_intervals_a_virtual_clock_gives(monkeypatch):
    wall = [0.0]
    monkeypatch.setattr(time, "monotonic", lambda: wall[0])
    monkeypatch.setattr(time, "sleep", lambda s: wall.__setitem__(0, wall[0] + s))
    seen: dict[str, list] = {"paced": [], "virtual": []}
    clocks = {"paced": PacedClock(1000.0, start=50.0), "virtual": VirtualClock(50.0)}
    walls = {}
    for name, clock in clocks.items():
        clock.subscribe(lambda a, b, name=name: seen[name].append((a, b)))
        start = wall[0]
        for s in (10.0, 0.0, 2.5, 600.0):
            clock.sleep(s)
            wall[0] += 0.001  # commands between sleeps take wall time, and no bench time
        walls[name] = wall[0] - start
    assert seen["paced"] == seen["virtual"] == [(50.0, 60.0), (60.0, 62.5), (62.5, 662.5)]
    assert clocks["paced"].now() == clocks["virtual"].now() == 662.5
    # held to the wall clock × 1000: 612.5 s of bench time took 0.6125 s of wall (the commands' time
    # included), and then the last command's 1 ms
    assert walls["paced"] == pytest.approx(0.6125 + 0.001) and walls["virtual"] == pytest.approx(0.004)


def test_paced_clock_restarts_its_pace_instead_of_racing_after_a_stall(monkeypatch):
    wall = [100.0]
    monkeypatch.setattr(time, "monotonic", lambda: wall[0])
    monkeypatch.setattr(time, "sleep", lambda s: wall.__setitem__(0, wall[0] + s))
    clock = PacedClock(10.0, max_lag_wall_s=1.0)
    clock.sleep(10.0)  # 1 s of wall
    assert wall[0] == pytest.approx(101.0)
    wall[0] += 30.0  # a 30-s stall (a driver time-out, a loaded machine)
    clock.sleep(10.0)  # no wait: it is late
    assert wall[0] == pytest.approx(131.0) and clock.behind_wall_s == pytest.approx(29.0)
    clock.sleep(10.0)  # paced again from there, not 30 s of bench time at full speed
    assert wall[0] == pytest.approx(132.0) and clock.now() == 30.0


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf")])
def test_a_time_scale_that_is_not_a_finite_positive_number_is_refused(scale):
    with pytest.raises(ValueError, match="finite number > 0"):
        dry_run_clock(scale)


def test_daq_frames_survive_a_failure_while_generating_them(sim, monkeypatch):
    real = sim.dut_model.sample
    calls = {"n": 0}

    def failing_once(times, period):
        calls["n"] += 1
        if calls["n"] == 1:
            raise RuntimeError("generator failed")
        return real(times, period)

    monkeypatch.setattr(sim.dut_model, "sample", failing_once)
    drv = DaqDriver(sim.daq.path).open()
    try:
        drv.set_power(True, False)
        drv.start()
        with pytest.raises(RuntimeError):
            sim.clock.advance(1.0)
        sim.clock.advance(1.0)
        block = drv.collect(0, 19)
        assert block.lost == 0 and np.array_equal(block.seq, np.arange(20))
    finally:
        drv.close()


@pytest.mark.slow
def test_daq_frames_are_on_the_bench_clock_however_time_is_split(sim):
    drv = DaqDriver(sim.daq.path).open()
    try:
        drv.set_sample_rate(25)
        drv.set_power(True, False)
        drv.start()
        rng = np.random.default_rng(0)
        for step in rng.uniform(0.0, 0.3, 400):  # irregular intervals, many shorter than a sample
            sim.clock.advance(float(step))
        k_last = int(np.floor(sim.clock.now() * 25 + 1e-9))
        block = drv.collect(0, k_last)
        assert block.lost == 0 and np.array_equal(block.seq, np.arange(k_last + 1))
        assert drv.collect(k_last + 1, k_last + 1, timeout_s=0.05).lost == 1  # nothing from the future
    finally:
        drv.close()


@pytest.mark.parametrize("rate_hz", [5, 50])
@pytest.mark.slow
def test_correlated_noise_follows_the_stream_rate(rate_hz):
    """The bias noise correlates over seconds (tau_s), whatever the number of samples a second."""
    cfg = load_sim_config(None)
    cfg.gyro.noise_mv = 0.01
    cfg.gyro.effects = {"bias_instability": {"sigma_mv": 20.0, "tau_s": 4.0}}
    clock = VirtualClock()
    sim = SimulatedBench(cfg, clock)
    drv = DaqDriver(sim.daq.path).open()
    try:
        drv.set_sample_rate(rate_hz)
        drv.set_power(True, False)
        drv.start()
        seconds = 1600
        clock.advance(float(seconds))
        mv = drv.collect(0, seconds * rate_hz - 1).rate_mv(1)
    finally:
        drv.close()
        sim.close()
    assert len(mv) == seconds * rate_hz
    x = mv - mv.mean()
    lag = rate_hz  # one second
    r = float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))
    assert r == pytest.approx(np.exp(-1.0 / 4.0), abs=0.1)
    assert x.std() == pytest.approx(20.0, rel=0.25)


def test_correlated_noise_takes_its_sample_period_from_the_caller():
    rng = np.random.default_rng(1)
    fast = correlated_noise(rng, 50000, {"sigma_mv": 1.0, "tau_s": 1.0}, 0.01)
    slow = correlated_noise(rng, 50000, {"sigma_mv": 1.0, "tau_s": 1.0}, 1.0)
    lag1 = [float(np.corrcoef(x[:-1], x[1:])[0, 1]) for x in (fast, slow)]
    assert lag1[0] == pytest.approx(np.exp(-0.01), abs=0.01)
    assert lag1[1] == pytest.approx(np.exp(-1.0), abs=0.03)


@pytest.mark.slow
def test_bench_run_with_time_scale_records_the_unpaced_run_store(tmp_path):
    proc = tmp_path / "tiny.yaml"
    proc.write_text(TINY)
    runs = tmp_path / "runs"
    results = {}
    for name, extra in (("unpaced", []), ("x3000", ["--time-scale", "3000"])):
        out = subprocess.run(
            bench_cmd()
            + ["run", str(proc), "--sim", "--seed", "7", "--runs", str(runs), "--name", name, "--json", *extra],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert out.returncode == 0, out.stderr
        results[name] = json.loads(out.stdout.strip().splitlines()[-1])
    assert results["x3000"]["bench_time_s"] == results["unpaced"]["bench_time_s"]
    assert results["x3000"]["wall_s"] >= results["x3000"]["bench_time_s"] / 3000
    diff = compare(schedule(runs / "unpaced"), schedule(runs / "x3000"))
    assert diff["max_step_dt_s"] == 0.0 and diff["max_dwell_dt_s"] == 0.0 and diff["dwell_data_identical"]


@pytest.mark.slow
def test_on_a_wall_clock_every_dwell_is_its_scheduled_window_of_the_stream(tmp_path):
    """Hardware, or `bench sim` in another process: bench time is the wall clock, and each monitor
    read takes real time (here ×600 of it). The dwells still hold exactly their settle and dwell."""
    clock = WallClock(speed=600.0)
    try:
        run = run_in_process(tmp_path, "wall", clock)
    finally:
        clock.close()
    got = schedule(run)
    assert len(got["dwells"]) == 3
    for d in got["dwells"]:
        assert d["t_dwell_start"] - d["t_at_rate"] == pytest.approx(5.0, abs=1e-9)
        assert d["t_end"] - d["t_dwell_start"] == pytest.approx(20.0, abs=1e-9)
        seq = d["data"][0]
        assert d["lost"] == 0 and np.array_equal(seq, np.arange(seq[0], seq[0] + d["n"]))
        t = d["stream_t0"] + seq / d["rate_hz"]
        assert np.count_nonzero((t >= d["t_dwell_start"] - 1e-9) & (t < d["t_end"] - 1e-9)) == 200  # 20 s at 10 Hz


def test_the_pace_starts_at_the_first_sleep_not_when_the_clock_is_made(monkeypatch):
    wall = [0.0]
    monkeypatch.setattr(time, "monotonic", lambda: wall[0])
    monkeypatch.setattr(time, "sleep", lambda s: wall.__setitem__(0, wall[0] + s))
    clock = PacedClock(1.0)
    wall[0] += 0.8  # starting the doubles, opening and identifying the instruments
    clock.sleep(10.0)
    assert wall[0] == pytest.approx(10.8)  # a full 10 s, not 9.2


def test_an_abort_ends_a_wall_clock_wait_at_once_and_releases_a_pace_without_changing_bench_time(monkeypatch):
    import threading

    waited: list[float] = []
    monkeypatch.setattr(time, "sleep", lambda s: waited.append(s))  # an unwoken wait would show here
    aborted = threading.Event()
    aborted.set()
    wall = WallClock(speed=1.0)
    t0 = time.monotonic()
    wall.sleep(3600.0, wake=aborted)  # an hour's monitor wait on hardware, cut short by the abort
    assert time.monotonic() - t0 < 1.0 and waited == []
    paced = PacedClock(1.0)
    paced.sleep(30.0, wake=aborted)
    paced.sleep(30.0, wake=aborted)
    assert paced.now() == 60.0 and waited == []  # bench time still moves exactly as asked


def test_an_engine_abort_request_wakes_its_waits(sim, tmp_path):
    """The request sets the event every monitoring wait is given, so Ctrl-C on hardware acts within the wait;
    the wait then raises the abort itself, and no further wait begins."""
    from bench.control.engine import Interrupted

    proc = tmp_path / "tiny.yaml"
    proc.write_text(TINY)
    bench = bench_from_dict(sim.bench_config())
    store = RunStore.create(tmp_path / "r")
    inst = open_instruments(bench, sim.clock, lambda k, m: None)
    seen: list = []
    real_sleep = sim.clock.sleep
    try:
        engine = Engine(load_procedure(proc), bench, sim.clock, store, inst)
        sim.clock.sleep = lambda s, wake=None: (seen.append(wake), real_sleep(s))  # type: ignore[method-assign]
        engine.sleep(30.0)
        assert seen[-1] is not None and not seen[-1].is_set()
        engine.request_abort()
        assert seen[-1].is_set()  # a wait in progress is woken
        waits = len(seen)
        with pytest.raises(Interrupted):
            engine.sleep(30.0)
        assert len(seen) == waits
    finally:
        sim.clock.sleep = real_sleep  # type: ignore[method-assign]
        inst.close()
        store.close()
