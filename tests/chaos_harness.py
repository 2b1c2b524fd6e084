"""Chaos harness: a dry-run campaign under injected faults and repeated kill -9, resumed each time.

Used by tests/test_chaos.py (a campaign CI can afford) and benchmarks/chaos.py (the full paper
campaign). The controller runs as a real process paced on the wall clock, so that it can be killed
at random moments; every segment after an abort or a kill is continued with `bench resume`.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from bench.data.store import RunStore
from tests.conftest import bench_cmd, store_query, stored_dwell_digests

# scheduled faults, one of each kind that random transients do not cover, as fractions of the
# campaign; the kills come at KILL_AT, away from them (a resume starts a minute after the last
# record, and what was scheduled in that minute is lost with the killed process)
SCHEDULED = [
    ("daq_bad_crc", 0.06, None, 2),
    ("daq_no_reply", 0.10, None, 1),
    ("modbus_timeout", 0.30, None, 1),
    ("unplugged_chamber", 0.36, 60.0, 1),
    ("lost_frames", 0.42, None, 40),
    ("table_trip", 0.58, None, 1),
    ("stuck_temp_sensor", 0.64, None, 1),
    ("silent_daq", 0.70, 4.0, 1),
    ("cooling_failure", 0.86, None, 1),
    ("serial_no_reply", 0.92, None, 1),
]
KILL_AT = (0.2, 0.5, 0.78)


@dataclass
class ChaosReport:
    status: str
    kills: int
    aborts: int
    segments: int
    faults_injected: dict
    fault_events: int
    dwells: int
    dwells_expected: int
    dwells_redone: int
    samples_lost_from_store: int
    frames_lost_on_the_wire: int
    unsafe_after_abort: list = field(default_factory=list)
    coefficient_z_max: float = float("nan")
    wall_s: float = 0.0

    def lines(self) -> list[str]:
        kinds = ", ".join(f"{k} {v}" for k, v in sorted(self.faults_injected.items()))
        return [
            f"status {self.status}; {self.segments} segments; {self.kills} kill -9; {self.aborts} aborts (interlocks)",
            (
                f"faults injected: {sum(self.faults_injected.values())} ({kinds}); "
                f"fault events logged: {self.fault_events}"
            ),
            (
                f"dwells: {self.dwells} of {self.dwells_expected}, each exactly once; "
                f"redone or re-measured: {self.dwells_redone}"
            ),
            f"samples of completed dwells lost from the store: {self.samples_lost_from_store}; frames lost on the wire "
            f"(counted per dwell, never filled): {self.frames_lost_on_the_wire}",
            f"unsafe states after an abort: {len(self.unsafe_after_abort)}",
            f"fitted d vs fault-free run of the same seed: max |Δ|/σ = {self.coefficient_z_max:.2f}",
            f"wall time {self.wall_s:.0f} s",
        ]


def sim_config(seed: int, fault_rate: float, horizon_h: float, with_faults: bool = True) -> dict:
    cfg: dict = {"seed": seed}
    if with_faults:
        events = [
            {"at": f"{f * horizon_h:.4f} h", "kind": k, "count": c, **({"duration": f"{d} s"} if d else {})}
            for k, f, d, c in SCHEDULED
        ]
        cfg["faults"] = {"random_rate_per_h": fault_rate, "events": events, "seed": seed + 1}
    return cfg


def _bench_time(run: Path) -> float:
    rows = store_query(run, "SELECT MAX(t) FROM monitor")
    return float(rows[0][0]) if rows and rows[0][0] is not None else 0.0


def run_chaos(
    tmp: Path,
    procedure: str,
    *,
    seed: int = 5,
    fault_rate: float = 30.0,
    time_scale: float = 600.0,
    max_segments: int = 30,
    compare: bool = True,
) -> ChaosReport:
    """Run ``procedure`` (YAML text) to completion through faults, aborts and a kill -9 at each KILL_AT."""
    import json

    t_wall = time.monotonic()
    proc = tmp / "chaos.yaml"
    proc.write_text(procedure)
    plan = subprocess.run(bench_cmd() + ["plan", str(proc), "--json"], capture_output=True, text=True, check=True)
    duration_s = json.loads(plan.stdout)["estimated_duration_s"]
    cfg = tmp / "chaos-sim.yaml"
    cfg.write_text(yaml.safe_dump(sim_config(seed, fault_rate, duration_s / 3600)))
    runs = tmp / "runs"
    run = runs / "chaos"
    kills_done = aborts = segments = 0
    kept: dict[int, str] = {}
    status = None
    kill_points = [f * duration_s for f in KILL_AT]
    while segments < max_segments:
        segments += 1
        if segments == 1:
            args = ["run", str(proc), "--sim", "--sim-config", str(cfg), "--runs", str(runs), "--name", "chaos"]
        else:
            args = ["resume", str(run)]
        p = subprocess.Popen(
            bench_cmd() + args + ["--quiet", "--time-scale", str(time_scale)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        kill_at = kill_points[kills_done] if kills_done < len(kill_points) else None
        while p.poll() is None:
            if kill_at is not None and _bench_time(run) >= kill_at:
                os.kill(p.pid, signal.SIGKILL)
                p.wait(10)
                kills_done += 1
                break
            time.sleep(0.01)
        p.stderr.close()
        # what was stored before this segment must still be there, unchanged
        now = stored_dwell_digests(run)
        for step, digest in kept.items():
            if now.get(step) != digest:
                raise AssertionError(f"dwell {step} changed or vanished after segment {segments}")
        kept = now
        store = RunStore.open(run)
        try:
            status = store.meta("status")
        finally:
            store.close()
        if p.returncode == -signal.SIGKILL:
            continue
        if status == "completed":
            break
        aborts += 1
    return _report(run, proc, cfg, tmp, status, kills_done, aborts, segments, compare, seed, time.monotonic() - t_wall)


def _report(
    run: Path, proc: Path, cfg: Path, tmp: Path, status, kills, aborts, segments, compare, seed, wall
) -> ChaosReport:
    from bench.config.procedure import load_procedure

    plan = load_procedure(proc)
    store = RunStore.open(run)
    try:
        events = store.events()
        dwells = store.dwells()
        unsafe = []
        for e in events:
            if e["kind"] == "sim_state" and e["context"].get("status") != "completed":
                c = e["context"]
                safe_sp = store.meta("bench_config")["chamber"]["safe_setpoint_c"]
                # at rest as the safe state's read-back defines it: bench time does not run on after the
                # safe state, so a table braking through its last few m°/s is stopped, not turning
                at_rest = abs(c["table_rate_dps"]) <= plan.settings["table"]["rate_tolerance_dps"]
                if not at_rest or c["table_servo"] or any(c["dut_powered"]) or c["chamber_setpoint_c"] != safe_sp:
                    unsafe.append(c)
        lost_wire = sum(d.lost_frames for d in dwells)
        short = sum(max((d.seq_to - d.seq_from + 1) - d.lost_frames - d.n_samples, 0) for d in dwells)
        report = ChaosReport(
            status=status,
            kills=kills,
            aborts=aborts,
            segments=segments,
            faults_injected=dict(store.meta("faults_injected") or {}),
            fault_events=sum(1 for e in events if e["kind"] == "fault"),
            dwells=len({d.step for d in dwells}),
            dwells_expected=len(plan.recorded_dwells),
            dwells_redone=sum(1 for e in events if e["kind"] in ("redo", "remeasure")) + kills + aborts,
            samples_lost_from_store=short,
            frames_lost_on_the_wire=lost_wire,
            unsafe_after_abort=unsafe,
            wall_s=wall,
        )
    finally:
        store.close()
    if compare:
        clean = tmp / "clean-sim.yaml"
        clean.write_text(yaml.safe_dump(sim_config(seed, 0.0, 1.0, with_faults=False)))
        subprocess.run(
            bench_cmd()
            + [
                "run",
                str(proc),
                "--sim",
                "--sim-config",
                str(clean),
                "--runs",
                str(tmp / "runs"),
                "--name",
                "clean",
                "--quiet",
            ],
            check=True,
            capture_output=True,
        )
        report.coefficient_z_max = _coefficient_z(run, tmp / "runs" / "clean")
    report.wall_s = wall
    return report


def _coefficient_z(a: Path, b: Path) -> float:
    from bench.analysis import models as M
    from bench.analysis.pipeline import analyse

    da, sa, _ = M.d_matrix(analyse(a, dut=1).combined)
    db, sb, _ = M.d_matrix(analyse(b, dut=1).combined)
    return float(np.max(np.abs(da - db) / np.sqrt(sa**2 + sb**2)))
