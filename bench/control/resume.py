"""Crash resume rules.

How much of an interrupted soak still counts (docs/run-store.md, "Resume"): the DUT was left
unpowered or unobserved while the controller was down, so the soak is re-checked.

* If the chamber was outside the setpoint tolerance when the run resumed, or no monitor reading
  exists for the stage, the soak is redone in full.
* Otherwise the chamber held its setpoint (it regulates on its own), and the DUT only lost its
  self-heating equilibrium: the re-soak is max(10 min, the downtime), capped at the full soak.
* A stability or adaptive soak is bounded the same way, with its own maximum as the full soak.

A soak that was itself interrupted keeps the part the monitor saw: from the soak's start to the
last reading before the crash, as long as every reading was within the setpoint tolerance. The
unobserved downtime does not count. What remains is max(10 min, full − observed), capped at the
full soak; it is the full soak if the chamber is out of tolerance when the run resumes. Stability
and adaptive soaks re-check their own criterion from the start, which is their rule anyway.
"""

from __future__ import annotations

from bench.config.procedure import Soak
from bench.core.states import EventKind
from bench.data.store import RunStore

MIN_RESOAK_S = 600.0


def resoak_seconds(
    store: RunStore,
    soak: Soak,
    now: float,
    settings: dict,
    pv_at_resume: float | None = None,
    setpoint_c: float | None = None,
) -> float:
    full = soak.duration_s if soak.mode == "fixed" else soak.criterion["max"]
    full = float(full or 0.0)
    rows = store.monitor_rows()
    tol = settings["chamber"]["tolerance_c"]
    if len(rows) == 0:
        return full
    if pv_at_resume is not None and setpoint_c is not None and abs(pv_at_resume - setpoint_c) > tol:
        return full
    last_t = float(rows[-1, 0])
    downtime = max(now - last_t, 0.0)
    return min(full, max(MIN_RESOAK_S, downtime))


def remaining_soak_seconds(
    store: RunStore, soak: Soak, settings: dict, setpoint_c: float, pv_at_resume: float | None
) -> float:
    """Seconds still to soak after a crash during ``soak`` (fixed soaks; see the module rules)."""
    full = float(soak.duration_s or 0.0)
    tol = settings["chamber"]["tolerance_c"]
    if pv_at_resume is None or abs(pv_at_resume - setpoint_c) > tol:
        return full
    starts = [e["t_bench"] for e in store.events(EventKind.STEP_START) if e["step"] == soak.index]
    if not starts:
        return full
    t0 = starts[-1]
    rows = store.monitor_rows()
    rows = rows[rows[:, 0] >= t0]
    if len(rows) == 0:
        return full
    ok = abs(rows[:, 2] - setpoint_c) <= tol
    if not ok.all():
        return full
    observed = float(rows[-1, 0] - t0)
    return min(full, max(MIN_RESOAK_S, full - observed))
