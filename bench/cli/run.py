"""``bench plan``, ``bench run`` and ``bench resume``: from a procedure to a run store."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sqlite3
import sys
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

from rich.table import Table

from bench.cli.common import (
    DOWNTIME_RANGE_S,
    EXIT_ABORTED,
    EXIT_FAILED,
    EXIT_OK,
    EXIT_UNSAFE,
    FAULT_RATE_RANGE,
    MAX_SEED,
    TIME_SCALE_RANGE,
    add_command,
    add_fault_option,
    add_run_argument,
    console,
    number,
    out,
    run_name,
)
from bench.control.runsummary import format_mb
from bench.core.errors import BenchError, InputError
from bench.core.states import EventKind, RunStatus

# Lazy imports (start-up time): each command imports what it runs inside its function, so `bench --help`
# and every command load only what they use (`bench --help` takes about 2 s; importing every layer, 11 s).


def cmd_plan(args) -> int:
    from bench.config.benchconfig import check_against_bench, default_limits, load_bench
    from bench.config.procedure import load_procedure
    from bench.control.estimate import estimate
    from bench.control.steps import describe

    plan = load_procedure(args.procedure)
    if args.bench:
        bench = load_bench(args.bench)
    elif args.sim_config:
        from bench.config.benchconfig import bench_from_dict
        from bench.config.simconfig import bench_limits, load_sim_config

        bench = bench_from_dict(
            _merge(
                {
                    "chamber": {"transport": "tcp", "port": 502},
                    "rate_table": {"port": "loop://"},
                    "daq": {"port": "loop://"},
                },
                bench_limits(load_sim_config(args.sim_config)),
            )
        )
    else:
        bench = default_limits()
    check_against_bench(plan, bench)
    if args.noise_mv is not None and not args.separability:
        raise InputError(
            "--noise-mv",
            "--noise-mv",
            f"{args.noise_mv:g}",
            "--noise-mv together with --separability",
            "the DUT noise is only used by the separability table",
        )
    if args.separability:
        return _plan_separability(args, plan)
    est = estimate(plan, bench)
    summary = {
        "procedure": plan.name,
        "file": args.procedure,
        "sha256": plan.sha256,
        "temperatures_c": plan.temperatures,
        "stages": len(plan.temperatures),
        "dwells": len(plan.dwells),
        "recorded_dwells": len(plan.recorded_dwells),
        "dwells_per_stage": len(plan.dwells) // max(len(plan.temperatures), 1),
        "steps": len(plan.steps),
        "estimated_duration_s": est["duration_s"],
        "estimated_samples": est["samples"],
        "estimated_store_bytes": est["store_bytes"],
        "channels": list(plan.channels),
        "sample_rate_hz": plan.settings["sample_rate_hz"],
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return EXIT_OK
    t = Table(title=f"plan: {plan.name}  ({args.procedure})")
    t.add_column("#", justify="right")
    t.add_column("step")
    t.add_column("expected", justify="right")
    collapsed = []
    for s, d in zip(plan.steps, est["step_durations_s"], strict=True):
        if collapsed and s.kind == "dwell" and collapsed[-1][0] == "dwell":
            collapsed[-1][1].append((s, d))
        else:
            collapsed.append((s.kind, [(s, d)]))
    for kind, items in collapsed:
        if kind == "dwell" and len(items) > 1:
            rates = [s.rate_dps for s, _ in items]
            t.add_row(
                f"{items[0][0].index}–{items[-1][0].index}",
                f"{len(items)} dwells {rates[0]:+g} … {rates[-1]:+g} °/s at {items[0][0].temperature_c:g} °C",
                f"{sum(d for _, d in items) / 60:.1f} min",
            )
        else:
            for s, d in items:
                t.add_row(str(s.index), describe(s), f"{d / 60:.1f} min")
    out.print(t)
    out.print(f"temperatures: {', '.join(f'{x:g}' for x in plan.temperatures)} °C  ({len(plan.temperatures)})")
    out.print(
        f"dwells: {len(plan.dwells)} ({summary['dwells_per_stage']} per temperature), "
        f"recorded: {len(plan.recorded_dwells)}"
    )
    out.print(f"estimated duration: {est['duration_s'] / 3600:.2f} h of bench time")
    out.print(
        f"estimated data: {est['samples']:,} samples per channel, "
        f"about {format_mb(est['store_bytes'])} in the run store"
    )
    return EXIT_OK


def _plan_separability(args, plan) -> int:
    """How well the planned schedule separates every pair of library effects, and the smallest detected
    amplitude of each (docs/effects.md, "Experiment design")."""
    from bench.config.simconfig import load_sim_config
    from bench.diagnosis.separability import planned_problem, separability

    sim = load_sim_config(args.sim_config) if args.sim_config else None
    result = {"procedure": plan.name, "file": args.procedure, **separability(planned_problem(plan, sim, args.noise_mv))}
    if args.json:
        print(json.dumps(result, indent=2))
        return EXIT_OK
    t = Table(
        title=f"smallest detected amplitude: {plan.name}  (white noise {result['noise_mv']:g} mV, "
        f"{result['n_blocks']} blocks, ΔBIC {result['delta_bic']:g})"
    )
    t.add_column("effect")
    t.add_column("form")
    t.add_column("parameter")
    t.add_column("detected from", justify="right")
    for e in result["effects"]:
        t.add_row(e["effect"], e["form"] or "—", e["parameter"], f"{e['detection_amplitude']:.3g} {e['unit']}")
    out.print(t)
    t = Table(
        title=f"separability after the baseline: {plan.name}  (separated: correlation below the limit at "
        f"{result['interest']:g}× the detection amplitude, margin {result['confound_margin']:g})"
    )
    t.add_column("effect")
    t.add_column("effect")
    t.add_column("correlation", justify="right")
    t.add_column("limit", justify="right")
    t.add_column("separated")
    t.add_column("table")
    for p in sorted(result["pairs"], key=lambda p: -p["correlation"]):
        t.add_row(
            p["effects"][0],
            p["effects"][1],
            f"{p['correlation']:.3f}",
            f"{p['limit']:.3f}",
            "yes" if p["separated"] else "[bold red]no[/]",
            "●" if p["confounding_table"] else "",
        )
    out.print(t)
    bad = [p["effects"] for p in result["pairs"] if p["confounding_table"] and not p["separated"]]
    out.print("confounding-table pairs not separated: " + (", ".join("/".join(b) for b in bad) if bad else "none"))
    return EXIT_OK


# ---------------------------------------------------------------------------------------------
# run / resume
# ---------------------------------------------------------------------------------------------


class _Signals:
    """First SIGINT/SIGTERM: abort through the safe state. A second one does not skip it."""

    def __init__(self, engine=None):
        self.engine = engine
        self.count = 0
        self.signum = None

    def attach(self, engine) -> None:
        """Forward signals to this engine from now on; one that came before it aborts it at once."""
        self.engine = engine
        if self.count:
            engine.request_abort()

    def check(self, stage: str) -> None:
        """Raise Interrupted if a signal came while the run was being set up (nothing moved yet)."""
        if self.count:
            raise Interrupted(self.signum, stage)

    def __enter__(self):
        self._old = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc):
        if self.engine is None:
            restore_signal_handlers(self._old)
            return
        # a run was driven: its status (and exit code) is decided. A signal from now on (the third of
        # three Ctrl-C, arriving once the safe state is done) is told it came too late, instead of
        # raising KeyboardInterrupt and turning "aborted, made safe" (exit 4) into 128+N. The handlers
        # before the run come back when the command has returned its exit code (bench.cli.main).
        _AFTER_RUN.append(self._old)
        for s in self._old:
            signal.signal(s, _after_run)

    def _handle(self, signum, frame):
        # only a flag and a raw write here: the handler can interrupt rich (or an import) in the main
        # thread, and re-entering it there raised ImportError and turned an abort into "failed"
        self.count += 1
        self.signum = self.signum or signum
        if self.engine is None:
            text = f"{signal.Signals(signum).name}: stopping before the run starts…"
        else:
            self.engine.request_abort()
            text = (
                f"{signal.Signals(signum).name}: aborting through the safe state…"
                if self.count == 1
                else "safe state in progress; it will not be skipped"
            )
        with contextlib.suppress(OSError):
            os.write(2, (text + "\n").encode())


_AFTER_RUN: list[dict] = []  # the handlers to restore once the command that ran has returned


def _after_run(signum, frame) -> None:
    with contextlib.suppress(OSError):
        os.write(2, f"{signal.Signals(signum).name}: the run has ended already; its outcome stands\n".encode())


def restore_signal_handlers(old: dict | None = None) -> None:
    """Put back the handlers a run replaced: ``old``, or those kept after a run until its command returned."""
    for handlers in [old] if old is not None else reversed(_AFTER_RUN):
        for s, h in handlers.items():
            signal.signal(s, h)
    if old is None:
        _AFTER_RUN.clear()


class Interrupted(BenchError):
    """SIGINT/SIGTERM while a run was being set up: nothing was sent to the instruments (exit 128+N)."""

    def __init__(self, signum: int, stage: str):
        self.exit_code = 128 + int(signum)
        super().__init__(
            f"{signal.Signals(signum).name} {stage}: the run did not start, nothing was sent to the instruments"
        )


def _display(args, title: str, virtual: bool):
    from bench.cli.display import JsonDisplay, QuietDisplay, RichDisplay

    if getattr(args, "json", False):
        return JsonDisplay()
    if getattr(args, "quiet", False) or (not sys.stderr.isatty() and not os.environ.get("BENCH_FORCE_LIVE")):
        return QuietDisplay()
    return RichDisplay(title, virtual)


def _execute(
    plan,
    bench: dict,
    clock,
    store,
    sim,
    args,
    lock=None,
    signals: _Signals | None = None,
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
    instruments = open_instruments(
        bench, clock, fault, run=str(store.dir)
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
        with display, contextlib.nullcontext() if signals is not None else _Signals(engine):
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
        console.print(
            f"run {status}: {store.dir}  ({result['dwells']} dwells, {bench_s / 3600:.2f} h bench time in "
            f"{wall:.1f} s wall"
            + (f", ×{result['sim_to_wall']:.0f}" if clock.is_virtual else "")
            + f", store {format_mb(result['store_bytes'])})"
        )
        if result["message"]:
            console.print(f"  {result['message']}", highlight=False)
        if not isinstance(display, RichDisplay):  # the live panel already ended with these lines
            for k, v in ending_lines(engine.safe_outcome, status, "", store.dir, run_counts(store)):
                if k != "ended":
                    console.print(f"  {k}: {v}", highlight=False, soft_wrap=True)
    return _exit_code(status)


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


def start_sim(sim_config_path, clock, seed=None, fault_setups=None, fault_rate=None, channels=None):
    """The simulated bench of a sim config; its DAQ box has the config's ``daq.channels``, else ``channels``."""
    from bench.config.simconfig import load_sim_config
    from bench.sim.simbench import SimulatedBench

    cfg = load_sim_config(sim_config_path)
    if cfg.daq_channels is None and channels is not None:
        cfg.daq_channels = channels  # stored with the sim config: a resume builds the same box
    if seed is not None:
        cfg.seed = seed
    if fault_setups:
        cfg.faults["setups"] = list(cfg.faults.get("setups") or []) + list(fault_setups)
    if fault_rate:
        cfg.faults["random_rate_per_h"] = fault_rate
    from bench.core.schema import did_you_mean
    from drivers.faults import NAMED_SETUPS

    for name in cfg.faults.get("setups") or []:
        if name not in NAMED_SETUPS:
            raise InputError(
                "--fault",
                "faults.setups",
                name,
                ", ".join(NAMED_SETUPS) + " (`--fault list` says what each does)",
                "unknown fault setup" + did_you_mean(name, NAMED_SETUPS),
            )
    return cfg, SimulatedBench(cfg, clock)


