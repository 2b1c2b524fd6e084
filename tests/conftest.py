"""Shared fixtures: a simulated bench on a virtual clock, and the project root."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH_EXE = str(Path(os.environ.get("VIRTUAL_ENV", ROOT / ".venv")) / "bin" / "bench")


@pytest.fixture
def sim():
    from bench.clock import VirtualClock
    from bench.simconfig import load_sim_config
    from drivers.simbench import SimulatedBench

    clock = VirtualClock()
    bench = SimulatedBench(load_sim_config(None), clock)
    yield bench
    bench.close()


def bench_cmd() -> list[str]:
    import shutil
    import sys

    exe = shutil.which("bench") or BENCH_EXE
    return [exe] if Path(exe).exists() else [sys.executable, "-m", "bench.cli"]
