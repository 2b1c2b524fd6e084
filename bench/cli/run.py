"""``bench run``: a procedure run into a new run store, on the simulators (a dry run) or on hardware.

Beside it: ``bench.cli.execute`` drives a segment of a run (this one, or a ``bench resume``), with the
signal handling of ``bench.cli.signals``; ``bench plan`` and ``bench resume`` are ``bench.cli.plan``
and ``bench.cli.resume``."""

from __future__ import annotations

import sqlite3
from datetime import datetime, timezone
from pathlib import Path

from bench.cli.common import (
    FAULT_RATE_RANGE,
    MAX_SEED,
    TIME_SCALE_RANGE,
    add_command,
    add_fault_option,
    number,
    run_name,
)
from bench.cli.execute import execute_run
from bench.cli.signals import RunSignals
from bench.core.errors import InputError, InstrumentError
from bench.core.states import EventKind, RunStatus

# Lazy imports (start-up time): each command imports what it runs inside its function, so `bench --help`
# and every command load only what they use (`bench --help` takes about 2 s; importing every layer, 11 s).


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
    with RunSignals() as signals:
        return _cmd_run(args, signals)


def _cmd_run(args, signals: RunSignals) -> int:
    from bench.config.benchconfig import bench_from_dict, load_bench
    from bench.config.benchplan import check_against_bench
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
        bench = bench_from_dict(deep_merge(sim.bench_config(**instruments_from(overrides)), limits_from(overrides)))
        check_against_bench(plan, bench)
    else:
        clock = WallClock(speed=args.time_scale or 1.0)
        bench = bench_file
    if replacing and run_dir.exists():  # only what --replace was checked for; never a directory made since
        from bench.data.rundir import remove_run_store

        remove_run_store(run_dir)
    signals.check("while the run was being prepared")
    lock, store = None, None
    identified: list[bool] = []  # the instruments were accepted: the run store is kept whatever follows
    discard = False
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
            return execute_run(
                plan, bench, clock, store, sim, args, lock, signals, identified=lambda: identified.append(True)
            )
        except BaseException as exc:
            # an instrument unreachable or not the one named: nothing was sent, nothing is kept (the name stays free)
            discard = isinstance(exc, InstrumentError) and not identified
            if not discard:
                _record_not_started(store, exc)
            raise
    finally:
        if store is not None:
            store.close()
        if lock is not None:
            lock.release()
        if discard:
            from bench.data.rundir import remove_run_store

            remove_run_store(run_dir)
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


def instruments_from(bench: dict | None) -> dict:
    """The sample source and DUT power a bench config chooses (daq.kind, dut_power.kind), for the
    simulated bench to serve: a dry run drives the same kinds of instrument as the bench will."""
    if not bench:
        return {}
    return {
        "daq": (bench.get("daq") or {}).get("kind") or "box",
        "dut_power": (bench.get("dut_power") or {}).get("kind") or "daq",
    }


def limits_from(bench: dict | None) -> dict:
    """The chamber limits and safe setpoint a bench config sets, for the simulated chamber to enforce."""
    if not bench:
        return {}
    return {"chamber": {"limits": bench["chamber"]["limits"], "safe_setpoint_c": bench["chamber"]["safe_setpoint_c"]}}


def deep_merge(a: dict, b: dict) -> dict:
    """``a`` updated by ``b``, mapping by mapping (a sim config's keys over the defaults)."""
    out = dict(a)
    for k, v in b.items():
        out[k] = deep_merge(out.get(k, {}), v) if isinstance(v, dict) else v
    return out


def register(sub) -> None:
    """Add this module's subcommands to the ``bench`` parser."""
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
