"""``bench resume``: an interrupted run continued from its last completed dwell, on its own instruments
(at new ports with ``--bench``) or, for a dry run, on simulators that carry on where it stopped."""

from __future__ import annotations

from bench.cli.common import (
    DOWNTIME_RANGE_S,
    EXIT_OK,
    TIME_SCALE_RANGE,
    add_command,
    add_run_argument,
    console,
    number,
)
from bench.cli.execute import execute_run
from bench.cli.run import deep_merge, instruments_from, limits_from
from bench.cli.signals import RunSignals
from bench.core.errors import InputError
from bench.core.states import EventKind, RunStatus

# Lazy imports (start-up time): each command imports what it runs inside its function, so `bench --help`
# and every command load only what they use (`bench --help` takes about 2 s; importing every layer, 11 s).


def cmd_resume(args) -> int:
    """As ``cmd_run``: the signal handlers come first, so a signal's exit code is the one of what was done."""
    with RunSignals() as signals:
        return _cmd_resume(args, signals)


def _cmd_resume(args, signals: RunSignals) -> int:
    from bench.config.benchconfig import bench_from_dict
    from bench.config.procedure import compile_procedure
    from bench.config.simconfig import sim_config_from_dict
    from bench.core.clock import WallClock, dry_run_clock
    from bench.core.schema import load_yaml
    from bench.data.store import RunStore
    from bench.sim.simbench import SimulatedBench

    store = RunStore.open(args.run, complete=True)
    sim = lock = None
    try:
        _refuse_half_created(store)  # read-only: a store whose creation stopped has nothing to resume from
        lock = _lock_run(store)  # before anything is read or written: one controller per run
        status = store.meta("status")
        if status == RunStatus.COMPLETED:
            console.print(f"run {args.run} already completed")
            return EXIT_OK
        plan = compile_procedure(load_yaml(store.meta("procedure_text"), store.meta("procedure_file") or "procedure"))
        mode = store.meta("mode")
        if mode == "sim" and getattr(args, "bench", None):
            raise InputError(
                "--bench",
                "--bench",
                args.bench,
                "a hardware run (this one is a dry run on the simulators)",
                "a dry run has no bench config to replace",
            )
        if mode == "sim":
            events = store.events()
            last_t = max([e["t_bench"] for e in events] + [0.0])
            downtime = args.downtime
            clock = dry_run_clock(args.time_scale, start=last_t + downtime)
            cfg = sim_config_from_dict(_sim_dict(store.meta("sim_config")), "run store")
            cfg.seed = int(store.meta("seed", 1)) + 1000 * (len(store.events(EventKind.RESUME)) + 1)
            sim = SimulatedBench(cfg, clock, start_c=_last_chamber_temp(store))
            stored = store.meta("bench_config")
            bench = bench_from_dict(deep_merge(sim.bench_config(**instruments_from(stored)), limits_from(stored)))
        else:
            events = store.events()
            clock = WallClock(speed=args.time_scale or 1.0, start=max([e["t_bench"] for e in events] + [0.0]))
            bench = store.meta("bench_config")
            if getattr(args, "bench", None):
                bench = _replacement_bench(args.bench, bench, plan)

        def identified() -> None:  # the instruments are the run's own: only now is the store written
            signals.check("while the instruments were being identified")  # only identification was sent
            if mode != "sim" and getattr(args, "bench", None):
                store.set_meta("bench_config", bench)  # the guardian and later resumes use the new ports
                store.event(
                    clock.now(),
                    EventKind.RESUME_REQUEST,
                    f"instruments now at the ports of {args.bench}",
                    None,
                    bench_file=str(args.bench),
                    ports=_ports(bench),
                )
            store.mark_running()  # as a new run: a live run to readers, a dead controller to the guardian
            store.event(clock.now(), EventKind.RESUME_REQUEST, f"resume after status {status}")

        signals.check("while the resume was being prepared")
        return execute_run(plan, bench, clock, store, sim, args, lock, signals, identified=identified)
    finally:
        store.close()
        if lock is not None:
            lock.release()
        if sim is not None:
            sim.close()


def _lock_run(store):
    """Take the lock of an existing run (RunLocked, exit 2, if another controller drives it); a stale
    record left by a killed holder is logged and ignored."""
    from bench.data.runlock import RunLock

    lock = RunLock.acquire(store.dir, "resume")
    stale = lock.stale_text()
    if stale:
        console.print(stale, style="yellow", highlight=False)
        last_t = max([e["t_bench"] for e in store.events()] + [0.0])  # logged where the run stopped
        store.event(last_t, EventKind.STALE_LOCK, stale)
    return lock


