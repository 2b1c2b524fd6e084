"""Progress output: a rich live panel, JSON lines for scripts, or quiet."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict

from rich.console import Console
from rich.live import Live
from rich.table import Table

from bench.engine import Progress
from bench.engine.progress import run_counts  # noqa: F401  (the run's counts, shown here and by `bench status`)


def ending_lines(outcome, status: str, reason: str, run_dir, counts: dict[str, int] | None = None) -> list[tuple[str, str]]:
    """What the operator must see when a run ends: the safe state as read back, why, and how to go on.

    ``outcome`` is the engine's SafeStateOutcome (None if the safe state never ran).
    """
    rows: list[tuple[str, str]] = []
    if outcome is None:
        rows.append(("safe state", "NOT APPLIED: check the bench by hand"))
    else:
        rows.append(("safe state", "VERIFIED by read-back" if outcome.verified else
                     "NOT VERIFIED: " + "; ".join(a.text() for a in outcome.failed())))
        rows.append(("table rate", "unknown" if outcome.table_rate_dps is None else
                     f"{outcome.table_rate_dps:.4f} °/s, servo " +
                     ("unknown" if outcome.table_servo_on is None else ("on" if outcome.table_servo_on else "off"))))
        rows.append(("DUT power", "unknown" if outcome.dut_power is None else
                     ("off" if not any(outcome.dut_power) else "ON")))
        rows.append(("chamber setpoint", "unknown" if outcome.chamber_setpoint_c is None else
                     f"{outcome.chamber_setpoint_c:.2f} °C (safe {outcome.safe_setpoint_c:g} °C)"))
    rows.append(("ended", f"{status}" + (f": {reason}" if reason else "")))
    if counts is not None:
        rows.append(("run so far", ", ".join(f"{v} {k}" for k, v in counts.items())))
    if status != "completed":
        rows.append(("to continue", f"bench resume {run_dir}"))
    return rows


def _hms(seconds: float | None) -> str:
    if seconds is None:
        return "–"
    seconds = max(0, int(seconds))
    return f"{seconds // 3600:d}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


def _fmt(v: float | None, unit: str, digits: int = 2) -> str:
    return "–" if v is None else f"{v:.{digits}f} {unit}"


class RichDisplay:
    """A live panel, redrawn at most a few times per second of wall time."""

    def __init__(self, title: str, virtual: bool, console: Console | None = None):
        self.title = title
        self.virtual = virtual
        self.console = console or Console(stderr=True)
        self._live = Live(console=self.console, refresh_per_second=4, transient=False)
        self._last = 0.0

    def __enter__(self):
        self._live.__enter__()
        return self

    def __exit__(self, *exc):
        self._live.__exit__(*exc)
        if not self.console.is_terminal:  # a terminal's live panel ends its own line
            self.console.line()

    def __call__(self, p: Progress) -> None:
        now = time.monotonic()
        if now - self._last < 0.25 and p.state == "running":
            return
        self._last = now
        self._live.update(self.render(p))

    def finish(self, outcome, status: str, reason: str, run_dir, counts: dict[str, int] | None = None) -> None:
        """End the live panel with the verified safe state, the reason, the counts and the resume command."""
        t = Table(title=f"{self.title}: {status}", show_header=False, expand=False)
        t.add_column(style="bold")
        t.add_column()
        for k, v in ending_lines(outcome, status, reason, run_dir, counts):
            t.add_row(k, v, style="red" if k == "safe state" and not (outcome and outcome.verified) else None)
        self._live.update(t, refresh=True)

    def render(self, p: Progress) -> Table:
        t = Table(title=self.title, show_header=False, expand=False)
        t.add_column(style="bold")
        t.add_column()
        done = 1.0 if p.state == "completed" else p.step / max(p.steps, 1)
        bar = "█" * int(30 * done) + "░" * (30 - int(30 * done))
        t.add_row("progress", f"{bar} {100 * done:5.1f} %  step {p.step + 1}/{p.steps}")
        t.add_row("state", p.state)
        t.add_row("current step", p.step_text)
        t.add_row("bench time", f"{_hms(p.t_bench)}  (ETA {_hms(p.eta_bench_s)} bench time)")
        if self.virtual:
            t.add_row("wall time", f"{p.elapsed_wall_s:.1f} s  (ETA {p.eta_wall_s or 0:.1f} s wall)")
        t.add_row("chamber", f"{_fmt(p.chamber_pv_c, '°C')}  setpoint {_fmt(p.chamber_sp_c, '°C', 1)}")
        t.add_row("table rate", _fmt(p.table_rate_dps, "°/s", 3))
        t.add_row("DUT temperature", _fmt(p.dut_temp_c, "°C"))
        t.add_row("dwells", f"{p.dwells_done}/{p.dwells_total}")
        t.add_row("faults", f"{p.faults}  (lost frames {p.lost_frames}, interlock trips {p.interlock_trips})")
        if p.last_message:
            t.add_row("last event", p.last_message[:100])
        return t


class JsonDisplay:
    """One JSON object per line on stdout, at most once per second of wall time, plus the final one."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stdout
        self._last = 0.0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def __call__(self, p: Progress) -> None:
        now = time.monotonic()
        if p.state == "running" and now - self._last < 1.0:
            return
        self._last = now
        self.stream.write(json.dumps({"type": "progress", **asdict(p)}) + "\n")
        self.stream.flush()

    def finish(self, outcome, status: str, reason: str, run_dir, counts: dict[str, int] | None = None) -> None:
        self.stream.write(json.dumps({"type": "safe_state", "status": status, "reason": reason, "counts": counts,
                                      "resume": f"bench resume {run_dir}" if status != "completed" else None,
                                      **(outcome.context() if outcome else {"verified": False})}) + "\n")
        self.stream.flush()


class QuietDisplay:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def __call__(self, p: Progress) -> None:
        pass

    def finish(self, outcome, status: str, reason: str, run_dir, counts: dict[str, int] | None = None) -> None:
        pass
