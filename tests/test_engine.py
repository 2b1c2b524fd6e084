"""The engine end to end through the real drivers and transports, on the virtual clock."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from bench.config.benchconfig import bench_from_dict
from bench.config.procedure import load_procedure
from bench.config.simconfig import load_sim_config
from bench.control.engine import Engine
from bench.control.instruments import open_instruments
from bench.core.clock import VirtualClock
from bench.data.store import RunStore
from bench.sim.simbench import SimulatedBench
from tests.conftest import ROOT, bench_cmd

SMOKE = ROOT / "procedures" / "smoke.yaml"


def run_smoke(
    tmp_path: Path,
    name: str,
    seed: int = 1,
    before=None,
    settings: dict | None = None,
    bench_overrides: dict | None = None,
    procedure: Path = SMOKE,
):
    """The smoke procedure on the simulated bench, in process; ``settings`` patch the procedure's sections."""
    plan = load_procedure(procedure)
    for section, values in (settings or {}).items():
        plan.settings[section].update(values)
    clock = VirtualClock()
    cfg = load_sim_config(None)
    cfg.seed = seed
    sim = SimulatedBench(cfg, clock)
    raw = sim.bench_config()
    for section, values in (bench_overrides or {}).items():
        raw[section].update(values)
    bench = bench_from_dict(raw)
    store = RunStore.create(tmp_path / name)
    store.set_meta("bench_config", bench)
    engines = []
    inst = open_instruments(bench, clock, lambda k, m: engines and engines[0].on_fault(k, m))
    engine = Engine(plan, bench, clock, store, inst)
    engines.append(engine)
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
    assert not any(state["dut_powered"])
    assert state["chamber_setpoint_c"] == 25.0
    assert not state["daq_streaming"]


@pytest.mark.slow
def test_smoke_dry_run_end_to_end(tmp_path):
    status, store, state, engine = run_smoke(tmp_path, "a")
    assert status == "completed"
    dwells = store.dwells()
    assert [(d.temperature_sp_c, d.rate_cmd_dps) for d in dwells] == [
        (t, r) for t in (25.0, 30.0) for r in (-30.0, -10.0, 0.0, 10.0, 30.0)
    ]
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
    d = next(d for d in dwells if d.rate_cmd_dps == 30.0)
    seq, raw, _ = store.samples(d.step)
    t = d.stream_t0 + seq / d.sample_rate_hz
    sel = t >= d.t_dwell_start
    mv = raw[sel, 0].astype(float) * 5000 / 16383
    temp = (raw[sel, 1].astype(float) * 5000 / 16383 - 500) / 10
    from bench.physics.model import PAPER_LIKE_D, scale_factor

    expected = 2500 + 30 * scale_factor(PAPER_LIKE_D, np.array([30.0]), np.array([temp.mean()]))[0]
    assert mv.mean() == pytest.approx(expected, abs=0.2)  # 200 samples of 2 mV noise: SE ≈ 0.14 mV


@pytest.mark.slow
def test_same_seed_same_run_store_sample_for_sample(tmp_path):
    _, a, _, _ = run_smoke(tmp_path, "a", seed=5)
    _, b, _, _ = run_smoke(tmp_path, "b", seed=5)
    _, c, _, _ = run_smoke(tmp_path, "c", seed=6)
    for da, db, dc in zip(a.dwells(), b.dwells(), c.dwells(), strict=True):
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


STABLE_SOAK = {"mode": "stable", "signal": "dut", "min": "1 min", "max": "10 min", "window": "2 min"}


