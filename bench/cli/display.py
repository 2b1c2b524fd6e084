"""Progress output: a rich live panel, JSON lines for scripts, or quiet.

The live panel shows progress, the ETA in bench time and, on the wall clock, when the run should
end; a small trend (sparkline) of the chamber and DUT temperatures over the run so far; the DUT
temperature dimmed while the DUT is unpowered (the value shown is the last one read); and, at the
end, the verified safe state and the event that ended the run.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from datetime import datetime

from rich.console import Console
from rich.live import Live
from rich.table import Table
from rich.text import Text

from bench.control.engine import Progress
from bench.control.engine.progress import run_counts  # noqa: F401  (the run's counts, shown here and by `bench status`)
from bench.core.terminal import plain_console


def ending_lines(
    outcome, status: str, reason: str, run_dir, counts: dict[str, int] | None = None, ended_by: str | None = None
) -> list[tuple[str, str]]:
    """What the operator must see when a run ends: the safe state as read back, why, and how to go on.

    ``outcome`` is the engine's SafeStateOutcome (None if the safe state never ran); ``ended_by``
    the event that ended a run that did not complete (``bench.control.runsummary.ending_event``).
    """
    rows: list[tuple[str, str]] = []
    if outcome is None:
        rows.append(("safe state", "NOT APPLIED: check the bench by hand"))
    else:
        rows.append(
            (
                "safe state",
                "VERIFIED by read-back"
                if outcome.verified
                else "NOT VERIFIED: " + "; ".join(a.text() for a in outcome.failed()),
            )
        )
        rows.append(
            (
                "table rate",
                "unknown"
                if outcome.table_rate_dps is None
                else f"{outcome.table_rate_dps:.4f} °/s, servo "
                + ("unknown" if outcome.table_servo_on is None else ("on" if outcome.table_servo_on else "off")),
            )
        )
        rows.append(
            ("DUT power", "unknown" if outcome.dut_power is None else ("off" if not any(outcome.dut_power) else "ON"))
        )
        rows.append(
            (
                "chamber setpoint",
                "unknown"
                if outcome.chamber_setpoint_c is None
                else f"{outcome.chamber_setpoint_c:.2f} °C (safe {outcome.safe_setpoint_c:g} °C)",
            )
        )
    rows.append(("ended", f"{status}" + (f": {reason}" if reason else "")))
    if ended_by and status != "completed":
        rows.append(("ended by", ended_by))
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


SPARK = "▁▂▃▄▅▆▇█"
TREND_WIDTH = 32  # characters of each sparkline
TREND_POINTS = 256  # readings kept; when full, every other one is dropped and the spacing doubles
FINAL = {"completed", "stopped", "aborted", "failed", "crashed", "unsafe", "not_started"}  # RunStatus values


class Trend:
    """Chamber and DUT temperature over the whole run so far, in bounded memory.

    A reading is kept when at least ``spacing`` of bench time has passed since the last kept one;
    when ``TREND_POINTS`` are kept, every other one is dropped and the spacing doubles, so the
    trend always spans the run from its start, however long.
    """

    def __init__(self, spacing_s: float = 10.0):
        self.spacing = spacing_s
        self.points: list[tuple[float, float | None, float | None]] = []  # (t, chamber, DUT or None if unpowered)
        self.latest: tuple[float, float | None, float | None] | None = None  # the newest reading, always shown

    def add(self, t: float, chamber: float | None, dut: float | None) -> None:
        self.latest = (t, chamber, dut)
        if self.points and t - self.points[-1][0] < self.spacing:
            return
        self.points.append(self.latest)
        if len(self.points) > TREND_POINTS:
            self.points = self.points[::2]
            self.spacing *= 2

    def _shown(self) -> list[tuple[float, float | None, float | None]]:
        if self.latest is not None and self.points and self.latest[0] > self.points[-1][0]:
            return self.points + [self.latest]
        return self.points

    def span_s(self) -> float:
        pts = self._shown()
        return pts[-1][0] - pts[0][0] if len(pts) > 1 else 0.0

    def sparklines(self, width: int = TREND_WIDTH) -> tuple[str, str, float, float] | None:
        """(chamber line, DUT line, low, high) on one common scale; None before two readings.

        Each character is the mean of the readings in its slice of the time span; a slice without
        one holds the reading before it, so a blank is a time without a value (the DUT unpowered,
        the chamber silent).
        """
        points = self._shown()
        if len(points) < 2:
            return None
        values = [v for _, c, d in points for v in (c, d) if v is not None and math.isfinite(v)]
        if not values:
            return None
        lo, hi = min(values), max(values)
        t0, span = points[0][0], max(self.span_s(), 1e-9)
        lines = []
        for idx in (1, 2):
            cols: list[list[float | None]] = [[] for _ in range(width)]
            for p in points:
                v = p[idx]
                cols[min(int((p[0] - t0) / span * width), width - 1)].append(
                    v if v is not None and math.isfinite(v) else None
                )
            chars, held = [], None
            for c in cols:
                if c:
                    held = c[-1]
                    c = [v for v in c if v is not None]
                mean = sum(c) / len(c) if c else held
                if mean is None:
                    chars.append(" ")
                    continue
                level = 0 if hi - lo < 1e-9 else int(round((mean - lo) / (hi - lo) * (len(SPARK) - 1)))  # noqa: RUF046  a numpy float rounds to a float under numpy < 2
                chars.append(SPARK[level])
            lines.append("".join(chars))
        return lines[0], lines[1], lo, hi


def _powered(p: Progress) -> bool:
    """The DUT is powered (once the run has ended, the safe state has switched it off)."""
    return p.dut_powered and str(p.state) not in FINAL


def finish_time(now: float, eta_wall_s: float) -> str:
    """When a run should end on the wall clock: '14:32:05', with the date when it is not today."""
    end = datetime.fromtimestamp(now + eta_wall_s)
    today = datetime.fromtimestamp(now).date()
    return end.strftime("%H:%M:%S") if end.date() == today else end.strftime("%a %d %b %H:%M")


class RichDisplay:
    """A live panel, redrawn at most a few times per second of wall time.

    ``wall_clock`` (POSIX seconds) is what the wall-clock ETA is counted from; a test passes its own.
    """

    def __init__(
        self, title: str, virtual: bool, console: Console | None = None, wall_clock: Callable[[], float] = time.time
    ):
        self.title = title
        self.virtual = virtual
        self.console = console or plain_console(stderr=True)
        self.wall_clock = wall_clock
        self.trend = Trend()
        self._carried: float | None = None  # the DUT temperature held when the DUT was last seen unpowered
        self._fresh = False  # a new DUT reading has come since it was powered
        self._live = Live(console=self.console, refresh_per_second=4, transient=False)
        self._last = 0.0

    def __enter__(self):
        self._live.__enter__()
        return self

    def __exit__(self, *exc):
        self._live.__exit__(*exc)
        if not self.console.is_terminal:  # a terminal's live panel ends its own line
            self.console.line()

    def observe(self, p: Progress) -> None:
        """Keep what the trend needs from every update (the panel itself is redrawn less often).

        After power-on the engine still holds the DUT temperature it read before (the last stage's)
        until the DUT's first samples arrive: that value is not shown as a reading.
        """
        if not _powered(p):
            self._carried, self._fresh = p.dut_temp_c, False
        elif not self._fresh and p.dut_temp_c is not None and p.dut_temp_c != self._carried:
            self._fresh = True
        self.trend.add(p.t_bench, p.chamber_pv_c, p.dut_temp_c if self._reading(p) else None)

    def _reading(self, p: Progress) -> bool:
        """The DUT temperature is a reading of the powered DUT (not a value carried over)."""
        return _powered(p) and p.dut_temp_c is not None and (self._fresh or p.dut_temp_c != self._carried)

    def __call__(self, p: Progress) -> None:
        self.observe(p)
        now = time.monotonic()
        if now - self._last < 0.25 and p.state == "running":
            return
        self._last = now
        self._live.update(self.render(p))

    def finish(
        self,
        outcome,
        status: str,
        reason: str,
        run_dir,
        counts: dict[str, int] | None = None,
        ended_by: str | None = None,
    ) -> None:
        """End the live panel with the verified safe state, the reason, the event that ended the run,
        the counts and the resume command."""
        t = Table(title=f"{self.title}: {status}", show_header=False, expand=False)
        t.add_column(style="bold")
        t.add_column()
        for k, v in ending_lines(outcome, status, reason, run_dir, counts, ended_by):
            t.add_row(
                k,
                v,
                style="red" if (k == "safe state" and not (outcome and outcome.verified)) or k == "ended by" else None,
            )
        self._live.update(t, refresh=True)

    def render(self, p: Progress) -> Table:
        t = Table(title=self.title, show_header=False, expand=False)
        t.add_column(style="bold")
        t.add_column()
        final = str(p.state) in FINAL
        done = 1.0 if p.state == "completed" else p.step / max(p.steps, 1)
        bar = "█" * int(30 * done) + "░" * (30 - int(30 * done))
        t.add_row("progress", f"{bar} {100 * done:5.1f} %  step {min(p.step + 1, p.steps)}/{p.steps}")
        t.add_row("state", str(p.state))
        t.add_row("current step", p.step_text)
        if final:  # no ETA once it has ended: nothing is left to wait for
            t.add_row("bench time", f"{_hms(p.t_bench)}  (ended)")
        else:
            t.add_row("bench time", f"{_hms(p.t_bench)}  (ETA {_hms(p.eta_bench_s)} bench time)")
            if p.eta_wall_s is not None:
                t.add_row(
                    "ends", f"≈ {finish_time(self.wall_clock(), p.eta_wall_s)}  (in {_hms(p.eta_wall_s)} wall time)"
                )
        if self.virtual:
            t.add_row("wall time", f"{p.elapsed_wall_s:.1f} s")
        t.add_row("chamber", f"{_fmt(p.chamber_pv_c, '°C')}  setpoint {_fmt(p.chamber_sp_c, '°C', 1)}")
        t.add_row("table rate", _fmt(p.table_rate_dps, "°/s", 3))
        if self._reading(p):
            t.add_row("DUT temperature", _fmt(p.dut_temp_c, "°C"))
        elif _powered(p):
            t.add_row("DUT temperature", Text("–  (DUT powered, first samples to come)", style="dim"))
        else:
            t.add_row(
                "DUT temperature",
                Text(
                    f"{_fmt(p.dut_temp_c, '°C')}  (DUT unpowered: last reading)"
                    if p.dut_temp_c is not None
                    else "–  (DUT unpowered)",
                    style="dim",
                ),
            )
        lines = self.trend.sparklines()
        if lines is not None:
            chamber, dut, lo, hi = lines
            span = _hms(self.trend.span_s())
            t.add_row("trend chamber", Text(chamber, style="cyan") + Text(f"  {lo:.1f}…{hi:.1f} °C over {span}"))
            t.add_row("trend DUT", Text(dut, style="green" if _powered(p) else "dim"))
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

    def finish(
        self,
        outcome,
        status: str,
        reason: str,
        run_dir,
        counts: dict[str, int] | None = None,
        ended_by: str | None = None,
    ) -> None:
        self.stream.write(
            json.dumps(
                {
                    "type": "safe_state",
                    "status": status,
                    "reason": reason,
                    "counts": counts,
                    "ended_by": ended_by if status != "completed" else None,
                    "resume": f"bench resume {run_dir}" if status != "completed" else None,
                    **(outcome.context() if outcome else {"verified": False}),
                }
            )
            + "\n"
        )
        self.stream.flush()


class QuietDisplay:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def __call__(self, p: Progress) -> None:
        pass

    def finish(
        self,
        outcome,
        status: str,
        reason: str,
        run_dir,
        counts: dict[str, int] | None = None,
        ended_by: str | None = None,
    ) -> None:
        pass
