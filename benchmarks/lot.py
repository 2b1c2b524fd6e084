"""The lot database at scale (issue 15): re-analysis throughput and speed-up, Parquet against CSV.gz.

1. ``N`` (default 200) short dry runs of a tiny procedure (one DUT, 3 temperatures × 6 rates,
   3-s dwells), each a real run store written through the engine and drivers, added to a lot
   database. Then `bench lot reanalyse --force` on 1 and on 2 local worker processes, fit only and
   fit + diagnosis, and the same on a Dask ``LocalCluster`` of 2 worker processes. Throughput is
   recordings per second of wall time per worker process (the machine has 2 cores), pool start
   included; "in the workers" is the wall and CPU time the analyses themselves took there, summed
   (CPU time per recording does not depend on what else the machine runs; wall time does).
2. One full paper campaign (a dry run, or the run store given with ``--campaign RUN``) exported
   as CSV.gz and as Parquet: size on disk, and the time to read each back into a checked
   recording (``bench.data.recording.read_csv`` and ``bench.lot.parquet.read_parquet``).

    python benchmarks/lot.py [--runs N] [--campaign RUN]

`make bench` runs it through run_all.py with the campaign run_all already made.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TINY = """procedure: lot-bench
description: short run for the lot benchmark (one DUT, 3 temperatures, 6 rates, 3-s dwells)
sample_rate_hz: 10
table: {acceleration_dps2: 50}
temperatures_c: [15, 25, 35]
soak: {mode: fixed, duration: 1 min}
sweep: {rates_dps: [-30, -20, -10, 10, 20, 30], settle: 1 s, dwell: 3 s}
return_to_c: 25
"""


def _make_runs(args: tuple[Path, list[int]]) -> list[str]:
    from bench.cli import main

    tmp, seeds = args
    out = []
    for seed in seeds:
        name = f"r{seed:04d}"
        if (
            main(
                [
                    "run",
                    str(tmp / "tiny.yaml"),
                    "--sim",
                    "--runs",
                    str(tmp / "runs"),
                    "--name",
                    name,
                    "--seed",
                    str(seed),
                    "--quiet",
                ]
            )
            != 0
        ):
            raise RuntimeError(f"dry run {name} failed")
        out.append(str(tmp / "runs" / name))
    return out


def make_lot(tmp: Path, n: int) -> tuple[Path, float]:
    """``n`` run stores (made on 2 processes) in a new lot database; returns it and the seconds it took."""
    from bench.lot.db import add_runs

    (tmp / "tiny.yaml").write_text(TINY)
    t0 = time.perf_counter()
    halves = [list(range(1, n + 1, 2)), list(range(2, n + 1, 2))]
    with cf.ProcessPoolExecutor(2) as pool:
        runs = sorted(r for part in pool.map(_make_runs, [(tmp, h) for h in halves]) for r in part)
    db = tmp / "lot.duckdb"
    add_runs(db, runs)
    return db, time.perf_counter() - t0


def reanalysis(db: Path, n: int) -> list[dict]:
    """Re-analysis of every recording on 1 and 2 local workers and on a 2-worker Dask LocalCluster."""
    import logging

    from distributed import Client, LocalCluster

    from bench.lot.reanalyse import reanalyse
    from bench.lot.records import AnalysisKind

    logging.getLogger("distributed").setLevel(logging.CRITICAL)  # a closing cluster's heartbeat noise
    rows = []
    for label, kinds in (("fit", (AnalysisKind.FIT,)), ("fit + diagnosis", (AnalysisKind.FIT, AnalysisKind.DIAGNOSIS))):
        for workers in (1, 2):
            s = reanalyse(db, kinds, workers=workers, force=True)
            assert set(s.outcomes) <= {"ok", "refused"} and sum(s.outcomes.values()) == n * len(kinds), s.outcomes
            rows.append(
                {
                    "what": label,
                    "where": f"{workers} local process{'es' if workers > 1 else ''}",
                    "workers": workers,
                    "wall_s": s.wall_s,
                    "worker_s": s.worker_s,
                    "cpu_s": s.worker_cpu_s,
                    "n": n,
                    "load": os.getloadavg()[0],
                }
            )
        with (
            LocalCluster(
                n_workers=2,
                processes=True,
                threads_per_worker=1,
                dashboard_address=None,
                memory_limit="2GiB",
                silence_logs=logging.ERROR,
            ) as cluster,
            Client(cluster) as client,
        ):
            s = reanalyse(db, kinds, client=client, force=True)
            assert set(s.outcomes) <= {"ok", "refused"} and sum(s.outcomes.values()) == n * len(kinds), s.outcomes
            rows.append(
                {
                    "what": label,
                    "where": "Dask LocalCluster, 2 processes",
                    "workers": 2,
                    "wall_s": s.wall_s,
                    "worker_s": s.worker_s,
                    "cpu_s": s.worker_cpu_s,
                    "n": n,
                    "load": os.getloadavg()[0],
                }
            )
    return rows


def refusals(db: Path) -> list[tuple[int, str]]:
    """(count, text) of each reason the data gave an analysis to refuse."""
    from bench.lot.db import LotDB

    with LotDB.open(db, readonly=True) as lot:
        found = lot.con.execute(
            "SELECT kind, error, count(*) FROM analyses WHERE outcome = 'refused' GROUP BY kind, error ORDER BY 3 DESC"
        ).fetchall()
    return [(n, f"{n}× {kind}: {error}") for kind, error, n in found]


def campaign_formats(run: Path, tmp: Path) -> dict:
    """One campaign's recording as CSV.gz and as Parquet: bytes, write and read time."""
    import pyarrow.parquet  # noqa: F401  (imported before the clock starts, as the CSV reader's modules are)

    from bench.data.recording import read_csv, recording_from_store, write_csv
    from bench.data.store import RunStore
    from bench.lot.parquet import read_parquet, write_parquet

    store = RunStore.open(run, readonly=True, complete=True)
    try:
        rec = recording_from_store(store)
    finally:
        store.close()
    out = {"rows": len(rec), "store_bytes": sum(p.stat().st_size for p in run.iterdir() if p.is_file())}
    for fmt, write, read, name in (
        ("csv.gz", write_csv, read_csv, "rec.csv.gz"),
        ("parquet", write_parquet, read_parquet, "rec.parquet"),
    ):
        path = tmp / name
        t0 = time.perf_counter()
        write(rec, path)
        t1 = time.perf_counter()
        back = read(path)
        t2 = time.perf_counter()
        assert len(back) == len(rec)
        out[fmt] = {"bytes": path.stat().st_size, "write_s": t1 - t0, "read_s": t2 - t1}
    return out