def cmd_run(args) -> int:
    """Installs its signal handlers before anything slow (imports, reading inputs, creating the store):
    a signal then never leaves a traceback, and the exit code is the one of the status it stores."""
    with _Signals() as signals:
        return _cmd_run(args, signals)


def _cmd_run(args, signals: _Signals) -> int:
    from bench.config.benchconfig import bench_from_dict, check_against_bench, load_bench
    from bench.config.procedure import load_procedure
    from bench.core.clock import WallClock, dry_run_clock
    from bench.data.store import RunStore

    if bool(args.sim) == bool(args.bench):
        raise InputError(
            "command line",
            "--sim/--bench",
            "both" if args.sim else "neither",
            "exactly one of --sim (dry run on the simulators) or --bench BENCH.yaml (hardware)",
        )
    if not args.sim:
        _refuse_sim_options(args)
    plan = load_procedure(args.procedure)
    bench_file = load_bench(args.bench) if args.bench else None
    if bench_file is not None:
        check_against_bench(plan, bench_file)
    runs = Path(args.runs)
    name = run_name(args.name) if args.name is not None else _default_run_name(runs, plan.name)
    run_dir = runs / name
    from bench.data.outputs import check_run_dir

    check_run_dir(run_dir)
    replacing = args.name is not None and run_dir.exists()  # a default name taken meanwhile moves on to a free suffix
    if replacing:
        if not args.replace:
            raise InputError(str(run_dir), "--name", name, "a new run name, or --replace", "run directory exists")
        if (run_dir / "run.lock").exists():
            from bench.data.runlock import RunLock

            RunLock.acquire(run_dir, "run --replace", guardian_wait_s=0.0).release()  # refused while it is driven
        from bench.data.rundir import check_replaceable

        check_replaceable(run_dir)  # deleted just before the new store is created, once all else is valid
    sim = None
    if args.sim:
        # a dry run is as fast as the machine allows, or paced on the wall clock with --time-scale
        clock = dry_run_clock(args.time_scale)
        simcfg, sim = start_sim(
            args.sim_config, clock, args.seed, args.fault, args.fault_rate, channels=max(2, *plan.channels)
        )  # the fixture the procedure needs
        overrides = load_bench(args.sim_bench) if getattr(args, "sim_bench", None) else None
        bench = bench_from_dict(_merge(sim.bench_config(**_instruments_from(overrides)), _limits_from(overrides)))
        check_against_bench(plan, bench)
    else:
        clock = WallClock(speed=args.time_scale or 1.0)
        bench = bench_file
    if replacing and run_dir.exists():  # only what --replace was checked for; never a directory made since
        from bench.data.rundir import remove_run_store

        remove_run_store(run_dir)
    signals.check("while the run was being prepared")
    lock, store = None, None
    try:
        lock, run_dir = lock_new_run(run_dir, default_name=args.name is None)
        store = RunStore.create(run_dir)
        store.set_meta("procedure_text", plan.text)
        store.set_meta("procedure_file", str(args.procedure))
        store.set_meta("procedure_sha256", plan.sha256)
        store.set_meta("bench_config", bench)
        store.set_meta("mode", "sim" if sim else "hardware")
        store.set_meta("duts", [d.to_json() for d in plan.duts])
        if sim is not None:
            store.set_meta("sim_config", simcfg.to_dict())
            store.set_meta("seed", simcfg.seed)
        store.mark_running()
        try:
            signals.check("while the run store was being created")
            return _execute(plan, bench, clock, store, sim, args, lock, signals)
        except BaseException as exc:
            _record_not_started(store, exc)
            raise
    finally:
        if store is not None:
            store.close()
        if lock is not None:
            lock.release()
        if sim is not None:
            sim.close()


