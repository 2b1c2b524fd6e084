"""The full paper campaign under random faults, one uninterrupted `bench run` per seed (issue 12).

Goal: at `--fault-rate 30` the campaign completes for every seed; at `--fault-rate 100`, paced on
the wall clock, a run either completes or ends through the comm-loss interlock with a clear reason.

Usage: python benchmarks/fault_campaigns.py [--rate 30] [--seeds 1 2 3 4 5] [--time-scale X] [--workers 2]
Prints one line per seed: status, bench hours, dwells, faults retried, frames lost, interlock trips,
redone steps, wall seconds, and the status message when it did not complete.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.conftest import bench_cmd  # noqa: E402


def one(runs: Path, seed: int, rate: float, time_scale: float | None, procedure: Path) -> dict:
    args = bench_cmd() + [
        "run",
        str(procedure),
        "--sim",
        "--fault-rate",
        str(rate),
        "--seed",
        str(seed),
        "--runs",
        str(runs),
        "--name",
        f"s{seed}",
        "--json",
    ]
    if time_scale:
        args += ["--time-scale", str(time_scale)]
    t0 = time.monotonic()
    p = subprocess.run(args, capture_output=True, text=True, timeout=3600)
    result = {"seed": seed, "exit": p.returncode, "wall_s": time.monotonic() - t0}
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith('{"type": "result"')]
    if lines:
        result.update(json.loads(lines[-1]))
    else:
        result["status"] = "no result"
        result["message"] = p.stderr.strip().splitlines()[-1] if p.stderr.strip() else ""
    return result


def line(r: dict) -> str:
    text = (
        f"seed {r['seed']}: {r['status']} (exit {r['exit']}), {r.get('bench_time_s', 0) / 3600:.2f} h bench, "
        f"{r.get('dwells', 0)} dwells, {r.get('comm_faults', '?')} faults retried, {r.get('lost_frames', '?')} frames "
        f"lost, {r.get('interlock_trips', '?')} interlock trips, {r.get('redos', '?')} redone, "
        f"{r['wall_s']:.0f} s wall"
    )
    if r["status"] != "completed" and r.get("message"):
        text += f"\n    {r['message']}"
    return text


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--time-scale", type=float, default=None)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--procedure", default=str(ROOT / "procedures" / "paper-2014.yaml"))
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d, ThreadPoolExecutor(a.workers) as pool:
        futures = [pool.submit(one, Path(d), s, a.rate, a.time_scale, Path(a.procedure)) for s in a.seeds]
        results = [f.result() for f in futures]
    print(
        f"paper campaign, --fault-rate {a.rate:g}"
        + (f", --time-scale {a.time_scale:g}" if a.time_scale else ", virtual clock")
    )
    for r in results:
        print(line(r))
    done = sum(r["status"] == "completed" for r in results)
    print(f"completed: {done} of {len(results)}")


if __name__ == "__main__":
    main()