RESUME_NEEDS = ("mode", "bench_config")  # what `bench run` stores before the run starts, and a resume reads
SIM_RESUME_NEEDS = ("sim_config", "seed")


def _refuse_half_created(store) -> None:
    """A store whose `bench run` stopped while creating it (a full disk) lacks what a resume needs: refused,
    exit 2, naming what is missing and saying the run is ``not_started``, before the store is touched."""
    from bench.data.store import observed_status

    meta = store.all_meta()
    needs = RESUME_NEEDS + (SIM_RESUME_NEEDS if meta.get("mode") == "sim" else ())
    missing = [k for k in needs if meta.get(k) is None]
    if not missing:
        return
    status, _ = observed_status(store.dir, meta.get("status"))
    raise InputError(
        str(store.file),
        None,
        f"status {status}: no {', '.join('meta.' + k for k in missing)} in the store "
        "(its `bench run` stopped while creating it, before the run started; nothing was measured)",
        "a run store that `bench run` created completely; start the run again with `bench run` "
        "(--replace to reuse the name)",
        "nothing to resume",
    )


def _ports(bench: dict) -> dict:
    ch = bench["chamber"]
    chamber = f"{ch['host']}:{ch['port']}" if ch.get("transport") == "tcp" else str(ch.get("port"))
    daq = bench["daq"].get("port") if (bench["daq"].get("kind") or "box") == "box" else bench["daq"]["scpi"]["resource"]
    ports = {"chamber": chamber, "rate_table": bench["rate_table"]["port"], "daq": daq}
    if (bench.get("dut_power") or {}).get("kind") == "scpi":
        ports["dut_power"] = bench["dut_power"]["resource"]
    return ports


def _replacement_bench(path: str, old: dict, plan) -> dict:
    """A new bench config for a resumed hardware run: the same bench, its instruments on other ports.

    Ports and addresses may change; the register map and the limits the run was planned against
    may not (the procedure is re-checked against the new limits, and a different map is refused).
    """
    from bench.config.benchconfig import load_bench
    from bench.config.benchplan import check_against_bench

    new = load_bench(path)
    if new["chamber"]["map"] != old["chamber"]["map"]:
        raise InputError(
            path,
            "chamber.map",
            new["chamber"]["map"],
            f"{old['chamber']['map']} (the run's register map)",
            "a resumed run continues on the same instruments",
        )
    check_against_bench(plan, new)
    return new


def _sim_dict(d: dict) -> dict:
    g = dict(d.get("gyro", {}))
    g["effects"] = {
        k: {p: v for p, v in params.items() if not p.startswith("_")} for k, params in (g.get("effects") or {}).items()
    }
    return dict(d, gyro=g)


def _last_chamber_temp(store) -> float | None:
    """The last chamber reading (readings missed in a communication outage are skipped)."""
    rows = store.monitor_rows(with_chamber_reading=True)
    return float(rows[-1, 2]) if len(rows) else None


def register(sub) -> None:
    """Add this module's subcommands to the ``bench`` parser."""
    s = add_command(
        sub,
        "resume",
        "continue an interrupted run from its last completed dwell",
        """
bench resume demo-paper-2014                       # a run name in runs/
bench resume runs/20261214T063000Z-paper-2014 --downtime 3600
bench resume my-dut --runs /data/runs --bench bench-new-ports.yaml
""",
    )
    add_run_argument(s)
    s.add_argument(
        "--downtime",
        type=number("--downtime", *DOWNTIME_RANGE_S),
        default=60.0,
        metavar="SECONDS",
        help="dry runs: simulated seconds the bench was left alone (0 to 30 days; default 60)",
    )
    s.add_argument(
        "--bench",
        metavar="BENCH.yaml",
        help="hardware runs: a bench config with the instruments' new ports (same map and limits)",
    )
    s.add_argument(
        "--time-scale",
        type=number("--time-scale", *TIME_SCALE_RANGE),
        default=None,
        metavar="N",
        help="pace on the wall clock N times faster than real time (as for run)",
    )
    s.add_argument("--no-guard", action="store_true", help="hardware mode: no guardian process")
    s.add_argument("--json", action="store_true", help="progress and result as JSON lines on stdout")
    s.add_argument("--quiet", action="store_true", help="no live display")
    s.set_defaults(func=cmd_resume)