def lock_new_run(run_dir: Path, default_name: bool = False) -> tuple:
    """Create the run directory and take its lock before anything is written into it; return both.

    A default name taken meanwhile by another `bench run` (two started in the same second) moves on
    to the next free suffix; a name the user gave is refused instead."""
    from bench.data.runlock import RunLock

    base = run_dir
    for n in range(2, 2 + MAX_NAME_SUFFIX):
        try:
            run_dir.mkdir(parents=True)
            break
        except FileExistsError:
            if not default_name:
                raise InputError(
                    str(run_dir),
                    "--name",
                    run_dir.name,
                    "a new run name, or --replace",
                    "run directory exists (created by another `bench run` just now)",
                ) from None
            run_dir = base.with_name(f"{base.name}-{n}")
    else:
        raise InputError(
            str(base),
            "--name",
            f"{MAX_NAME_SUFFIX} runs of this name in one second",
            "a run name (--name)",
            "no free default run name",
        )
    return RunLock.acquire(run_dir, "run"), run_dir


MAX_NAME_SUFFIX = 100  # default run names tried per second (timestamp-procedure, then -2, -3, …)


def _default_run_name(runs: Path, procedure: str) -> str:
    """Timestamp and procedure name, with the first free suffix if that run exists already."""
    base = f"{datetime.now(timezone.utc).strftime('%Y%m%dT%H%M%SZ')}-{run_name(procedure)}"  # checked when read
    for n in range(1, 1 + MAX_NAME_SUFFIX):
        name = base if n == 1 else f"{base}-{n}"
        if not (runs / name).exists():
            return name
    return base  # all taken: lock_new_run says so