@pytest.mark.parametrize(
    "soak, step, offset_s",
    [
        (None, 11, 60.0),  # set_temperature: the chamber ramping from 25 to 30 °C
        (None, 1, 45.0),  # soak (fixed)
        (STABLE_SOAK, 1, 45.0),  # soak (stability criterion on the DUT signal: the engine collects its stream)
        (None, 2, None),  # dut_power on
        (None, 3, 0.5),  # dwell: the table accelerating
        (None, 3, 12.0),  # dwell: settle and dwell
        (None, 8, 0.5),  # table_stop: the table decelerating
        (None, 9, None),  # dut_power off
        (None, 10, 30.0),  # stand
    ],
)
@pytest.mark.slow
def test_an_abort_during_any_step_begins_the_safe_state_within_one_monitor_interval(tmp_path, soak, step, offset_s):
    """Item 1 of issue 20: the wait primitives raise the abort themselves, so no step can wait it out.

    The abort comes ``offset_s`` of bench time into the step (None: as the step starts); the safe
    state must begin within one monitor interval of bench time, with at most one monitor row between.
    """
    procedure = SMOKE
    if soak is not None:
        doc = yaml.safe_load(SMOKE.read_text())
        doc["soak"] = soak
        procedure = tmp_path / "stable.yaml"
        procedure.write_text(yaml.safe_dump(doc))
    seen: dict = {}

    def arm(engine, sim):
        event, safe_state = engine.store.event, engine.safe_state

        def abort(t):
            if "abort" not in seen:
                seen["abort"] = t
                engine.request_abort()

        def on_event(t, kind, message, step_index=None, **ctx):
            event(t, kind, message, step_index, **ctx)
            if kind == "step_start" and step_index == step:
                seen["start"] = t
                if offset_s is None:
                    abort(t)

        def on_clock(t0, t1):
            if offset_s is not None and "start" in seen and t1 >= seen["start"] + offset_s:
                abort(t1)

        def safe():
            seen.setdefault("safe", engine.clock.now())
            safe_state()

        engine.store.event, engine.safe_state = on_event, safe
        engine.clock.subscribe(on_clock)

    status, store, state, engine = run_smoke(tmp_path, "abort", before=arm, procedure=procedure)
    assert status == "aborted" and store.meta("status_message") == "abort requested"
    assert "abort" in seen, "the abort was never sent: the step did not last that long"
    assert 0.0 <= seen["safe"] - seen["abort"] <= engine.monitor_interval
    rows_after = [r for r in store.monitor_rows() if r[0] > seen["abort"]]
    assert len(rows_after) <= 1
    assert not [e for e in store.events("step_start") if e["t_bench"] > seen["abort"]]  # no later step begins
    assert_safe(state)


def test_an_abort_while_paused_between_steps_starts_no_further_step(tmp_path):
    """Paused before the set-temperature step, then aborted: the run goes safe; the step never starts."""
    seen: dict = {}

    def arm(engine, sim):
        event = engine.store.event

        def on_event(t, kind, message, step_index=None, **ctx):
            event(t, kind, message, step_index, **ctx)
            if kind == "step_end" and step_index == 10:
                engine.pause()
            if kind == "pause":
                seen["paused"] = t

        def on_clock(t0, t1):
            if "paused" in seen and t1 >= seen["paused"] + 90.0 and "abort" not in seen:
                seen["abort"] = t1
                engine.request_abort()

        engine.store.event = on_event
        engine.clock.subscribe(on_clock)

    status, store, state, _ = run_smoke(tmp_path, "abort-paused", before=arm)
    assert status == "aborted" and "abort" in seen
    assert not [e for e in store.events("step_start") if e["step"] == 11]
    assert not store.events("resume")  # an abort is not a resume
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


