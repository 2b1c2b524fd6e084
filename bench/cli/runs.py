"""``bench runs``: the runs in a runs directory, with status, progress, start and end."""

from __future__ import annotations

import json
from pathlib import Path

from rich.table import Table
from rich.text import Text

from bench.cli.common import EXIT_OK, add_command, add_runs_directory, out, runs_directory
from bench.core.errors import Argument, InputError
from bench.core.formats import format_duration, format_mb, format_span, iso_time
from bench.core.terminal import labelled

STATUS_STYLE = {
    "completed": "green",
    "running": "cyan",
    "stopped": "yellow",
    "aborted": "yellow",
    "interrupted": "yellow",
    "failed": "red",
    "crashed": "red",
    "unsafe": "bold red",
    "not_started": "dim",
    "unreadable": "red",
}


def cmd_runs(args) -> int:
    from bench.control.runsummary import format_progress, list_runs  # lazy: start-up time (the store reader)

    root = Path(runs_directory(args))
    if not root.is_dir():
        raise InputError(
            str(root),
            Argument("DIR"),
            "no such directory" if not root.exists() else "not a directory",
            "a directory of run stores (`bench run --runs DIR` writes them; default runs/)",
        )
    runs = list_runs(root)
    if args.json:
        print(json.dumps([_json(r) for r in runs], indent=2))
        return EXIT_OK
    if not runs:
        out.print(f"no runs in {root}/")
        return EXIT_OK
    t = Table(
        title=f"runs in {root}/ (newest first)",
        caption="dwells: stored / planned (and steps done, while not complete); times UTC",
        box=None,
        padding=(0, 1),
        pad_edge=False,
    )
    for c, justify in (
        ("run", "left"),
        ("status", "left"),
        ("dwells", "right"),
        ("started", "left"),
        ("ended", "left"),
        ("bench time", "right"),
        ("store", "right"),
    ):
        if c == "run":
            t.add_column(c, min_width=12, overflow="fold")
        else:
            t.add_column(c, justify=justify, no_wrap=True)
    for r in runs:
        style = STATUS_STYLE.get(r.status, "")
        started, ended = format_span(r.started_wall, r.ended_wall)
        if r.running:
            ended = f"ETA {format_span(r.started_wall, r.finish_wall)[1]}" if r.finish_wall else "…"
        t.add_row(
            r.name,
            Text(r.status, style=style),
            format_progress(r),
            started,
            ended,
            format_duration(r.t_bench_s) if not r.error else "—",
            format_mb(r.store_bytes),
        )
    out.print(t)
    for r in runs:
        if r.error:
            out.print(Text("  ") + labelled(r.name + ":", "red", r.error), highlight=False)
    return EXIT_OK


def _json(r) -> dict:
    """A run's summary as JSON, with ISO times beside the POSIX ones."""
    d = r.as_dict()
    for key in ("started_wall", "updated_wall", "ended_wall", "finish_wall"):
        d[key.replace("_wall", "_iso")] = iso_time(d[key])
    return d


def register(sub) -> None:
    """Add ``bench runs`` to the ``bench`` parser."""
    s = add_command(
        sub,
        "runs",
        "list the runs in a runs directory with status, progress, start and end",
        """
bench runs                 # the runs in runs/
bench runs /data/runs
bench runs --runs /data/runs   # the same, as the other commands take it
bench runs --json          # for scripts
""",
    )
    add_runs_directory(s, "DIR", "directory of run stores; stores are only read")
    s.add_argument("--json", action="store_true", help="print the list as JSON (one object per run)")
    s.set_defaults(func=cmd_runs)
