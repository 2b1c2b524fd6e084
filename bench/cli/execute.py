"""One segment of a run (``bench run``, and each ``bench resume``): open and identify the instruments,
drive the plan with the live display, record the result in the store and print it."""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from collections.abc import Callable

from bench.cli.common import EXIT_ABORTED, EXIT_FAILED, EXIT_OK, EXIT_UNSAFE, console
from bench.cli.signals import RunSignals
from bench.core.formats import format_duration, format_mb
from bench.core.states import EventKind, RunStatus

# Lazy imports (start-up time): each command imports what it runs inside its function, so `bench --help`
# and every command load only what they use (`bench --help` takes about 2 s; importing every layer, 11 s).


def _display(args, title: str, virtual: bool):
    from bench.cli.display import JsonDisplay, QuietDisplay, RichDisplay

    if getattr(args, "json", False):
        return JsonDisplay()
    if getattr(args, "quiet", False) or (not sys.stderr.isatty() and not os.environ.get("BENCH_FORCE_LIVE")):
        return QuietDisplay()
    return RichDisplay(title, virtual)


def execute_run(
    plan,
    bench: dict,
    clock,
    store,
    sim,
    args,
    lock=None,
    signals: RunSignals | None = None,
    identified: Callable[[], None] | None = None,
) -> int:
    """Open and identify the instruments, run the plan, record the result; ``identified`` runs once they are
    accepted."""
    from bench.cli.display import RichDisplay, ending_lines, run_counts
    from bench.control.engine import Engine
    from bench.control.instruments import check_same_instruments, open_instruments
    from bench.control.runsummary import ending_event

    engine = None
    faults_before = []

    def fault(kind, msg):
        if engine is not None:
            engine.on_fault(kind, msg)
        else:
            faults_before.append((kind, msg))

    guardian = None
    source = getattr(args, "bench", None) if sim is None else None
    instruments = open_instruments(
        bench, clock, fault, run=str(store.dir), source=source or "bench config"
    )  # locked and identified before anything is sent; a refusal sends nothing
    recorded = store.meta("instruments")
    try:
        if (
            sim is None and recorded
        ):  # a hardware run resumed: on its own instruments only (a dry run's doubles are new)
            check_same_instruments(recorded, instruments.identities)
        if identified is not None:
            identified()
    except BaseException:
        instruments.close()
        raise
    try:
        if sim is None and not getattr(args, "no_guard", False):
            from bench.control.guardian import spawn

            guardian = spawn(
                store.dir, getattr(args, "time_scale", None) or 1.0, lock, instrument_locks=instruments.locks
            )
            store.event(
                clock.now(), EventKind.GUARDIAN, f"guardian process {guardian.pid} watches controller {os.getpid()}"
            )
        if not recorded:  # the run's start: its instruments; a later segment's go alongside, never in their place
            store.set_meta("instruments", instruments.identities)
        store.set_meta(
            "instrument_segments",
            (store.meta("instrument_segments") or [])
            + [{"t_bench": clock.now(), "instruments": instruments.identities}],
        )
        engine = Engine(plan, bench, clock, store, instruments)
        display = _display(args, f"bench run: {plan.name}", clock.is_virtual)
        engine.on_progress = display if sim is None else _counting_faults(display, store, sim)
        t0 = time.monotonic()
        if signals is not None:
            signals.attach(engine)
        with display, contextlib.nullcontext() if signals is not None else RunSignals(engine):
            status = engine.run()
            display.finish(
                engine.safe_outcome,
                status,
                store.meta("status_message") or "",
                store.dir,
                run_counts(store),
                ending_event(store.events()),
            )
        wall = time.monotonic() - t0
    finally:
        instruments.close()
    store.set_meta("wall_s", (store.meta("wall_s", 0.0) or 0.0) + wall)
    if sim is not None:
        state = sim.state()
        store.set_meta("sim_state_at_end", state)
        _add_faults(store, sim.faults.injected)
        store.set_meta("faults_injected_live", None)
        store.event(
            clock.now(),
            EventKind.SIM_STATE,
            f"simulated instruments at the end of this segment ({status})",
            None,
            status=status,
            **state,
        )
    bench_s = clock.now()
    result = {
        "run": str(store.dir),
        "status": status,
        "message": store.meta("status_message"),
        "bench_time_s": bench_s,
        "wall_s": wall,
        "sim_to_wall": bench_s / wall if wall > 0 else None,
        "dwells": len(store.dwells()),
        "store_bytes": store.size_bytes(),
        "faults": run_counts(store)["faults"],
        **_run_counts(store, instruments),
    }
    if getattr(args, "json", False):
        print(json.dumps({"type": "result", **result}))
    else:
        console.print(f"run {status}: {store.dir}", highlight=False)
        console.print(f"  {completion_summary(result, bench_s, wall, clock.is_virtual)}", highlight=False)
        if result["message"]:
            console.print(f"  {result['message']}", highlight=False)
        if not isinstance(display, RichDisplay):  # the live panel already ended with these lines
            for k, v in ending_lines(engine.safe_outcome, status, "", store.dir, run_counts(store)):
                if k != "ended":
                    console.print(f"  {k}: {v}", highlight=False, soft_wrap=True)
    return _exit_code(status)


