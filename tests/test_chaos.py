"""Chaos: a campaign under ≥ 50 injected faults of every kind and 3 kill -9, resumed each time.

The size here is what CI can afford (4 temperatures × 7 rates); benchmarks/chaos.py runs the full
paper campaign with the same harness.
"""

from __future__ import annotations

import pytest

from tests.chaos_harness import run_chaos

PROCEDURE = """\
procedure: chaos
sample_rate_hz: 10
dut: {channels: [1, 2]}
table: {acceleration_dps2: 20}
chamber: {tolerance_c: 0.5, reach_timeout: 2 h}
temperatures_c: [30, 20, 35, 25]
soak: {mode: fixed, duration: 5 min}
sweep:
  rates_dps: {range: {start: -30, stop: 30, step: 10}}
  settle: 5 s
  dwell: 60 s
after_sweep: {stand: 1 min}
policy: {max_lost_frames_per_dwell: 5, remeasure_attempts: 3, interlock_action: abort}
"""


@pytest.mark.slow
def test_chaos_campaign_completes_with_every_dwell_once_and_the_same_coefficients(tmp_path):
    r = run_chaos(tmp_path, PROCEDURE, seed=5, fault_rate=30.0, time_scale=600.0)
    print("\n".join(r.lines()))
    assert r.status == "completed"
    assert r.kills >= 3
    assert sum(r.faults_injected.values()) >= 50, r.faults_injected
    assert len(r.faults_injected) >= 10, r.faults_injected  # many kinds, not one kind many times
    assert r.dwells == r.dwells_expected
    assert r.samples_lost_from_store == 0
    assert r.unsafe_after_abort == []
    assert r.coefficient_z_max < 4.0