SIM_ONLY_OPTIONS = ("sim_config", "sim_bench", "seed", "fault", "fault_rate")


def _refuse_sim_options(args) -> None:
    """Options of the simulated bench mean nothing on hardware: refused rather than silently ignored."""
    for dest in SIM_ONLY_OPTIONS:
        if getattr(args, dest, None) is not None:
            option = "--" + dest.replace("_", "-")
            raise InputError(
                "command line",
                option,
                f"{option} with --bench",
                "it only with --sim",
                f"option {option} is only for dry runs (--sim)",
            )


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


def _record_not_started(store, exc: BaseException) -> None:
    """A run refused before its engine started says so, instead of staying ``running``."""
    try:
        if store.meta("status") == RunStatus.RUNNING and not store.events(EventKind.RUN_START):
            store.set_meta("status", RunStatus.NOT_STARTED)
            store.set_meta(
                "status_message", f"never started: {exc}" if str(exc) else f"never started ({type(exc).__name__})"
            )
    except sqlite3.Error:
        pass  # the store itself is unusable (full or read-only disk): its status is inferred when read


def _instruments_from(bench: dict | None) -> dict:
    """The sample source and DUT power a bench config chooses (daq.kind, dut_power.kind), for the
    simulated bench to serve: a dry run drives the same kinds of instrument as the bench will."""
    if not bench:
        return {}
    return {
        "daq": (bench.get("daq") or {}).get("kind") or "box",
        "dut_power": (bench.get("dut_power") or {}).get("kind") or "daq",
    }