def completion_summary(result: dict, bench_s: float, wall_s: float, virtual: bool) -> str:
    """The end-of-run line under the run's name: its phrases joined by commas, so a narrow terminal breaks
    the line between words, each duration in the CLI's one format (``format_duration``)."""
    speed = f" (×{result['sim_to_wall']:.0f})" if virtual and result["sim_to_wall"] else ""
    return (
        f"{result['dwells']} dwells, {format_duration(bench_s)} of bench time in {format_duration(wall_s)} wall"
        f"{speed}, store {format_mb(result['store_bytes'])}"
    )


def _run_counts(store, instruments) -> dict:
    """The run's counts (``bench.cli.display.run_counts``, all segments) and this segment's DAQ stream errors."""
    from bench.cli.display import run_counts

    c = run_counts(store)
    stats = instruments.daq.parse_stats
    return {
        "comm_faults": c["faults"],
        "lost_frames": c["lost frames"],
        "interlock_trips": c["interlock trips"],
        "redos": c["steps redone"],
        "stream_errors": stats.crc_errors + stats.bad_values,  # frames the DAQ parser dropped (this segment)
        "stream_garbage_bytes": stats.garbage_bytes,
    }


def _exit_code(status: RunStatus) -> int:
    """Completed and stopped runs exit 0, aborted ones 4, failed ones 5, not verified safe 3."""
    return {
        RunStatus.COMPLETED: EXIT_OK,
        RunStatus.STOPPED: EXIT_OK,
        RunStatus.ABORTED: EXIT_ABORTED,
        RunStatus.UNSAFE: EXIT_UNSAFE,
    }.get(status, EXIT_FAILED)


def _add_faults(store, counts: dict) -> None:
    """Faults injected, summed over every segment of a run (resumes included)."""
    injected = dict(store.meta("faults_injected") or {})
    for k, v in (counts or {}).items():
        injected[k] = injected.get(k, 0) + v
    store.set_meta("faults_injected", injected)


def _counting_faults(display, store, sim):
    """Progress callback that also keeps the segment's injected-fault counts durable at each dwell.

    A controller killed with -9 cannot write them at the end; the next resume adds what was kept.
    """
    live = store.meta("faults_injected_live")
    if live:
        _add_faults(store, live)
        store.set_meta("faults_injected_live", None)
    seen = {"dwells": -1}

    def on_progress(p):
        if p.dwells_done != seen["dwells"]:
            seen["dwells"] = p.dwells_done
            store.set_meta("faults_injected_live", dict(sim.faults.injected))
        display(p)

    return on_progress
