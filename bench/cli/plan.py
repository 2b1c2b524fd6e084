"""``bench plan``: a procedure's steps, counts, duration and data volume, and how well its schedule
separates the library effects."""

from __future__ import annotations

import json

from rich.table import Table

from bench.cli.common import EXIT_OK, add_command, number, out
from bench.cli.run import deep_merge
from bench.core.errors import InputError
from bench.core.formats import format_mb

# Lazy imports (start-up time): each command imports what it runs inside its function, so `bench --help`
# and every command load only what they use (`bench --help` takes about 2 s; importing every layer, 11 s).


def cmd_plan(args) -> int:
    from bench.config.benchconfig import default_limits, load_bench
    from bench.config.benchplan import check_against_bench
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
            deep_merge(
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
