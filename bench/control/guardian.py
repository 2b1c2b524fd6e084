"""The guardian: a small process that outlives the controller and makes the bench safe if it dies.

`bench run --bench` and `bench resume` of a hardware run start it in its own session. It
inherits the run's lock (bench/data/runlock.py), so no second controller can take the run while it
works. It ignores Ctrl-C, which is the controller's to handle, and waits for the controller's
process to end. If the run store then shows a final status and a *verified* safe state for the
last segment, the controller ended properly, and the guardian lets go. Otherwise (kill -9, an OOM
kill, a crash of the interpreter, or a safe state whose read-back did not hold) it opens what
instruments it can from the bench config recorded in the run store, applies the safe state and
reads it back.

It does not accept a failed safe state. It keeps trying, with growing pauses, until the read-back
holds. After the first failed round it raises the alarm where a person sees it: a
``safe_state_alarm`` event, the run status ``unsafe`` (shown by `bench status`, and every later
command on the run exits with code 3), and it keeps trying until ``give_up_s`` of wall time have
passed, then leaves a last alarm event.

It complements the instruments' own watchdogs (docs/bench-config.md: `rate_table.watchdog`,
`daq.watchdog`). The watchdogs act even if the whole computer dies. The guardian also covers
the chamber, which has no such time-out.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

from bench.config.procedure import compile_procedure
from bench.control import instruments, safestate
from bench.control.instrumentlock import InstrumentLocks
from bench.control.instrumentlock import adopt as adopt_instrument_locks
from bench.control.instruments import SimulatorGone
from bench.control.safestate import SafeStateOutcome
from bench.core.clock import WallClock
from bench.core.schema import load_yaml
from bench.core.states import EventKind, RunStatus
from bench.data.runlock import RunLock, adopt, process_alive, process_start_ticks
from bench.data.store import RunStore, readonly_uri

POLL_S = 0.2
FINAL = {RunStatus.COMPLETED, RunStatus.STOPPED, RunStatus.ABORTED, RunStatus.FAILED}
UNSAFE = RunStatus.UNSAFE  # the alarm status: the bench is not verified safe
EXIT_UNSAFE = 3  # exit code of any command on a run whose status is unsafe
GIVE_UP_S = 24 * 3600.0  # wall seconds the guardian keeps trying before its last alarm
ROUND_PAUSE_S = (1.0, 10.0)  # wall pause between rounds: first, growing to at most


def controller_alive(pid: int, start_ticks: int | None = None) -> bool:
    """True while ``pid`` runs (a zombie, killed but not yet reaped, counts as dead)."""
    return process_alive(pid, start_ticks)


def spawn(
    run_dir: Path,
    time_scale: float,
    lock: RunLock | None = None,
    give_up_s: float = GIVE_UP_S,
    instrument_locks: InstrumentLocks | None = None,
) -> subprocess.Popen:
    """Start the guardian of this controller's run; it shares ``lock`` and the instrument locks
    (inherits their descriptors), so the bench stays held until it has let go."""
    me = os.getpid()
    extra = tuple(instrument_locks.fds.values()) if instrument_locks else ()
    argv = [
        sys.executable,
        "-m",
        "bench.control.guardian",
        str(run_dir),
        str(me),
        str(time_scale),
        str(lock.fd if lock else -1),
        str(process_start_ticks(me) or 0),
        str(give_up_s),
        ",".join(map(str, extra)),
    ]
    p = subprocess.Popen(
        argv,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
        pass_fds=((lock.fd,) if lock else ()) + extra,
    )
    if lock is not None:
        lock.hand_to_guardian(p.pid)
    if instrument_locks is not None:
        instrument_locks.hand_to_guardian(p.pid)
    return p


def last_segment_events(store) -> list[dict]:
    events = store.events()
    starts = [
        i
        for i, e in enumerate(events)
        if e["kind"] in (EventKind.RUN_START, EventKind.RESUME_REQUEST, EventKind.RESUME)
    ]
    return events[starts[-1] :] if starts else events


def last_safe_outcome(store) -> SafeStateOutcome | None:
    """The safe state recorded for the last segment (engine or guardian), or None."""
    outcome = None
    for e in last_segment_events(store):
        if e["kind"] in (EventKind.SAFE_STATE, EventKind.GUARDIAN_SAFE_STATE):
            outcome = SafeStateOutcome.from_context(e.get("context"))
    return outcome


def ended_safely(store) -> bool:
    """A final status and a safe state whose read-back held, both for the last segment."""
    outcome = last_safe_outcome(store)
    return store.meta("status") in FINAL and outcome is not None and outcome.verified


def run_alarm(path: str | Path) -> str | None:
    """The alarm of a run left unsafe (status ``unsafe``), for any command that touches it; else None."""
    try:
        db = Path(path) / "run.sqlite" if Path(path).is_dir() else Path(path)
        if db.name != "run.sqlite" or not db.is_file():
            return None
    except (OSError, ValueError):  # a name too long, a NUL: no run there (the command said what is wrong with it)
        return None
    try:
        con = sqlite3.connect(
            readonly_uri(db), uri=True, timeout=1.0
        )  # escaped: a '?' or '#' in the path is no URI syntax
        try:
            rows = dict(con.execute("SELECT key, value FROM meta WHERE key IN ('status', 'status_message')").fetchall())
        finally:
            con.close()
    except (sqlite3.Error, UnicodeDecodeError):  # a damaged store: its own command reports the damage
        return None

    if rows.get("status") != json.dumps(str(UNSAFE)):
        return None
    return json.loads(rows.get("status_message", '""')) or "the bench is not verified safe"


def _raise_alarm(store, clock, outcome: SafeStateOutcome | None, text: str, before: str) -> None:
    store.set_meta("status_before_alarm", before)
    store.set_meta("status", UNSAFE)
    store.set_meta("status_message", f"ALARM: the bench is NOT verified safe: {text}")
    store.event(
        clock.now(),
        EventKind.SAFE_STATE_ALARM,
        f"ALARM: the bench is NOT verified safe: {text}",
        None,
        **(outcome.context() if outcome else {}),
    )


def make_safe(
    run_dir: Path, time_scale: float, give_up_s: float = GIVE_UP_S, pause: tuple[float, float] = ROUND_PAUSE_S
) -> SafeStateOutcome | None:
    """Open the run's instruments and apply the safe state until its read-back holds; record it.

    Returns the last outcome (None if nothing had to be done, or no instrument could be opened).
    """
    store = RunStore.open(run_dir)
    try:
        if ended_safely(store):
            return None
        before = store.meta("status")
        if before == UNSAFE:
            before = store.meta("status_before_alarm") or RunStatus.CRASHED
        bench = store.meta("bench_config")
        plan = compile_procedure(load_yaml(store.meta("procedure_text"), store.meta("procedure_file") or "procedure"))
        last_t = max([e["t_bench"] for e in store.events()] + [0.0])
        clock = WallClock(speed=time_scale, start=last_t)
        t0 = time.monotonic()
        alarmed = False
        outcome: SafeStateOutcome | None = None
        rounds = 0
        while True:
            rounds += 1
            faults: list[str] = []
            try:
                inst = instruments.open_instruments(
                    bench, clock, lambda kind, msg, faults=faults: faults.append(msg), partial=True
                )
            except SimulatorGone as exc:  # the simulated instruments no longer exist: nothing is left to make safe
                store.event(clock.now(), EventKind.GUARDIAN, f"the guardian stops: {exc}", None)
                return outcome
            except Exception as exc:  # e.g. the ports are no longer the instruments: nothing may be sent
                inst, open_error = None, str(exc)
            else:
                open_error = ""
            if inst is not None:
                try:
                    outcome = safestate.apply_safe_state(inst, bench, plan.settings, clock.sleep, clock.now, attempts=2)
                finally:
                    inst.close()
            if outcome is not None and outcome.verified:
                died = before not in FINAL
                status = RunStatus.CRASHED if died else before
                store.set_meta("status", status)
                store.set_meta(
                    "status_message",
                    ("controller died; " if died else "")
                    + "made safe by the guardian"
                    + (f" after {rounds} rounds" if rounds > 1 else "")
                    + "; `bench resume` continues",
                )
                store.event(
                    clock.now(),
                    EventKind.GUARDIAN_SAFE_STATE,
                    ("controller died; " if died else "the controller's safe state did not hold; ")
                    + f"the guardian's safe state is {outcome.summary()}",
                    None,
                    rounds=rounds,
                    **outcome.context(),
                )
                return outcome
            text = open_error or (outcome.summary() if outcome else "no instrument could be opened")
            if not alarmed:
                _raise_alarm(store, clock, outcome, f"{text}; the guardian (PID {os.getpid()}) keeps trying", before)
                alarmed = True
            waited = time.monotonic() - t0
            if waited >= give_up_s:
                store.event(
                    clock.now(),
                    EventKind.SAFE_STATE_ALARM,
                    f"ALARM: the guardian gave up after {waited:.0f} s and {rounds} rounds; the bench is NOT "
                    f"verified safe: {text}. Make it safe by hand",
                    None,
                    rounds=rounds,
                )
                return outcome
            time.sleep(min(pause[0] * 2 ** min(rounds - 1, 10), pause[1], max(give_up_s - waited, 0.0)))
    finally:
        store.close()


def main(argv: list[str]) -> int:
    run_dir, pid, scale = Path(argv[0]), int(argv[1]), float(argv[2])
    fd = int(argv[3]) if len(argv) > 3 else -1
    start_ticks = int(argv[4]) if len(argv) > 4 and int(argv[4]) else None
    give_up_s = float(argv[5]) if len(argv) > 5 else GIVE_UP_S
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    lock = adopt(run_dir, fd) if fd >= 0 else None
    adopt_instrument_locks([int(f) for f in argv[6].split(",") if f] if len(argv) > 6 else [])
    try:
        while controller_alive(pid, start_ticks):
            time.sleep(POLL_S)
        make_safe(run_dir, scale, give_up_s)
    finally:
        if lock is not None:
            lock.release()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