@pytest.mark.slow
def test_bench_run_sim_cli_and_export_csv(tmp_path):
    runs = tmp_path / "runs"
    out = subprocess.run(
        bench_cmd() + ["run", str(SMOKE), "--sim", "--runs", str(runs), "--name", "s", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["status"] == "completed" and result["dwells"] == 10
    csv = tmp_path / "rec.csv.gz"
    out = subprocess.run(bench_cmd() + ["export", str(runs / "s"), "--csv", str(csv)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    from bench.data.recording import read_csv

    rec = read_csv(csv)
    assert list(rec.columns)[:6] == [
        "time_s",
        "chamber_setpoint_c",
        "chamber_temp_c",
        "rate_cmd_dps",
        "gyro_mv",
        "gyro_temp_c",
    ]
    t = rec["time_s"]
    gaps = np.flatnonzero(np.diff(t) > 0.15)
    assert len(gaps) == 1  # one DUT power cycle between the two temperatures
    status = subprocess.run(bench_cmd() + ["status", str(runs / "s"), "--json"], capture_output=True, text=True)
    assert json.loads(status.stdout)["dwells_done"] == 10


@pytest.mark.slow
def test_hardware_mode_against_bench_sim(tmp_path):
    """smoke.yaml through a bench config, on the wall clock, against `bench sim` in another process."""
    bench_yaml = tmp_path / "bench.yaml"
    proc = subprocess.Popen(
        bench_cmd() + ["sim", "--speed", "100", "--write-bench", str(bench_yaml)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        info = json.loads(line)
        assert info["modbus_tcp"].startswith("127.0.0.1:") and Path(info["daq_pty"]).exists()
        out = subprocess.run(bench_cmd() + ["check", str(bench_yaml)], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stdout + out.stderr
        assert "watlow_f4" in out.stdout and "SIMDAQ" in out.stdout
        out = subprocess.run(
            bench_cmd()
            + [
                "run",
                str(SMOKE),
                "--bench",
                str(bench_yaml),
                "--time-scale",
                "100",
                "--runs",
                str(tmp_path / "runs"),
                "--name",
                "hw",
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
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


@pytest.mark.slow
def test_bench_check_missing_port_fails_clearly(tmp_path):
    bench_yaml = tmp_path / "bench.yaml"
    bench_yaml.write_text(
        "chamber: {transport: tcp, port: 1}\nrate_table: {port: /dev/does-not-exist}\n"
        "daq: {port: /dev/does-not-exist}\n"
    )
    out = subprocess.run(bench_cmd() + ["check", str(bench_yaml)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "/dev/does-not-exist" in out.stderr and "cannot" in out.stderr


@pytest.mark.slow
def test_pause_holds_between_steps_then_resumes(tmp_path):
    ticks = {"paused": 0}

    def arm(engine, sim):
        orig = engine.monitor

        def monitor(check_rate=False):
            if engine.progress.dwells_done == 2 and ticks["paused"] == 0 and not engine.paused:
                engine.pause()
                ticks["paused"] = 1
            elif engine.paused:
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


@pytest.mark.slow
def test_resume_after_abort_keeps_every_dwell_exactly_once(tmp_path):
    runs = tmp_path / "runs"
    proc = subprocess.Popen(
        bench_cmd() + ["run", str(SMOKE), "--sim", "--runs", str(runs), "--name", "r", "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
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
    out = subprocess.run(
        bench_cmd() + ["resume", str(runs / "r"), "--quiet"], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    store = RunStore.open(runs / "r")
    dwells = store.dwells()
    assert store.meta("status") == "completed"
    assert len(dwells) == 10 and len({d.step for d in dwells}) == 10
    for step, raw in kept.items():  # dwells recorded before the interrupt are kept as they were
        assert store.samples(step)[1].tobytes() == raw
    assert any(e["kind"] == "resoak" for e in store.events()) or min(kept) > 100
    store.close()


# -- interlocks, pause, comm loss (issue 12, items 6–8) ------------------------------------------

PAUSE = {"policy": {"interlock_action": "pause", "pause_timeout": 900.0}, "interlocks": {"comm_loss": 30.0}}


def _unplug_chamber(at_s: float, seconds: float):
    from drivers.faults import FaultEvent

    def arm(engine, sim):
        sim.faults.events.append(FaultEvent("unplugged_chamber", at_s, seconds))
        sim.faults.events.sort(key=lambda e: e.at_s)

    return arm


def _events(store, kind):
    return [e for e in store.events() if e["kind"] == kind]


@pytest.mark.slow
def test_pause_interlock_holds_a_soak_until_the_chamber_answers_then_redoes_the_soak(tmp_path):
    # the first soak runs from 330 s to 450 s; the chamber is cut off from 340 s for 200 s
    status, store, state, engine = run_smoke(tmp_path, "p", before=_unplug_chamber(340.0, 200.0), settings=PAUSE)
    assert status == "completed", store.meta("status_message")
    trip = _events(store, "interlock")
    assert len(trip) == 1 and trip[0]["context"]["action"] == "pause" and trip[0]["step"] == 1
    assert "comm loss: chamber" in trip[0]["message"]
    clear = _events(store, "interlock_clear")
    assert len(clear) == 1 and clear[0]["t_bench"] >= 540.0  # held until the chamber came back, not at once
    redo = _events(store, "redo")
    assert [e["step"] for e in redo] == [1]
    soak_end = next(e for e in _events(store, "step_end") if e["step"] == 1)
    assert soak_end["t_bench"] >= clear[0]["t_bench"] + 120.0 - 1e-6  # the whole 2-min soak done again
    assert len(store.dwells()) == 10 and engine.interlock_trips == 1
    assert_safe(state)


@pytest.mark.slow
def test_pause_interlock_in_a_dwell_holds_then_measures_the_dwell_again(tmp_path):
    # dwells of the first stage run from 450 s to 580 s
    status, store, state, _ = run_smoke(tmp_path, "d", before=_unplug_chamber(470.0, 150.0), settings=PAUSE)
    assert status == "completed", store.meta("status_message")
    clear = _events(store, "interlock_clear")
    assert len(clear) == 1 and clear[0]["t_bench"] >= 620.0
    trip = _events(store, "interlock")[0]
    assert clear[0]["t_bench"] - trip["t_bench"] >= 100.0  # a hold, not an immediate retry
    dwells = store.dwells()
    assert len(dwells) == 10 and len({d.step for d in dwells}) == 10  # each dwell stored once
    redone = next(d for d in dwells if d.step == trip["step"])
    assert redone.t_command >= clear[0]["t_bench"]  # measured after the hold, from its rate command on
    assert_safe(state)


@pytest.mark.slow
def test_pause_that_does_not_clear_within_pause_timeout_aborts_with_the_reason(tmp_path):
    settings = {"policy": {"interlock_action": "pause", "pause_timeout": 300.0}, "interlocks": {"comm_loss": 30.0}}
    # cut off from 470 s to 850 s: trips at 540 s (the next monitor tick past the limit), still silent when the
    # hold ends at 840 s, back in time for the safe state's read-back
    status, store, state, _ = run_smoke(tmp_path, "t", before=_unplug_chamber(470.0, 380.0), settings=settings)
    assert status == "aborted"
    message = store.meta("status_message")
    assert "comm loss: chamber" in message and "pause timeout (300 s)" in message
    held = _events(store, "interlock")
    assert held[-1]["t_bench"] - held[0]["t_bench"] >= 300.0 - 1e-6
    assert not any(state["dut_powered"]) and abs(state["table_rate_dps"]) < 1e-6


@pytest.mark.slow
def test_an_installed_interlock_with_action_redo_redoes_the_step(tmp_path):
    from bench.control.engine import Interlock, Trip
    from bench.core.states import InterlockAction

    class OnceAtThirdDwell(Interlock):
        name = "test_once"

        def __init__(self):
            super().__init__(InterlockAction.REDO)
            self.fired = False

        def check(self, r):
            if r.block is not None and not self.fired and engine_ref[0].progress.dwells_done == 2:
                self.fired = True
                return Trip(self, "a test condition")
            return None

    engine_ref = []

    def arm(engine, sim):
        engine_ref.append(engine)
        engine.install(OnceAtThirdDwell())

    status, store, _state, _ = run_smoke(tmp_path, "r", before=arm)
    assert status == "completed"
    trip = _events(store, "interlock")
    assert len(trip) == 1 and trip[0]["context"] == {"action": "redo", "interlock": "test_once"}
    assert [e["step"] for e in _events(store, "redo")] == [trip[0]["step"]]
    dwells = store.dwells()
    assert len(dwells) == 10 and [d.attempt for d in dwells if d.step == trip[0]["step"]] == [1]


@pytest.mark.slow
def test_daq_command_failures_are_retried_through_comm_loss_and_logged(tmp_path):
    """Item 6: 'daq: STOP failed after 4 attempts' must not end a run: the engine retries, the log shows each try."""
    from drivers.faults import FaultEvent

    def arm(engine, sim):
        # STOP (580 s) goes unanswered six times: more than the driver's four attempts
        sim.faults.events.append(FaultEvent("daq_no_reply", 575.0, None, 6))
        sim.faults.events.sort(key=lambda e: e.at_s)

    status, store, state, engine = run_smoke(tmp_path, "q", before=arm, bench_overrides={"daq": {"timeout": "0.1 s"}})
    assert status == "completed", store.meta("status_message")
    daq_faults = [e for e in _events(store, "fault") if e["context"].get("fault") == "daq_comm"]
    assert len(daq_faults) >= 6 and all("no reply" in e["message"] for e in daq_faults)
    assert [e["context"]["instrument"] for e in _events(store, "comm_loss")] == ["daq"]
    assert [e["context"]["instrument"] for e in _events(store, "comm_restored")] == ["daq"]
    assert engine.faults >= 6
    assert_safe(state)


def test_an_unplugged_serial_instrument_trips_the_comm_loss_interlock_not_an_internal_error(tmp_path):
    """Item 7: the table's port vanishes mid-dwell (EIO); the run aborts through the comm-loss interlock."""

    def arm(engine, sim):
        orig = engine.monitor

        def monitor(check_rate=False):
            if engine.progress.dwells_done == 2 and sim.table.endpoint is not None and check_rate:
                sim.table.endpoint.close()  # the USB adapter is gone: the port answers EIO
                sim.table.endpoint = None
            return orig(check_rate)

        engine.monitor = monitor

    status, store, state, _ = run_smoke(
        tmp_path,
        "u",
        before=arm,
        settings={"interlocks": {"comm_loss": 30.0}},
        bench_overrides={"rate_table": {"timeout": "0.1 s"}},
    )
    # the table cannot be read back, so the safe state is not verified: an alarm, over the interlock's abort
    assert status == "unsafe" and store.meta("status_before_alarm") == "aborted"
    message = store.meta("status_message")
    assert "comm loss: rate table silent" in message and "internal error" not in message
    assert not list(_events(store, "error"))
    port_faults = [e for e in _events(store, "fault") if e["context"].get("fault") == "table_port"]
    assert port_faults  # each failed attempt on the lost port is in the log
    assert not any(state["dut_powered"])


def test_every_step_class_has_one_handler():
    import typing

    from bench.config.procedure import Step
    from bench.control.steps import REGISTRY, handler_for

    classes = typing.get_args(Step)
    assert set(REGISTRY) == set(classes)
    plan = load_procedure(SMOKE)
    assert {type(handler_for(s)).__name__ for s in plan.steps} == {f"{c.__name__}Handler" for c in classes}


@pytest.mark.slow
def test_bench_sim_killed_mid_run_aborts_through_comm_loss_and_resume_on_other_instruments_is_refused(tmp_path):
    """Item 7 end to end: the instruments vanish (kill -9 of `bench sim`); another `bench sim` (other serial
    numbers) is not the run's bench: `bench resume RUN --bench NEW.yaml` refuses it (exit 3: the run is still
    an alarm) and the store keeps the identities the run started on."""

    def start_sim(path):
        p = subprocess.Popen(
            bench_cmd() + ["sim", "--speed", "100", "--write-bench", str(path)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        json.loads(p.stdout.readline())
        return p

    proc_file = tmp_path / "p.yaml"
    proc_file.write_text(SMOKE.read_text().replace("return_to_c: 25", "return_to_c: 25\ninterlocks: {comm_loss: 60 s}"))
    a_yaml, b_yaml = tmp_path / "a.yaml", tmp_path / "b.yaml"
    sim_a = start_sim(a_yaml)
    sim_b = None
    runs = tmp_path / "runs"
    try:
        ctl = subprocess.Popen(
            bench_cmd()
            + [
                "run",
                str(proc_file),
                "--bench",
                str(a_yaml),
                "--time-scale",
                "100",
                "--runs",
                str(runs),
                "--name",
                "hw",
                "--quiet",
                "--no-guard",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        store_file = runs / "hw" / "run.sqlite"
        deadline = time.monotonic() + 60
        from tests.conftest import store_query

        while time.monotonic() < deadline:
            if store_file.exists() and (store_query(runs / "hw", "SELECT COUNT(*) FROM dwells") or [[0]])[0][0] >= 2:
                break
            time.sleep(0.2)
        sim_a.kill()
        sim_a.wait(10)
        _out, err = ctl.communicate(timeout=120)
        assert ctl.returncode == 3, err  # nothing answers, so the safe state cannot be verified: the alarm
        store = RunStore.open(runs / "hw")
        try:
            started_on = store.meta("instruments")
            n_events = len(store.events())
            assert store.meta("status") == "unsafe" and store.meta("status_before_alarm") == "aborted"
            assert "comm loss:" in store.meta("status_message"), store.meta("status_message")
            assert not store.events("error")
        finally:
            store.close()
        sim_b = start_sim(b_yaml)
        r = subprocess.run(
            bench_cmd()
            + ["resume", str(runs / "hw"), "--bench", str(b_yaml), "--time-scale", "100", "--quiet", "--no-guard"],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 3, r.stderr  # refused, and the run is still an alarm: exit 3 (docs/run-store.md)
        assert "rate_table" in r.stderr and "nothing was sent" in r.stderr and "ALARM:" in r.stderr
        store = RunStore.open(runs / "hw")
        try:
            assert started_on["rate_table"].split("sn=")[1] in r.stderr  # both identities named
            assert store.meta("instruments") == started_on  # the originals stay
            assert len(store.events()) == n_events and store.meta("status") == "unsafe"  # the refusal wrote nothing
            assert store.meta("bench_config")["daq"]["port"] == yaml.safe_load(a_yaml.read_text())["daq"]["port"]
        finally:
            store.close()
    finally:
        for p in (sim_a, sim_b):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
                p.wait(10)


@pytest.mark.slow
def test_the_run_summary_counts_every_fault_lost_frame_and_redo(tmp_path):
    cfg = tmp_path / "sim.yaml"
    cfg.write_text(
        yaml.safe_dump(
            {
                "faults": {
                    "events": [
                        {"at": "460 s", "kind": "lost_frames", "count": 40},
                        {"at": "1 s", "kind": "modbus_exception", "count": 2},
                    ]
                }
            }
        )
    )
    out = subprocess.run(
        bench_cmd()
        + [
            "run",
            str(SMOKE),
            "--sim",
            "--sim-config",
            str(cfg),
            "--runs",
            str(tmp_path / "runs"),
            "--name",
            "c",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    store = RunStore.open(tmp_path / "runs" / "c")
    try:
        assert result["comm_faults"] == len(store.events("fault")) >= 2
        assert result["lost_frames"] >= 40  # the re-measured attempt's losses count too, not only the stored ones
        assert result["redos"] == len(store.events("redo")) >= 1
        assert result["interlock_trips"] == 0
    finally:
        store.close()


@pytest.mark.slow
def test_resume_with_a_new_bench_config_is_refused_for_a_dry_run(tmp_path):
    runs = tmp_path / "runs"
    r = subprocess.run(
        bench_cmd() + ["run", str(SMOKE), "--sim", "--runs", str(runs), "--name", "d", "--quiet"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    db = runs / "d" / "run.sqlite"
    import sqlite3

    con = sqlite3.connect(db)
    con.execute("UPDATE meta SET value = ? WHERE key = 'status'", (json.dumps("aborted"),))
    con.commit()
    con.close()
    before = db.read_bytes()
    other = tmp_path / "other.yaml"
    other.write_text("name: x\n")
    r = subprocess.run(
        bench_cmd() + ["resume", str(runs / "d"), "--bench", str(other), "--quiet"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "--bench" in r.stderr and "dry run" in r.stderr
    assert db.read_bytes() == before  # refused before anything was written


def test_a_lost_pty_is_never_reopened_a_device_node_is(tmp_path):
    import os

    from drivers.serialport import may_reopen

    master, slave = os.openpty()
    try:
        assert not may_reopen(os.ttyname(slave))  # its number goes to the next program that asks
    finally:
        os.close(master)
        os.close(slave)
    link = tmp_path / "ttyLINK"
    link.symlink_to("/dev/pts/7")
    assert not may_reopen(str(link))  # a symlink to a pty is a pty
    assert may_reopen("/dev/ttyUSB0") and may_reopen("/dev/serial/by-id/usb-FTDI_FT232R-if00-port0")
    assert may_reopen("socket://192.168.1.20:4001") and not may_reopen("loop://")


@pytest.mark.slow
def test_a_hold_does_not_hide_a_condition_that_aborts(tmp_path):
    from bench.control.engine import Interlock, Trip
    from bench.core.states import InterlockAction

    class ChamberTooWarmWhileHeld(Interlock):
        name = "test_abort_while_held"

        def __init__(self):
            super().__init__(InterlockAction.ABORT)

        def check(self, r):
            held = engine_ref[0].progress.state == "held"
            return Trip(self, "a condition that aborts") if held and r.chamber_c is not None else None

    engine_ref = []

    def arm(engine, sim):
        engine_ref.append(engine)
        engine.install(ChamberTooWarmWhileHeld())
        _unplug_chamber(470.0, 150.0)(engine, sim)

    status, store, _state, _ = run_smoke(tmp_path, "h", before=arm, settings=PAUSE)
    assert status == "aborted" and store.meta("status_message") == "a condition that aborts"
    assert not store.events("interlock_clear")


def _silent_daq(at_s: float):
    from drivers.faults import FaultEvent

    def arm(engine, sim):
        sim.faults.events.append(FaultEvent("silent_daq", at_s, 1e9))
        sim.faults.events.sort(key=lambda e: e.at_s)

    return arm


@pytest.mark.parametrize("comm_loss", [30.0, 3600.0])
@pytest.mark.slow
def test_a_daq_that_goes_silent_ends_the_run_through_the_safe_state(tmp_path, comm_loss):
    """The DAQ answers its commands but delivers no frame from 470 s on (dwells of stage 1 run 450-580 s).

    A short time-out trips the comm-loss interlock; a long one still ends the run once a dwell has
    lost all its frames in every re-measurement. Either way within a bounded bench time, counted.
    """
    status, store, state, engine = run_smoke(
        tmp_path,
        f"s{comm_loss:.0f}",
        before=_silent_daq(470.0),
        settings={"interlocks": {"comm_loss": comm_loss}},
        bench_overrides={"daq": {"timeout": "0.2 s"}},
    )  # each empty collect waits it
    assert status == "aborted", store.meta("status_message")
    message = store.meta("status_message")
    if comm_loss < 100:
        assert "comm loss: daq stream silent" in message
    else:
        assert "all" in message and "frames lost" in message
    assert store.meta("t_bench_end") < 470.0 + min(comm_loss, 3 * 40.0) + 60.0  # no run going on for hours
    assert engine.faults >= 1 and engine.interlock_trips == 1
    assert [e for e in _events(store, "fault") if e["context"].get("fault") == "daq_stream_silent"]
    assert all(d.n_samples > 0 for d in store.dwells())  # no empty dwell stored as a measurement
    assert_safe(state)


def test_resumed_instruments_must_be_the_run_s_own_by_model_and_serial():
    from bench.control.instruments import IdentityMismatch, check_same_instruments

    started = {
        "chamber": "watlow_f4 unit 1 at tcp://127.0.0.1:5020 decimals=1",
        "daq": "SIMDAQ-2CH,protocol=2,sn=7-2",
        "rate_table": "SIM-RATE-TABLE 1-axis,fw=1.0,sn=7-1",
    }
    moved = {
        "chamber": "watlow_f4 unit 1 at tcp://127.0.0.1:6020 decimals=1",
        "daq": "SIMDAQ-2CH,protocol=2,sn=7-2",
        "rate_table": "SIM-RATE-TABLE 1-axis,fw=1.1,sn=7-1",
    }
    check_same_instruments(started, moved)  # other ports, newer firmware: the same instruments
    with pytest.raises(IdentityMismatch) as exc:
        check_same_instruments(started, {**moved, "daq": "SIMDAQ-2CH,protocol=2,sn=9-2"})
    assert exc.value.instrument == "daq" and "sn=9-2" in str(exc.value) and "sn=7-2" in str(exc.value)


@pytest.mark.slow
def test_the_start_stops_a_stream_power_and_table_left_running_by_a_dead_controller(tmp_path):
    """A controller killed without its guardian (or a power cut of the PC) leaves the DAQ streaming, the DUT
    powered and the table turning: the engine's start reads them back and brings them to rest before it
    configures anything (a streaming box refuses SET_RATE as busy)."""

    def left_running(engine, sim):
        daq, table = engine.inst.daq, engine.inst.table
        daq.set_sample_rate(50)
        daq.power((1,))
        daq.start()
        table.servo(True)
        table.set_acceleration(20)
        table.run(30.0)
        engine.clock.sleep(5.0)
        assert sim.state()["daq_streaming"] and abs(sim.state()["table_rate_dps"]) > 5

    status, store, state, _ = run_smoke(tmp_path, "left", before=left_running)
    assert status == "completed", store.meta("status_message")
    known = store.events("known_state")
    assert [e["message"].split()[0] for e in known] == ["daq", "rate"], known
    assert known[0]["context"]["streaming"] and known[0]["context"]["powered"] == [1]
    assert len(store.dwells()) == 10 and all(d.sample_rate_hz == 10 for d in store.dwells())
    assert_safe(state)


@pytest.mark.slow
def test_the_start_sends_nothing_more_to_instruments_already_at_rest(tmp_path):
    status, store, _, _ = run_smoke(tmp_path, "rest")
    assert status == "completed" and not store.events("known_state")


def test_a_resumes_re_soak_shows_the_dwells_already_stored_and_the_step_it_resumes_at(tmp_path):
    """Issue 22: during the re-soak the panel showed "0.0 %, step 1/23, dwells 0/10" with dwells stored."""

    def arm(engine, sim):
        orig = engine.monitor

        def monitor(check_rate=False):
            if engine.progress.dwells_done == 3 and check_rate:
                engine.request_abort()
            return orig(check_rate)

        engine.monitor = monitor

    status, store, _, _ = run_smoke(tmp_path, "r", before=arm)
    assert status == "aborted" and len(store.dwells()) == 3
    last_t = max(e["t_bench"] for e in store.events())
    store.close()
    store = RunStore.open(tmp_path / "r")
    clock = VirtualClock(start=last_t + 1800.0)
    sim = SimulatedBench(load_sim_config(None), clock)
    bench = bench_from_dict(sim.bench_config())
    inst = open_instruments(bench, clock, lambda k, m: None)
    engine = Engine(load_procedure(SMOKE), bench, clock, store, inst)
    done = store.steps_done()
    resumed_at = min(s.index for s in engine.plan.steps if s.index not in done)
    seen = []
    wait = engine.wait

    def watched(seconds, phase, *a, **k):
        if phase == "re-soak":
            p = engine.progress
            seen.append((p.dwells_done, p.dwells_total, p.step))
        return wait(seconds, phase, *a, **k)

    engine.wait = watched
    try:
        assert engine.run() == "completed"
    finally:
        inst.close()
        sim.close()
    assert seen == [(3, 10, resumed_at)], seen
    assert engine.progress.dwells_done == 10
    store.close()
