"""Shared fixtures: a simulated bench on a virtual clock, and the project root."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import bench as _bench_first  # noqa: F401  (before any test imports numpy: one BLAS thread per process, see bench/__init__.py)

ROOT = Path(__file__).resolve().parents[1]
BENCH_EXE = str(Path(os.environ.get("VIRTUAL_ENV", ROOT / ".venv")) / "bin" / "bench")


@pytest.fixture
def sim():
    from bench.config.simconfig import load_sim_config
    from bench.core.clock import VirtualClock
    from bench.sim.simbench import SimulatedBench

    clock = VirtualClock()
    bench = SimulatedBench(load_sim_config(None), clock)
    yield bench
    bench.close()


def bench_cmd() -> list[str]:
    import shutil
    import sys

    exe = shutil.which("bench") or BENCH_EXE
    return [exe] if Path(exe).exists() else [sys.executable, "-m", "bench.cli"]


def store_query(run: Path, sql: str, args=()) -> list[tuple]:
    """Read a run store while a controller writes it (read-only; WAL allows a concurrent reader)."""
    import sqlite3

    db = run / "run.sqlite"
    if not db.exists():
        return []
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=0.5)
        try:
            return con.execute(sql, args).fetchall()
        finally:
            con.close()
    except sqlite3.OperationalError:
        return []


def stored_dwell_digests(run: Path) -> dict[int, str]:
    """step → digest of every sample stored for that dwell; a dwell stored twice fails."""
    import hashlib

    from bench.data.store import RunStore

    store = RunStore.open(run)
    try:
        out = {}
        for rec, seq, raw, status in store.iter_samples():
            assert rec.step not in out, f"dwell {rec.step} stored twice"
            out[rec.step] = hashlib.sha256(seq.tobytes() + raw.tobytes() + status.tobytes()).hexdigest()
        return out
    finally:
        store.close()
