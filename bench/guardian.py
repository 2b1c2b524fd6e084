"""The guardian: a small process that outlives the controller and makes the bench safe if it dies.

`bench run --bench` and `bench resume` of a hardware run start it in its own session. It
ignores Ctrl-C, which is the controller's to handle, and waits for the controller's process to
end. If the run store then shows a final status and a safe-state record for the last segment,
the controller ended properly, and the guardian exits. Otherwise the controller died (kill -9, an
OOM kill, a crash of the interpreter). The guardian then opens the instruments from the bench
config recorded in the run store, applies the same safe state as the engine, and records what it
did in the store's event log.

It complements the instruments' own watchdogs (docs/bench-config.md: `rate_table.watchdog`,
`daq.watchdog`). The watchdogs act even if the whole computer dies. The guardian also covers
the chamber, which has no such time-out.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

POLL_S = 0.2
FINAL = {"completed", "stopped", "aborted", "failed"}


def controller_alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie, killed but not yet reaped, counts as dead)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        return state != "Z"
    except (OSError, IndexError):
        return True


def spawn(run_dir: Path, time_scale: float) -> subprocess.Popen:
    """Start the guardian of this controller's run."""
    return subprocess.Popen([sys.executable, "-m", "bench.guardian", str(run_dir), str(os.getpid()), str(time_scale)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)


def ended_safely(store) -> bool:
    events = store.events()
    starts = [i for i, e in enumerate(events) if e["kind"] in ("run_start", "resume_request", "resume")]
    last = starts[-1] if starts else 0
    safe = any(e["kind"] == "safe_state" for e in events[last:])
    return store.meta("status") in FINAL and safe


def make_safe(run_dir: Path, time_scale: float) -> dict[str, str]:
    """Open the run's instruments and apply the safe state; record it in the run store."""
    from bench.clock import WallClock
    from bench.instruments import open_instruments
    from bench.safestate import apply_safe_state
    from bench.procedure import compile_procedure
    from bench.schema import load_yaml
    from bench.store import RunStore

    store = RunStore.open(run_dir)
    try:
        if ended_safely(store):
            return {}
        bench = store.meta("bench_config")
        plan = compile_procedure(load_yaml(store.meta("procedure_text"), store.meta("procedure_file") or "procedure"))
        last_t = max([e["t_bench"] for e in store.events()] + [0.0])
        clock = WallClock(speed=time_scale, start=last_t)
        faults: list[str] = []
        try:
            inst = open_instruments(bench, clock, lambda kind, msg: faults.append(msg))
        except Exception as exc:
            store.event(clock.now(), "guardian", f"controller died; the guardian could not open the instruments: {exc}")
            return {"open": f"FAILED: {exc}"}
        try:
            results = apply_safe_state(inst, bench, plan.settings, clock.sleep, clock.now)
        finally:
            inst.close()
        failed = {k: v for k, v in results.items() if not v.startswith("ok")}
        store.set_meta("status", "crashed")
        store.set_meta("status_message", "controller died; made safe by the guardian; `bench resume` continues")
        # the event last: whoever sees it also sees the status
        store.event(clock.now(), "guardian_safe_state",
                    "controller died; the guardian applied the safe state: " +
                    ("all actions ok" if not failed else "; ".join(f"{k} {v}" for k, v in failed.items())), None, **results)
        return results
    finally:
        store.close()


def main(argv: list[str]) -> int:
    run_dir, pid, scale = Path(argv[0]), int(argv[1]), float(argv[2])
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while controller_alive(pid):
        time.sleep(POLL_S)
    make_safe(run_dir, scale)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