def paper_campaign(tmp: Path) -> Path:
    subprocess.run(
        [
            sys.executable,
            "-m",
            "bench.cli",
            "run",
            str(ROOT / "procedures/paper-2014.yaml"),
            "--sim",
            "--runs",
            str(tmp),
            "--name",
            "paper",
            "--quiet",
        ],
        check=True,
        capture_output=True,
    )
    return tmp / "paper"


def rows(n: int = 200, campaign: Path | None = None) -> list[tuple[str, str, str]]:
    """The benchmark's rows for run_all's table (measure | value | detail)."""
    out = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        db, made_s = make_lot(tmp, n)
        results = reanalysis(db, n)
        refused = refusals(db)
        run = campaign or paper_campaign(tmp)
        fmt = campaign_formats(run, tmp)
    one = {r["what"]: r for r in results if r["workers"] == 1}
    for r in results:
        per_core = r["n"] / r["wall_s"] / r["workers"]
        detail = (
            f"{r['n']} recordings in {r['wall_s']:.1f} s wall; in the workers {1e3 * r['worker_s'] / r['n']:.0f} ms "
            f"wall and {1e3 * r['cpu_s'] / r['n']:.0f} ms CPU each ({r['n'] / r['cpu_s']:.1f} rec/s per busy "
            f"core); load average {r['load']:.1f}"
        )
        if r["workers"] == 2:
            detail += f"; speed-up ×{one[r['what']]['wall_s'] / r['wall_s']:.2f} vs 1 process"
        out.append((f"lot reanalyse ({r['what']}), {r['where']}", f"{per_core:.1f} rec/s/core", detail))
    out.append(
        ("lot: making the short runs", f"{made_s:.0f} s", f"{n} dry runs on 2 processes, added to one lot database")
    )
    out.append(
        (
            "lot: analyses refused by the data (counted in the throughput)",
            str(sum(n for n, _ in refused)),
            "; ".join(text for _, text in refused) or "none",
        )
    )
    c, p = fmt["csv.gz"], fmt["parquet"]
    out.append(
        (
            "full campaign recording: Parquet vs CSV.gz size",
            f"{p['bytes'] / c['bytes']:.2f}×",
            f"{p['bytes'] / 1e6:.1f} MB vs {c['bytes'] / 1e6:.1f} MB, {fmt['rows']:,} rows (run store "
            f"{fmt['store_bytes'] / 1e6:.1f} MB)",
        )
    )
    out.append(
        (
            "full campaign recording: Parquet vs CSV.gz read",
            f"{c['read_s'] / p['read_s']:.0f}× faster",
            f"{p['read_s']:.2f} s vs {c['read_s']:.2f} s to a checked recording; write {p['write_s']:.2f} s vs "
            f"{c['write_s']:.2f} s",
        )
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200, help="short runs in the lot (at least 200 for the README figure)")
    ap.add_argument("--campaign", type=Path, help="run store of a full campaign (default: a new paper-2014 dry run)")
    a = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    table = rows(a.runs, a.campaign)
    w = max(len(r[0]) for r in table)
    print(f"{'measure'.ljust(w)} | value | detail")
    for r in table:
        print(f"{r[0].ljust(w)} | {r[1]} | {r[2]}")


if __name__ == "__main__":
    main()
