"""Reliability: kill -9 and resume, comm-loss interlock, second SIGINT, fault injection from the CLI.

Dry runs paced on the wall clock (`--time-scale`) give the test time to kill the controller at a
chosen point, which it finds by reading the run store while the run writes it (SQLite WAL allows
a concurrent reader).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from bench.data.store import RunStore
from tests.conftest import bench_cmd, store_query, stored_dwell_digests

PROC = """\
procedure: crash
sample_rate_hz: 10
dut: {channels: [1, 2]}
table: {acceleration_dps2: 20}
chamber: {tolerance_c: 0.5, reach_timeout: 2 h}
temperatures_c: [25, 30, 35]
soak: {mode: fixed, duration: 10 min}
sweep:
  rates_dps: [-20, -10, 0, 10, 20]
  settle: 5 s
  dwell: 60 s
after_sweep: {stand: 2 min}
"""
N_DWELLS = 15


def _start(tmp: Path, name: str, scale: float = 300.0, extra=()) -> tuple[subprocess.Popen, Path]:
    proc = tmp / "crash.yaml"
    proc.write_text(PROC)
    runs = tmp / "runs"
    p = subprocess.Popen(
        bench_cmd()
        + [
            "run",
            str(proc),
            "--sim",
            "--runs",
            str(runs),
            "--name",
            name,
            "--quiet",
            "--time-scale",
            str(scale),
            *extra,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    return p, runs / name


def _wait_for(run: Path, condition, p: subprocess.Popen, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if p.poll() is not None:
            raise AssertionError(f"run ended before the kill point: {p.stderr.read().decode()}")
        if (run / "run.sqlite").exists() and condition(run):
            return
        time.sleep(0.005)
    raise AssertionError("kill point not reached")


def _last_start(run: Path) -> tuple[int, str] | None:
    rows = store_query(run, "SELECT step, message FROM events WHERE kind = 'step_start' ORDER BY id DESC LIMIT 1")
    return rows[0] if rows else None


def _kill_and_resume(run: Path, p: subprocess.Popen) -> dict[int, str]:
    os.kill(p.pid, signal.SIGKILL)
    p.wait(10)
    before = stored_dwell_digests(run)
    r = subprocess.run(bench_cmd() + ["resume", str(run), "--quiet"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr + r.stdout
    return before


def _check_complete(run: Path, before: dict[int, str]) -> dict[int, str]:
    after = stored_dwell_digests(run)
    assert len(after) == N_DWELLS  # every dwell exactly once (_dwell_digests refuses duplicates)
    for step, digest in before.items():
        assert after[step] == digest, f"samples of completed dwell {step} changed"
    store = RunStore.open(run)
    try:
        assert store.meta("status") == "completed"
    finally:
        store.close()
    return after


@pytest.mark.slow
def test_kill9_mid_dwell_resumes_and_redoes_only_that_dwell(tmp_path):
    p, run = _start(tmp_path, "mid-dwell")

    def in_fourth_dwell(r: Path) -> bool:
        done = {row[0] for row in store_query(r, "SELECT step FROM dwells")}
        last = _last_start(r)
        return len(done) >= 3 and last is not None and last[1].startswith("dwell") and last[0] not in done

    _wait_for(run, in_fourth_dwell, p)
    interrupted = _last_start(run)[0]
    before = _kill_and_resume(run, p)
    assert interrupted not in before  # the interrupted dwell was not stored ...
    after = _check_complete(run, before)
    assert interrupted in after  # ... and was redone
    store = RunStore.open(run)
    try:
        assert store.events("resume")
    finally:
        store.close()


@pytest.mark.slow
def test_kill9_mid_soak_credits_the_observed_soak(tmp_path):
    p, run = _start(tmp_path, "mid-soak")

    def deep_in_second_soak(r: Path) -> bool:
        last = _last_start(r)
        if last is None or not last[1].startswith("soak at 30"):
            return False
        t_start = store_query(
            r, "SELECT t_bench FROM events WHERE kind='step_start' AND step=? ORDER BY id DESC LIMIT 1", (last[0],)
        )[0][0]
        mon = store_query(r, "SELECT MAX(t) FROM monitor")
        # monitor readings are committed 10 at a time (5 min of bench time): the first batch in the soak is the
        # kill point
        return bool(mon) and mon[0][0] is not None and mon[0][0] - t_start >= 299.0

    _wait_for(run, deep_in_second_soak, p)
    before = _kill_and_resume(run, p)
    _check_complete(run, before)
    store = RunStore.open(run)
    try:
        resoak = store.events("resoak")
        assert resoak, "the interrupted soak must be re-checked"
        left = resoak[0]["context"]["seconds"]
        # more than 5 of the 10 minutes were observed in tolerance: what is left is the 10-min floor
        assert left == pytest.approx(600.0)
    finally:
        store.close()


@pytest.mark.slow
def test_sigint_twice_still_reaches_the_safe_state(tmp_path):
    p, run = _start(tmp_path, "sigint", scale=300.0)
    _wait_for(
        run,
        lambda r: (
            bool(store_query(r, "SELECT COUNT(*) FROM dwells")[0][0] >= 1)
            if store_query(r, "SELECT COUNT(*) FROM dwells")
            else False
        ),
        p,
    )
    p.send_signal(signal.SIGINT)
    time.sleep(0.01)
    p.send_signal(signal.SIGINT)
    p.wait(60)
    assert p.returncode == 4, p.stderr.read().decode()
    store = RunStore.open(run)
    try:
        safe = store.events("safe_state")
        assert safe and safe[-1]["context"]["verified"], safe[-1]["message"]  # read back, not just attempted
        final = store.meta("sim_state_at_end")
        assert final["table_rate_dps"] == 0.0 and not any(final["dut_powered"])
        assert final["chamber_setpoint_c"] == store.meta("bench_config")["chamber"]["safe_setpoint_c"]
    finally:
        store.close()


def _run_with_faults(tmp: Path, name: str, sim: dict) -> tuple[int, RunStore]:
    proc = tmp / "crash.yaml"
    proc.write_text(PROC)
    cfg = tmp / f"{name}.yaml"
    cfg.write_text(yaml.safe_dump(sim))
    r = subprocess.run(
        bench_cmd()
        + ["run", str(proc), "--sim", "--sim-config", str(cfg), "--runs", str(tmp / "runs"), "--name", name, "--quiet"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    return r.returncode, RunStore.open(tmp / "runs" / name)


@pytest.mark.slow
def test_comm_loss_within_the_timeout_is_ridden_out(tmp_path):
    rc, store = _run_with_faults(
        tmp_path, "short", {"faults": {"events": [{"at": "20 min", "kind": "unplugged_chamber", "duration": "90 s"}]}}
    )
    try:
        assert rc == 0
        assert store.events("comm_loss") and store.events("comm_restored")
        assert store.meta("status") == "completed"
    finally:
        store.close()


@pytest.mark.slow
def test_comm_loss_beyond_the_timeout_trips_to_the_safe_state(tmp_path):
    rc, store = _run_with_faults(
        tmp_path, "long", {"faults": {"events": [{"at": "20 min", "kind": "unplugged_chamber", "duration": "10 h"}]}}
    )
    try:
        # the chamber stays unplugged: its safe setpoint cannot be read back, so the run is an alarm (exit 3),
        # not an ordinary abort; the table and the DUT power were still made safe and verified
        assert rc == 3
        assert store.meta("status") == "unsafe"
        trip = store.events("interlock")
        assert trip and "comm loss: chamber silent" in trip[-1]["message"]
        actions = {a["name"]: a["verified"] for a in store.events("safe_state")[-1]["context"]["actions"]}
        assert actions == {"table": True, "DUT power": True, "chamber": False}
        final = store.meta("sim_state_at_end")
        assert final["table_rate_dps"] == 0.0 and not any(final["dut_powered"])
    finally:
        store.close()


@pytest.mark.parametrize(
    "setup,kind",
    [("lossy-daq", "lost_frames"), ("noisy-serial", "serial_garbage"), ("flaky-modbus", "modbus_exception")],
)
@pytest.mark.slow
def test_named_fault_setups_from_the_command_line_are_logged_and_survived(tmp_path, setup, kind):
    proc = tmp_path / "crash.yaml"
    proc.write_text(PROC.replace("temperatures_c: [25, 30, 35]", "temperatures_c: [25, 30, 35, 40, 45, 50]"))
    r = subprocess.run(
        bench_cmd()
        + ["run", str(proc), "--sim", "--fault", setup, "--runs", str(tmp_path / "runs"), "--name", "f", "--quiet"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    store = RunStore.open(tmp_path / "runs" / "f")
    try:
        injected = store.meta("faults_injected")
        assert injected.get(kind, 0) >= 1, injected
        assert len(store.events("fault")) >= 1 or kind == "lost_frames"
        if kind == "lost_frames":
            assert store.events("remeasure"), "a dwell with too many lost frames is re-measured"
    finally:
        store.close()


# --- the controller dies: watchdogs and the guardian -------------------------------------------------


def _standalone_bench(tmp: Path, watchdogs: bool) -> tuple[subprocess.Popen, Path, Path]:
    import json

    bench_yaml, state = tmp / "bench.yaml", tmp / "state.json"
    sim = subprocess.Popen(
        bench_cmd() + ["sim", "--speed", "50", "--write-bench", str(bench_yaml), "--state-file", str(state)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    json.loads(sim.stdout.readline())
    if watchdogs:
        cfg = yaml.safe_load(bench_yaml.read_text())
        cfg["rate_table"]["watchdog"] = "90 s"
        cfg["daq"]["watchdog"] = "90 s"
        bench_yaml.write_text(yaml.safe_dump(cfg))
    return sim, bench_yaml, state


def _state(path: Path) -> dict:
    import json

    for _ in range(50):
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            time.sleep(0.01)
    raise AssertionError("no state file")


def _wait_state(path: Path, ok, timeout: float = 20.0) -> dict:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        s = _state(path)
        if ok(s):
            return s
        time.sleep(0.05)
    return _state(path)


def _kill_controller_mid_dwell(tmp: Path, bench_yaml: Path, state: Path, extra: list[str]) -> Path:
    proc = tmp / "crash.yaml"
    proc.write_text(PROC)
    runs = tmp / "runs"
    p = subprocess.Popen(
        bench_cmd()
        + [
            "run",
            str(proc),
            "--bench",
            str(bench_yaml),
            "--time-scale",
            "50",
            "--runs",
            str(runs),
            "--name",
            "hw",
            "--quiet",
            *extra,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    s = _wait_state(state, lambda s: abs(s["table_rate_dps"]) > 5 and any(s["dut_powered"]), timeout=120)
    time.sleep(0.3)  # into the dwell, past its commands
    assert abs(s["table_rate_dps"]) > 5 and any(s["dut_powered"]), s
    os.kill(p.pid, signal.SIGKILL)
    p.wait(10)
    return runs / "hw"


@pytest.mark.slow
def test_guardian_makes_the_bench_safe_after_kill9(tmp_path):
    sim, bench_yaml, state = _standalone_bench(tmp_path, watchdogs=False)
    try:
        run = _kill_controller_mid_dwell(tmp_path, bench_yaml, state, [])

        def safe(s):
            return s["table_rate_dps"] == 0 and not any(s["dut_powered"]) and s["chamber_setpoint_c"] == 25.0

        s = _wait_state(state, safe)
        assert safe(s), s
        t0 = time.monotonic()
        while (
            not store_query(run, "SELECT 1 FROM events WHERE kind = 'guardian_safe_state'")
            and time.monotonic() - t0 < 20
        ):
            time.sleep(0.05)
        store = RunStore.open(run)
        try:
            g = store.events("guardian_safe_state")
            assert g and g[-1]["context"]["verified"], g[-1]["message"]
            assert store.meta("status") == "crashed"
        finally:
            store.close()
    finally:
        sim.send_signal(signal.SIGINT)
        sim.wait(10)


@pytest.mark.slow
def test_instrument_watchdogs_act_when_the_controller_dies_without_a_guardian(tmp_path):
    sim, bench_yaml, state = _standalone_bench(tmp_path, watchdogs=True)
    try:
        _kill_controller_mid_dwell(tmp_path, bench_yaml, state, ["--no-guard"])
        t_kill = _state(state)["t_bench"]
        s = _wait_state(state, lambda s: s["table_rate_dps"] == 0 and not any(s["dut_powered"]))
        assert s["table_rate_dps"] == 0 and not any(s["dut_powered"]), s
        assert s["t_bench"] - t_kill < 150  # within the 90-s watchdogs plus the table's deceleration
        # the chamber has no watchdog: it keeps its last setpoint, which is why the guardian exists
        assert s["chamber_setpoint_c"] in (25.0, 30.0, 35.0)
    finally:
        sim.send_signal(signal.SIGINT)
        sim.wait(10)
