"""The engine end to end through the real drivers and transports, on the virtual clock."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from bench.benchconfig import bench_from_dict
from bench.clock import VirtualClock
from bench.engine import Engine
from bench.instruments import open_instruments
from bench.procedure import load_procedure
from bench.simconfig import load_sim_config
from bench.store import RunStore
from drivers.simbench import SimulatedBench
from tests.conftest import ROOT, bench_cmd

SMOKE = ROOT / "procedures" / "smoke.yaml"


def run_smoke(tmp_path: Path, name: str, seed: int = 1, before=None):
    plan = load_procedure(SMOKE)
    clock = VirtualClock()
    cfg = load_sim_config(None)
    cfg.seed = seed
    sim = SimulatedBench(cfg, clock)
    bench = bench_from_dict(sim.bench_config())
    store = RunStore.create(tmp_path / name)
    store.set_meta("bench_config", bench)
    inst = open_instruments(bench, clock, lambda k, m: None)
    engine = Engine(plan, bench, clock, store, inst)
    if before:
        before(engine, sim)
    try:
        status = engine.run()
        state = sim.state()
    finally:
        inst.close()
        sim.close()
    return status, store, state, engine


def assert_safe(state):
    assert abs(state["table_rate_dps"]) < 1e-6 and state["table_target_dps"] == 0.0
    assert state["dut_powered"] == [False, False]
    assert state["chamber_setpoint_c"] == 25.0
    assert not state["daq_streaming"]


def test_smoke_dry_run_end_to_end(tmp_path):
    status, store, state, engine = run_smoke(tmp_path, "a")
    assert status == "completed"
    dwells = store.dwells()
    assert [(d.temperature_sp_c, d.rate_cmd_dps) for d in dwells] == \
        [(t, r) for t in (25.0, 30.0) for r in (-30.0, -10.0, 0.0, 10.0, 30.0)]
    for d in dwells:
        assert d.lost_frames == 0
        assert d.n_samples == d.seq_to - d.seq_from + 1
        assert d.t_dwell_start - d.t_at_rate == pytest.approx(5.0)
        assert d.t_end - d.t_dwell_start == pytest.approx(20.0)
        seq, raw, _ = store.samples(d.step)
        assert np.array_equal(seq, np.arange(d.seq_from, d.seq_to + 1))
    kinds = [e["kind"] for e in store.events()]
    assert kinds.count("step_start") == len(engine.plan.steps) and "safe_state" in kinds
    assert_safe(state)
    # samples carry the physics: the +30 °/s dwell reads about V0 + 24·30 mV
    d = [d for d in dwells if d.rate_cmd_dps == 30.0][0]
    seq, raw, _ = store.samples(d.step)
    t = d.stream_t0 + seq / d.sample_rate_hz
    sel = t >= d.t_dwell_start
    mv = raw[sel, 0].astype(float) * 5000 / 16383
    temp = (raw[sel, 1].astype(float) * 5000 / 16383 - 500) / 10
    from bench.physics import PAPER_LIKE_D, scale_factor

    expected = 2500 + 30 * scale_factor(PAPER_LIKE_D, np.array([30.0]), np.array([temp.mean()]))[0]
    assert mv.mean() == pytest.approx(expected, abs=0.2)  # 200 samples of 2 mV noise: SE ≈ 0.14 mV


def test_same_seed_same_run_store_sample_for_sample(tmp_path):
    _, a, _, _ = run_smoke(tmp_path, "a", seed=5)
    _, b, _, _ = run_smoke(tmp_path, "b", seed=5)
    _, c, _, _ = run_smoke(tmp_path, "c", seed=6)
    for da, db, dc in zip(a.dwells(), b.dwells(), c.dwells()):
        ra, rb, rc = a.samples(da.step)[1], b.samples(db.step)[1], c.samples(dc.step)[1]
        assert np.array_equal(ra, rb)
        assert not np.array_equal(ra, rc)


def test_abort_mid_dwell_leaves_hardware_safe(tmp_path):
    def arm(engine, sim):
        orig = engine.monitor

        def monitor(check_rate=False):
            if engine.progress.dwells_done == 3 and check_rate:
                engine.request_abort()
            return orig(check_rate)

        engine.monitor = monitor

    status, store, state, _ = run_smoke(tmp_path, "abort", before=arm)
    assert status == "aborted"
    assert len(store.dwells()) == 3  # the interrupted dwell is not stored half-done
    assert_safe(state)


def test_stop_finishes_the_step_then_goes_safe(tmp_path):
    def arm(engine, sim):
        orig = engine.monitor

        def monitor(check_rate=False):
            if engine.progress.dwells_done == 2:
                engine.request_stop()
            return orig(check_rate)

        engine.monitor = monitor

    status, store, state, _ = run_smoke(tmp_path, "stop", before=arm)
    assert status == "stopped" and len(store.dwells()) == 3  # the dwell under way was finished
    assert_safe(state)


def test_chamber_that_cannot_cool_trips_to_safe_state(tmp_path):
    from drivers.faults import FaultEvent

    def arm(engine, sim):
        sim.faults.events.append(FaultEvent("cooling_failure", 0.0))
        object.__setattr__(engine.plan.steps[0], "temperature_c", 5.0)
        object.__setattr__(engine.plan.steps[0], "timeout_s", 1800.0)

    status, store, state, _ = run_smoke(tmp_path, "cool", before=arm)
    assert status == "aborted"
    assert any("did not reach 5.0" in e["message"] for e in store.events("interlock"))
    assert_safe(state)


def test_bench_run_sim_cli_and_export_csv(tmp_path):
    runs = tmp_path / "runs"
    out = subprocess.run(bench_cmd() + ["run", str(SMOKE), "--sim", "--runs", str(runs), "--name", "s", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["status"] == "completed" and result["dwells"] == 10
    csv = tmp_path / "rec.csv.gz"
    out = subprocess.run(bench_cmd() + ["export", str(runs / "s"), "--csv", str(csv)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    from bench.recording import read_csv

    rec = read_csv(csv)
    assert list(rec.columns)[:6] == ["time_s", "chamber_setpoint_c", "chamber_temp_c", "rate_cmd_dps", "gyro_mv", "gyro_temp_c"]
    t = rec["time_s"]
    gaps = np.flatnonzero(np.diff(t) > 0.15)
    assert len(gaps) == 1  # one DUT power cycle between the two temperatures
    status = subprocess.run(bench_cmd() + ["status", str(runs / "s"), "--json"], capture_output=True, text=True)
    assert json.loads(status.stdout)["dwells_done"] == 10


@pytest.mark.slow
def test_hardware_mode_against_bench_sim(tmp_path):
    """smoke.yaml through a bench config, on the wall clock, against `bench sim` in another process."""
    bench_yaml = tmp_path / "bench.yaml"
    proc = subprocess.Popen(bench_cmd() + ["sim", "--speed", "100", "--write-bench", str(bench_yaml)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        info = json.loads(line)
        assert info["modbus_tcp"].startswith("127.0.0.1:") and Path(info["daq_pty"]).exists()
        out = subprocess.run(bench_cmd() + ["check", str(bench_yaml)], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stdout + out.stderr
        assert "watlow_f4" in out.stdout and "SIMDAQ" in out.stdout
        out = subprocess.run(bench_cmd() + ["run", str(SMOKE), "--bench", str(bench_yaml), "--time-scale", "100",
                                            "--runs", str(tmp_path / "runs"), "--name", "hw", "--json"],
                             capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        result = json.loads(out.stdout.strip().splitlines()[-1])
        assert result["status"] == "completed" and result["dwells"] == 10
        store = RunStore.open(tmp_path / "runs" / "hw")
        assert store.meta("mode") == "hardware"
        assert all(d.n_samples > 0.9 * (d.seq_to - d.seq_from + 1) for d in store.dwells())
        store.close()
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(10)


def test_bench_check_missing_port_fails_clearly(tmp_path):
    bench_yaml = tmp_path / "bench.yaml"
    bench_yaml.write_text("chamber: {transport: tcp, port: 1}\nrate_table: {port: /dev/does-not-exist}\n"
                          "daq: {port: /dev/does-not-exist}\n")
    out = subprocess.run(bench_cmd() + ["check", str(bench_yaml)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "/dev/does-not-exist" in out.stderr and "cannot" in out.stderr


def test_pause_holds_between_steps_then_resumes(tmp_path):
    ticks = {"paused": 0}

    def arm(engine, sim):
        orig = engine.monitor

        def monitor(check_rate=False):
            if engine.progress.dwells_done == 2 and ticks["paused"] == 0 and not engine._pause.is_set():
                engine.pause()
                ticks["paused"] = 1
            elif engine._pause.is_set():
                ticks["paused"] += 1
                if ticks["paused"] > 10:  # ten monitor ticks on hold, then the operator resumes
                    engine.resume()
            return orig(check_rate)

        engine.monitor = monitor

    status, store, state, _ = run_smoke(tmp_path, "pause", before=arm)
    assert status == "completed" and len(store.dwells()) == 10
    kinds = [e["kind"] for e in store.events()]
    assert "pause" in kinds and kinds.index("pause") < kinds.index("resume")
    assert_safe(state)


def test_resume_after_abort_keeps_every_dwell_exactly_once(tmp_path):
    runs = tmp_path / "runs"
    proc = subprocess.Popen(bench_cmd() + ["run", str(SMOKE), "--sim", "--runs", str(runs), "--name", "r", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    store_file = runs / "r" / "run.sqlite"
    import sqlite3

    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # polling another process's progress, not pacing the test
        if store_file.exists():
            try:
                n = sqlite3.connect(store_file).execute("SELECT COUNT(*) FROM dwells").fetchone()[0]
            except sqlite3.Error:
                n = 0
            if n >= 3:
                break
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    proc.wait(60)
    first = RunStore.open(runs / "r")
    status = first.meta("status")
    kept = {d.step: first.samples(d.step)[1].tobytes() for d in first.dwells()}
    first.close()
    if status == "completed":
        pytest.skip("the run finished before the interrupt arrived")
    assert status == "aborted" and 3 <= len(kept) < 10
    out = subprocess.run(bench_cmd() + ["resume", str(runs / "r"), "--quiet"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    store = RunStore.open(runs / "r")
    dwells = store.dwells()
    assert store.meta("status") == "completed"
    assert len(dwells) == 10 and len({d.step for d in dwells}) == 10
    for step, raw in kept.items():  # dwells recorded before the interrupt are kept as they were
        assert store.samples(step)[1].tobytes() == raw
    assert any(e["kind"] == "resoak" for e in store.events()) or min(kept) > 100
    store.close()
