"""``bench``: the command line. Input errors print their place and exit with code 2.

Each subcommand group is a module here with a ``register(sub)``; ``COMMANDS`` lists them in help order."""

from __future__ import annotations

import argparse
import signal
import sqlite3
import sys
from pathlib import Path

from bench import __version__
from bench.errors import BenchError, InputError
from bench.cli.common import EXIT_OK, EXIT_UNSAFE, console, number, stdout_gone  # noqa: F401 (number, console: for callers)
from bench.cli import analyse, inspect, run


COMMANDS = (run, inspect, analyse)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bench", description="Gyro calibration bench controller")
    p.add_argument("--version", action="version", version=f"bench {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for module in COMMANDS:
        module.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = args.func(args)
    except InputError as exc:
        console.print(f"[red]error:[/] {exc}", highlight=False)
        code = 2
    except BenchError as exc:
        console.print(f"[red]error:[/] {exc}", highlight=False)
        code = exc.exit_code
    except sqlite3.DatabaseError as exc:  # a store damaged, full or read-only under a running command
        from bench.store import store_error

        where = getattr(args, "run", None) or getattr(args, "input", None) or getattr(args, "runs", None) or "run store"
        console.print(f"[red]error:[/] {store_error(Path(where), exc)}", highlight=False)
        code = 2
    except BrokenPipeError:  # stdout's reader left mid-way (a plain print): not an error of the command
        stdout_gone()
        code = EXIT_OK
    except KeyboardInterrupt:  # Ctrl-C in a command without its own handlers: a clean message, no traceback
        console.print("[red]interrupted[/]", highlight=False)
        code = 128 + signal.SIGINT
    except OSError as exc:  # a path that cannot be created or written: read-only mount, full disk, permissions
        where = exc.filename or getattr(args, "run", None) or getattr(args, "input", None) or "a file"
        console.print(f"[red]error:[/] {where}: {exc.strerror or exc}; allowed: a path on a writable disk with free "
                      "space", highlight=False)
        code = 2
    try:
        sys.stdout.flush()  # here, not at interpreter exit where a closed pipe is an unhandled error
    except BrokenPipeError:
        stdout_gone()
    return _unsafe_alarm(args, code)


def _unsafe_alarm(args, code: int) -> int:
    """A run left not verified safe is an alarm on every command that touches it (exit 3)."""
    from bench.guardian import run_alarm

    for attr in ("run", "input"):
        target = getattr(args, attr, None)
        alarm = run_alarm(target) if isinstance(target, str) else None
        if alarm:
            console.print(f"[bold red]ALARM:[/] run {target}: {alarm}", highlight=False)
            return code if code not in (EXIT_OK,) else EXIT_UNSAFE
    return code


if __name__ == "__main__":
    sys.exit(main())