def _limits_from(bench: dict | None) -> dict:
    if not bench:
        return {}
    return {"chamber": {"limits": bench["chamber"]["limits"], "safe_setpoint_c": bench["chamber"]["safe_setpoint_c"]}}


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out.get(k, {}), v) if isinstance(v, dict) else v
    return out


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


def cmd_resume(args) -> int:
    """As ``cmd_run``: the signal handlers come first, so a signal's exit code is the one of what was done."""
    with _Signals() as signals:
        return _cmd_resume(args, signals)


def _cmd_resume(args, signals: _Signals) -> int:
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
            bench = bench_from_dict(_merge(sim.bench_config(**_instruments_from(stored)), _limits_from(stored)))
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
        return _execute(plan, bench, clock, store, sim, args, lock, signals, identified=identified)
    finally:
        store.close()
        if lock is not None:
            lock.release()
        if sim is not None:
            sim.close()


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
    from bench.config.benchconfig import check_against_bench, load_bench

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
        "plan",
        "validate a procedure and show its steps, counts, duration and data volume",
        """
bench plan procedures/paper-2014.yaml                      # against the default limits
bench plan procedures/paper-2014.yaml --bench bench.yaml   # against your instruments' limits
bench plan procedures/smoke.yaml --json                    # the summary as JSON
bench plan procedures/paper-2014.yaml --separability       # which library effects the schedule tells apart
""",
    )
    s.add_argument("procedure", metavar="PROCEDURE", help="procedure YAML file (docs/procedure-format.md)")
    s.add_argument(
        "--bench", metavar="BENCH.yaml", help="bench config whose instrument limits the procedure must respect"
    )
    s.add_argument(
        "--sim-config",
        metavar="SIM.yaml",
        help="estimate for this simulated bench (its chamber and DUT-mount constants)",
    )
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.add_argument(
        "--separability",
        action="store_true",
        help="for every pair of library effects, how well the schedule separates them after the baseline, "
        "and the smallest amplitude of each that the diagnosis would detect (docs/effects.md)",
    )
    s.add_argument(
        "--noise-mv",
        type=number("--noise-mv", 0.001, 1000.0),
        default=None,
        metavar="MV",
        help="with --separability: the DUT's white noise per sample, mV (0.001 to 1000; default: the sim "
        "config's gyro.noise_mv, 2 mV)",
    )
    s.set_defaults(func=cmd_plan)

    s = add_command(
        sub,
        "run",
        "run a procedure (dry run on the simulators with --sim, or on hardware)",
        """
bench run procedures/smoke.yaml --sim                                  # dry run, as fast as possible
bench run procedures/paper-2014.yaml --sim --time-scale 600            # dry run paced to watch it
bench run procedures/paper-2014.yaml --sim --fault lossy-daq --seed 7  # with an injected fault
bench run procedures/paper-2014.yaml --bench bench.yaml --name dut42   # on the real instruments
""",
    )
    s.add_argument("procedure", metavar="PROCEDURE", help="procedure YAML file (docs/procedure-format.md)")
    s.add_argument("--sim", action="store_true", help="start the simulated doubles and run on a virtual clock")
    s.add_argument("--sim-config", metavar="SIM.yaml", help="physics and faults of the simulated bench (YAML)")
    s.add_argument("--sim-bench", metavar="BENCH.yaml", help="bench config whose limits apply to a dry run")
    s.add_argument("--bench", metavar="BENCH.yaml", help="bench config of real instruments (runs on the wall clock)")
    s.add_argument("--runs", default="runs", metavar="DIR", help="directory of run stores (default: runs/)")
    s.add_argument("--name", help="run name, a directory in --runs (default: UTC timestamp and procedure name)")
    s.add_argument(
        "--replace",
        action="store_true",
        help="delete an existing run store of that name first (only a run store, never another folder)",
    )
    s.add_argument(
        "--seed",
        type=number("--seed", 0, MAX_SEED, integer=True),
        help=f"override the sim config seed (0 to {MAX_SEED})",
    )
    add_fault_option(s)
    s.add_argument(
        "--fault-rate",
        type=number("--fault-rate", *FAULT_RATE_RANGE),
        metavar="PER_HOUR",
        help="random transient faults per hour of bench time (0 to 1000)",
    )
    s.add_argument(
        "--time-scale",
        type=number("--time-scale", *TIME_SCALE_RANGE),
        default=None,
        metavar="N",
        help="pace the run on the wall clock N times faster than real time (1 to 10000): with --bench against "
        "`bench sim --speed N`; with --sim to watch a dry run (default: as fast as possible)",
    )
    s.add_argument("--json", action="store_true", help="progress and result as JSON lines on stdout")
    s.add_argument("--quiet", action="store_true", help="no live display")
    s.add_argument(
        "--no-guard",
        action="store_true",
        help="hardware mode: do not start the guardian that makes the bench safe if this process dies",
    )
    s.set_defaults(func=cmd_run)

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
