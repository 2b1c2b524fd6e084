"""Paced runs against the unpaced run: same procedure and seed, compared schedule and dwell data.

    python benchmarks/pacing.py RUN_A RUN_B          # compare two existing run stores
    python benchmarks/pacing.py --run PROC --scales 600 3000 [--seed N] [--fault-rate F] [--runs DIR]

The schedule of a run is every step's start and end on the bench clock and, per dwell, the
command, at-rate, dwell-start and end times and the samples stored. The project promises the same
run store at any ``--time-scale``; this reports how far two runs are from that (in samples of
the stream) and whether their dwell samples are identical.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.data.store import RunStore  # noqa: E402


def schedule(run_dir: str | Path) -> dict:
    """Step start/end times and per-dwell timing and sample counts of one run store."""
    store = RunStore.open(run_dir)
    try:
        steps: dict[int, list[float]] = {}
        for e in store.events():
            if e["kind"] in ("step_start", "step_end") and e["step"] is not None:
                steps.setdefault(e["step"], [float("nan"), float("nan")])[e["kind"] == "step_end"] = e["t_bench"]
        dwells = []
        for rec, seq, raw, status in store.iter_samples():
            dwells.append(
                {
                    "step": rec.step,
                    "t_command": rec.t_command,
                    "t_at_rate": rec.t_at_rate,
                    "t_dwell_start": rec.t_dwell_start,
                    "t_end": rec.t_end,
                    "n": rec.n_samples,
                    "lost": rec.lost_frames,
                    "attempt": rec.attempt,
                    "rate_hz": rec.sample_rate_hz,
                    "stream_t0": rec.stream_t0,
                    "data": (seq, raw, status),
                }
            )
        return {
            "steps": steps,
            "dwells": dwells,
            "bench_s": store.meta("t_bench_end"),
            "status": store.meta("status"),
            "wall_s": store.meta("wall_s"),
        }
    finally:
        store.close()


def compare(a: dict, b: dict) -> dict:
    """How far run ``b``'s schedule is from run ``a``'s (seconds and samples) and whether the data match."""
    rate = a["dwells"][0]["rate_hz"] if a["dwells"] else 10.0
    common = sorted(set(a["steps"]) & set(b["steps"]))
    step_dt = [abs(b["steps"][s][i] - a["steps"][s][i]) for s in common for i in (0, 1)]
    da = {d["step"]: d for d in a["dwells"]}
    db = {d["step"]: d for d in b["dwells"]}
    both = sorted(set(da) & set(db))
    keys = ("t_command", "t_at_rate", "t_dwell_start", "t_end")
    dwell_dt = [abs(db[s][k] - da[s][k]) for s in both for k in keys]
    settle = [
        (db[s]["t_dwell_start"] - db[s]["t_at_rate"]) - (da[s]["t_dwell_start"] - da[s]["t_at_rate"]) for s in both
    ]
    dwell = [(db[s]["t_end"] - db[s]["t_dwell_start"]) - (da[s]["t_end"] - da[s]["t_dwell_start"]) for s in both]
    dn = [db[s]["n"] - da[s]["n"] for s in both]
    same_data = all(
        len(da[s]["data"]) == len(db[s]["data"])
        and all(np.array_equal(x, y) for x, y in zip(da[s]["data"], db[s]["data"], strict=True))
        for s in both
    )
    return {
        "bench_h": (a["bench_s"] / 3600, b["bench_s"] / 3600),
        "status": (a["status"], b["status"]),
        "steps": (len(a["steps"]), len(b["steps"])),
        "dwells": (len(da), len(db)),
        "max_step_dt_s": max(step_dt, default=0.0),
        "max_dwell_dt_s": max(dwell_dt, default=0.0),
        "max_step_dt_samples": max(step_dt, default=0.0) * rate,
        "settle_diff_s": (min(settle, default=0.0), max(settle, default=0.0)),
        "dwell_diff_s": (min(dwell, default=0.0), max(dwell, default=0.0)),
        "samples_per_dwell_diff": (min(dn, default=0), max(dn, default=0)),
        "samples_per_dwell": (sorted({d["n"] for d in b["dwells"]})[:3], sorted({d["n"] for d in b["dwells"]})[-3:]),
        "lost": (sum(d["lost"] for d in a["dwells"]), sum(d["lost"] for d in b["dwells"])),
        "redone": (sum(d["attempt"] > 0 for d in a["dwells"]), sum(d["attempt"] > 0 for d in b["dwells"])),
        "dwell_data_identical": same_data and set(da) == set(db),
        "wall_s": (a["wall_s"], b["wall_s"]),
    }


def run(
    procedure: str,
    runs: Path,
    name: str,
    scale: float | None,
    seed: int | None,
    timeout_s: float,
    fault_rate: float | None = None,
) -> Path:
    cmd = [
        sys.executable,
        "-m",
        "bench.cli",
        "run",
        procedure,
        "--sim",
        "--runs",
        str(runs),
        "--name",
        name,
        "--replace",
        "--quiet",
    ]
    if scale is not None:
        cmd += ["--time-scale", str(scale)]
    if seed is not None:
        cmd += ["--seed", str(seed)]
    if fault_rate:
        cmd += ["--fault-rate", str(fault_rate)]
    t0 = time.monotonic()
    subprocess.run(cmd, check=False, timeout=timeout_s)
    print(f"{name}: {time.monotonic() - t0:.1f} s wall", file=sys.stderr)
    return runs / name


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs_to_compare", nargs="*")
    ap.add_argument("--run", help="procedure to run unpaced and at each --scales")
    ap.add_argument("--scales", nargs="+", type=float, default=[600.0, 3000.0])
    ap.add_argument("--seed", type=int)
    ap.add_argument("--fault-rate", type=float, help="random transient faults per hour, in every run")
    ap.add_argument("--runs", default="/tmp/pacing-runs")
    ap.add_argument("--timeout", type=float, default=1800.0, help="wall seconds allowed per run")
    args = ap.parse_args(argv)
    if args.run:
        runs = Path(args.runs)
        base = run(args.run, runs, "unpaced", None, args.seed, args.timeout, args.fault_rate)
        paths = [base] + [
            run(args.run, runs, f"x{s:g}", s, args.seed, args.timeout, args.fault_rate) for s in args.scales
        ]
    else:
        paths = [Path(p) for p in args.runs_to_compare]
    ref = schedule(paths[0])
    for p in paths[1:]:
        print(json.dumps({"a": str(paths[0]), "b": str(p), **compare(ref, schedule(p))}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
