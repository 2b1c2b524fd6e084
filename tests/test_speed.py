"""Campaign speed: the adaptive soak waits as long as the DUT needs, and the plan's estimate holds.

The full comparison (three mounts, full campaigns, coefficient errors) is benchmarks/soak_compare.py;
these are the behaviours it rests on, at a size a test can afford.
"""

from __future__ import annotations

import json
import subprocess

import pytest
import yaml

from bench.data.store import RunStore
from tests.conftest import ROOT, bench_cmd

ADAPTIVE = (ROOT / "procedures" / "paper-2014-adaptive.yaml").read_text()
SHORT = {
    "temperatures_c:\n  range: {start: -20, stop: 50, step: 10}": "temperatures_c: [10, 40]",
    "    range: {start: -48, stop: 48, step: 3}": "    range: {start: -40, stop: 40, step: 20}",
    "  dwell: 5 min": "  dwell: 30 s",
}


def _procedure(tmp, adaptive: bool) -> str:
    text = ADAPTIVE if adaptive else (ROOT / "procedures" / "paper-2014.yaml").read_text()
    for a, b in SHORT.items():
        assert a in text
        text = text.replace(a, b)
    p = tmp / ("adaptive.yaml" if adaptive else "fixed.yaml")
    p.write_text(text)
    return str(p)


def _run(tmp, proc: str, die_tau: float, name: str) -> tuple[float, list[float], float]:
    cfg = tmp / f"{name}.yaml"
    cfg.write_text(yaml.safe_dump({"seed": 2, "thermal": {"die_tau_s": die_tau}}))
    r = subprocess.run(
        bench_cmd()
        + ["run", proc, "--sim", "--sim-config", str(cfg), "--runs", str(tmp / "runs"), "--name", name, "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    bench_s = json.loads(r.stdout.strip().splitlines()[-1])["bench_time_s"]
    plan = subprocess.run(
        bench_cmd() + ["plan", proc, "--sim-config", str(cfg), "--json"], capture_output=True, text=True
    )
    estimate = json.loads(plan.stdout)["estimated_duration_s"]
    store = RunStore.open(tmp / "runs" / name)
    try:
        soaks = [e["context"]["seconds"] for e in store.events("soak_end")]
    finally:
        store.close()
    return bench_s, soaks, estimate


@pytest.mark.slow
def test_adaptive_soak_waits_longer_than_an_hour_on_a_slow_mount_and_less_on_a_fast_one(tmp_path):
    proc = _procedure(tmp_path, adaptive=True)
    _, slow, _ = _run(tmp_path, proc, 2400.0, "slow")
    _, fast, _ = _run(tmp_path, proc, 150.0, "fast")
    assert slow[1] > 3600, slow  # the 30 °C step on a 40-min mount is not settled after an hour
    assert max(fast) < 30 * 60, fast


@pytest.mark.slow
@pytest.mark.parametrize("adaptive", [False, True], ids=["fixed", "adaptive"])
def test_plan_estimate_is_within_10_percent_of_the_dry_run(tmp_path, adaptive):
    bench_s, _, estimate = _run(tmp_path, _procedure(tmp_path, adaptive), 600.0, "nominal")
    assert abs(estimate / bench_s - 1) < 0.10, (estimate, bench_s)
