"""A production fixture's goals (issue 13): a 16-DUT paper campaign dry run takes at most 3× the 1-DUT
dry run's wall time, and fitting and reporting all 16 DUTs takes at most 30 s on this 2-core machine.

`python benchmarks/fixture.py` (or `make bench`, which includes it) runs `procedures/paper-2014.yaml`
(one DUT) and `procedures/lot-16.yaml` (the same campaign, 16 DUTs) as dry runs through the CLI,
then `bench report` of the 16-DUT run (16 reports in parallel processes and the lot summary), and
`bench diagnose` of that run, as a run store and as its exported recording CSV, for one DUT
(`--dut 1`) and for all 16 (`--dut all`: the input read once, the DUTs diagnosed in worker
processes; goal: at most 3× one DUT's time, issue 19 item 8). Wall
times are of the whole command, interpreter start included; the machine's load average is printed
with them, since other work on the same two cores slows every figure.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RATIO_GOAL = 3.0
REPORT_GOAL_S = 30.0
DIAGNOSE_RATIO_GOAL = 3.0


def _cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _bench(*args: str) -> tuple[float, float, str]:
    """(wall s, CPU s of the command and its worker processes, stdout) of one `bench` command."""
    t0, c0 = time.perf_counter(), _cpu_children()
    out = subprocess.run(
        [sys.executable, "-m", "bench.cli", *args], capture_output=True, text=True, check=True, timeout=1800, cwd=ROOT
    )
    return time.perf_counter() - t0, _cpu_children() - c0, out.stdout


def dry_run(procedure: str, runs: Path, name: str) -> dict:
    wall, cpu, stdout = _bench(
        "run", str(ROOT / "procedures" / procedure), "--sim", "--runs", str(runs), "--name", name, "--json"
    )
    end = json.loads(stdout.strip().splitlines()[-1])
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "engine_wall_s": end["wall_s"],
        "bench_h": end["bench_time_s"] / 3600,
        "store_mb": end["store_bytes"] / 1e6,
        "dwells": end["dwells"],
    }


def lot_report(run: Path, out: Path) -> dict:
    wall, cpu, _ = _bench("report", str(run), "-o", str(out), "--quiet")
    lot = json.loads((out / "lot.json").read_text())
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "duts": lot["duts"],
        "outliers": [d["serial"] for d in lot["dut_list"] if d["outlier"]],
        "workers": os.cpu_count(),
    }


def diagnose_lot(run: Path, tmp: Path) -> dict:
    """Read + diagnose of one DUT (``--dut 1``) and of all 16 (``--dut all``), of the run store and of its
    recording CSV (`bench export --csv`): wall and CPU seconds of each whole command."""
    out: dict = {}
    csv = tmp / "lot16.csv"
    _bench("export", str(run), "--csv", str(csv))
    out["csv_mb"] = csv.stat().st_size / 1e6
    for kind, path in (("store", run), ("csv", csv)):
        for dut in ("1", "all"):
            load = os.getloadavg()[0]
            wall, cpu, _ = _bench("diagnose", str(path), "--dut", dut, "--json", str(tmp / f"diag-{kind}-{dut}.json"))
            out[f"{kind}_{dut}"] = {"wall_s": wall, "cpu_s": cpu, "load_1min": load}
        out[f"{kind}_ratio"] = out[f"{kind}_all"]["wall_s"] / out[f"{kind}_1"]["wall_s"]
    csv.unlink()
    return out


def measure(tmp: Path) -> dict:
    load = os.getloadavg()[0]
    one = dry_run("paper-2014.yaml", tmp, "one")
    lot = dry_run("lot-16.yaml", tmp, "lot")
    rep = lot_report(tmp / "lot", tmp / "report")
    diag = diagnose_lot(tmp / "lot", tmp)
    return {
        "load_1min": load,
        "one": one,
        "lot": lot,
        "report": rep,
        "ratio": lot["wall_s"] / one["wall_s"],
        "diagnose": diag,
        "load_after": os.getloadavg()[0],
    }


def rows(m: dict) -> list[tuple[str, str, str]]:
    """The `make bench` rows (benchmarks/run_all.py)."""
    ok = lambda good: "met" if good else "NOT met"  # noqa: E731
    return [
        (
            "16-DUT vs 1-DUT paper campaign dry run (wall)",
            f"{m['ratio']:.2f}×",
            f"{m['lot']['wall_s']:.1f} s vs {m['one']['wall_s']:.1f} s; "
            f"goal ≤ {RATIO_GOAL:g}×: {ok(m['ratio'] <= RATIO_GOAL)}; "
            f"store {m['lot']['store_mb']:.0f} MB vs {m['one']['store_mb']:.0f} MB",
        ),
        (
            "fit + report of all 16 DUTs (bench report, lot summary)",
            f"{m['report']['wall_s']:.1f} s",
            f"{m['report']['workers']} processes, CPU {m['report']['cpu_s']:.1f} s; goal ≤ {REPORT_GOAL_S:g} s: "
            f"{ok(m['report']['wall_s'] <= REPORT_GOAL_S)}; load average {m['load_1min']:.1f} → {m['load_after']:.1f} "
            f"on {os.cpu_count()} cores",
        ),
        *(
            _diagnose_row(m["diagnose"], kind, what, ok)
            for kind, what in (("store", "run store"), ("csv", f"recording CSV, {m['diagnose']['csv_mb']:.0f} MB"))
        ),
    ]


def _diagnose_row(d: dict, kind: str, what: str, ok) -> tuple[str, str, str]:
    one, every = d[f"{kind}_1"], d[f"{kind}_all"]
    return (
        f"bench diagnose, 16 DUTs (--dut all) vs one (--dut 1), {what}",
        f"{d[kind + '_ratio']:.2f}×",
        f"{every['wall_s']:.1f} s vs {one['wall_s']:.1f} s (CPU {every['cpu_s']:.1f} s vs {one['cpu_s']:.1f} s); "
        f"goal ≤ {DIAGNOSE_RATIO_GOAL:g}×: {ok(d[kind + '_ratio'] <= DIAGNOSE_RATIO_GOAL)}; "
        f"load average {one['load_1min']:.1f} / {every['load_1min']:.1f}",
    )


def main() -> None:
    with tempfile.TemporaryDirectory() as d:
        m = measure(Path(d))
    for name, value, detail in rows(m):
        print(f"{name} | {value} | {detail}")
    print(json.dumps(m))


if __name__ == "__main__":
    main()
