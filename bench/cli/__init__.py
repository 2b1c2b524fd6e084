"""``bench``: the command line. Input errors print their place and exit with code 2.

Each subcommand group is a module here with a ``register(sub)``; ``COMMANDS`` lists them in help order."""

from __future__ import annotations

import argparse
import errno
import signal
import sqlite3
import sys
from pathlib import Path

from bench import __version__
from bench.cli import analyse, importer, inspect, lot, plan, resume, run, runs, serve
from bench.cli.common import EXIT_CODES_HELP, EXIT_OK, EXIT_UNSAFE, console, error, number, resolve_run, stdout_gone  # noqa: F401 (number, console: for callers)
from bench.core.errors import BenchError, InputError

# Lazy imports (start-up time): each command imports what it runs inside its function, so `bench --help`
# and every command load only what they use (`bench --help` takes about 2 s; importing every layer, 11 s).

COMMANDS = (plan, run, resume, inspect, runs, importer, analyse, serve, lot)


class BenchParser(argparse.ArgumentParser):
    """argparse with a "did you mean" for a mistyped subcommand or choice, and no abbreviated options: a
    prefix (``--time-scal``) is refused with its did-you-mean, never taken as the option it starts
    (subcommands' parsers are of this class too: argparse makes them with the parent's class)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        import re

        from bench.core.schema import did_you_mean

        m = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)$", message)
        if m:
            message += did_you_mean(m.group(1), re.findall(r"'([^']*)'", m.group(2)))
        super().error(message)


EXAMPLES = """\
examples:
  bench plan procedures/paper-2014.yaml          # steps, duration, data volume; validates the procedure
  bench run procedures/smoke.yaml --sim          # a dry run on the simulators
  bench runs                                     # the runs in runs/ with status and progress
  bench status demo-paper-2014                   # one run (a bare name is looked up in runs/)
  bench report demo-paper-2014 -o report/        # the calibration report
  bench import log.csv --map docs/import/psim-tvc.yaml -o rec.csv.gz   # a foreign recording
  bench COMMAND --help                           # each command's options and examples
"""


def build_parser() -> argparse.ArgumentParser:
    import textwrap

    p = BenchParser(
        prog="bench",
        description=textwrap.fill(
            "Gyro calibration bench controller: procedures, dry runs on "
            "simulated instruments, hardware runs, fits, reports and mismatch diagnosis.",
            100,
        ),
        epilog=EXAMPLES + "\n" + EXIT_CODES_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"bench {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        module.register(sub)
    p.subcommands = sub.choices  # name -> its parser
    return p


def parse(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """Parse the command line; an unknown option is refused by its subcommand, with a "did you mean",
    and so is an option given an empty value (``--name ""``, ``--lot ""``): it was never its default."""
    from bench.core.schema import did_you_mean

    args, extra = parser.parse_known_args(argv)
    sub = parser.subcommands[args.command]
    if extra:
        known = [o for a in sub._actions for o in a.option_strings]  # argparse keeps no public list
        hints = [f"{x}{did_you_mean(x.split('=')[0], known)}" if x.startswith("-") else x for x in extra]
        sub.error(f"unrecognized arguments: {' '.join(hints)}")
    while sub is not None:  # the subcommand's parser, then its verb's (`bench lot add`)
        verb = None
        for action in sub._actions:
            if isinstance(action.choices, dict):  # the verbs of a subcommand: name -> parser
                verb = action.choices.get(getattr(args, action.dest, None))
            value = getattr(args, action.dest, None) if action.option_strings else None
            if any(isinstance(v, str) and not v.strip() for v in (value if isinstance(value, list) else [value])):
                sub.error(
                    f"argument {'/'.join(action.option_strings)}: found an empty value; allowed: a value that "
                    "is not empty (leave the option out for its default)"
                )
        sub = verb
    return args


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parse(parser, argv)
    try:
        resolve_run_argument(args)
        code = args.func(args)
    except InputError as exc:
        error(exc)
        code = 2
    except BenchError as exc:
        error(exc)
        code = exc.exit_code
    except sqlite3.DatabaseError as exc:  # a store damaged, full or read-only under a running command
        from bench.data.store import store_error

        where = getattr(args, "run", None) or getattr(args, "input", None) or getattr(args, "runs", None) or "run store"
        error(store_error(Path(where), exc))
        code = 2
    except BrokenPipeError:  # stdout's reader left mid-way (a plain print): not an error of the command
        stdout_gone()
        code = EXIT_OK
    except KeyboardInterrupt:  # Ctrl-C in a command without its own handlers: a clean message, no traceback
        console.print("interrupted", style="red", highlight=False)
        code = 128 + signal.SIGINT
    except OSError as exc:  # a path that cannot be read, created or written: a directory, read-only mount, full disk
        where = exc.filename or getattr(args, "run", None) or getattr(args, "input", None) or "a file"
        error(f"{where}: {exc.strerror or exc}; allowed: {os_error_allowed(exc)}")
        code = 2
    try:
        sys.stdout.flush()  # here, not at interpreter exit where a closed pipe is an unhandled error
    except BrokenPipeError:
        stdout_gone()
    code = _unsafe_alarm(args, code)
    from bench.cli.signals import restore_signal_handlers

    restore_signal_handlers()  # a run's handlers stay until its exit code is decided (bench/cli/signals.py)
    return code


OS_ERROR_ALLOWED = {
    errno.EISDIR: "a file, not a directory",
    errno.ENOTDIR: "a path whose every folder is a directory",
    errno.ENOENT: "an existing file, or an output in an existing directory",
    errno.ENAMETOOLONG: "a path with names of at most 255 bytes, 4096 bytes in all",
    errno.EACCES: "a path this user may read (an input) or write (an output)",
    errno.EPERM: "a path this user may read (an input) or write (an output)",
}


def os_error_allowed(exc: OSError) -> str:
    """What is allowed instead of the path an OSError names (the default: a failed write)."""
    return OS_ERROR_ALLOWED.get(exc.errno, "a path on a writable disk with free space")


def resolve_run_argument(args: argparse.Namespace) -> None:
    """A bare run name (``bench status demo-paper-2014``) becomes its path in the runs directory."""
    dest = getattr(args, "run_argument", None)
    value = getattr(args, dest, None) if dest else None
    if isinstance(value, str):
        setattr(args, dest, resolve_run(value, args.runs, dest.upper()))
    elif isinstance(value, list):  # several RUNs (`bench lot add DB RUN...`)
        setattr(args, dest, [resolve_run(v, args.runs) for v in value])


def _unsafe_alarm(args, code: int) -> int:
    """A run left not verified safe is an alarm on every command that touches it: exit 3, whatever the
    command's own outcome (a `bench resume` refused while the guardian holds the run is still the alarm)."""
    from bench.control.guardian import run_alarm

    targets = [getattr(args, attr, None) for attr in ("run", "input")]
    dest = getattr(args, "run_argument", None)
    if dest and isinstance(getattr(args, dest, None), list):
        targets += getattr(args, dest)
    unsafe = False
    for target in targets:
        alarm = run_alarm(target) if isinstance(target, str) else None
        if alarm:
            error(f"run {target}: {alarm}", "ALARM:", "bold red")
            unsafe = True
    return EXIT_UNSAFE if unsafe else code


if __name__ == "__main__":
    sys.exit(main())
