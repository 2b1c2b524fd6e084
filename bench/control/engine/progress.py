"""What the live display shows, and the ETA: the plan's duration model corrected by observation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bench.core.states import EventKind, Phase


@dataclass
class Progress:
    """What the display shows; updated by the engine."""

    step: int = 0
    steps: int = 0
    step_text: str = ""
    t_bench: float = 0.0
    eta_bench_s: float = 0.0
    elapsed_wall_s: float = 0.0
    eta_wall_s: float | None = None
    chamber_pv_c: float | None = None
    chamber_sp_c: float | None = None
    table_rate_dps: float | None = None
    dut_temp_c: float | None = None
    dut_powered: bool = False  # when False, dut_temp_c is the last reading before the DUT was switched off
    dwells_done: int = 0
    dwells_total: int = 0
    faults: int = 0
    lost_frames: int = 0
    interlock_trips: int = 0
    state: str = Phase.STARTING
    last_message: str = ""


def run_counts(store) -> dict[str, int]:
    """Faults, lost frames, interlock trips and redone steps of the whole run, from its store (resumes included).

    The one count of each: the live panel, the end-of-run summary and ``bench status`` all show these.
    Lost frames are the stored dwells' plus those of attempts measured again; an interlock trip is
    one ``interlock`` event (the engine logs each trip once).
    """
    events = store.events()
    remeasured = sum(int(e["context"].get("lost") or 0) for e in events if e["kind"] == EventKind.REMEASURE)
    return {
        "faults": sum(e["kind"] == EventKind.FAULT for e in events),
        "lost frames": sum(d.lost_frames for d in store.dwells()) + remeasured,
        "interlock trips": sum(e["kind"] == EventKind.INTERLOCK for e in events),
        "steps redone": sum(e["kind"] == EventKind.REDO for e in events),
    }


class Eta:
    """Bench time left, from each step's expected duration (``bench.control.estimate``).

    The expected time after each step is summed once, so an ETA costs O(1) per publish.
    """

    def __init__(self, durations: list[float], t0: float):
        self.durations = durations
        tail = np.cumsum(np.asarray(durations[::-1], dtype=float))[::-1]
        self.remaining_after = [float(x) for x in tail[1:]] + [0.0]
        self.total = float(tail[0]) if len(tail) else 0.0
        self.t0 = t0
        self.skipped = 0.0  # expected time of steps already done before a resume

    def skip(self, step: int) -> None:
        """A step done in an earlier segment: its expected time is not compared with this one's."""
        self.skipped += self.durations[step]

    def left(self, step: int, t_now: float, step_t0: float) -> float:
        """The model's time left, corrected by what has been observed.

        The steps after this one are scaled by how long the steps so far took against their
        prediction (once an hour of them is in, bounded to ×0.5…×3); the current step counts what
        its prediction leaves, or nothing once it has overrun.
        """
        if step < 0 or step >= len(self.remaining_after):
            return self.total if step < 0 else 0.0
        after = self.remaining_after[step]
        current_left = max(self.durations[step] - (t_now - step_t0), 0.0)
        expected_before = self.total - after - self.durations[step] - self.skipped
        actual_before = step_t0 - self.t0
        factor = 1.0
        if expected_before > 3600.0 and actual_before > 0:
            factor = min(max(actual_before / expected_before, 0.5), 3.0)
        return after * factor + current_left
