"""What every ``bench`` subcommand shares: consoles, exit codes, option types, run names."""

from __future__ import annotations

import argparse
import math
import os
import sys

from rich.console import Console

from bench.errors import InputError


EXIT_OK = 0
EXIT_UNSAFE = 3  # the run's hardware is not verified safe (bench/guardian.py)
EXIT_ABORTED = 4
EXIT_FAILED = 5


def stdout_gone() -> None:
    """stdout's reader left (``bench fit … | head -1``): later output goes nowhere, the command goes on."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass  # not a real file (a test's capture): its writes are dropped by PipeSafeStdout


class PipeSafeStdout:
    """sys.stdout (looked up at each write) that survives a closed pipe: the outputs a command was
    asked for are still written, and it exits with its own code instead of a BrokenPipeError."""

    gone = False

    def write(self, text: str) -> int:
        if not PipeSafeStdout.gone:
            try:
                return sys.stdout.write(text)
            except BrokenPipeError:
                PipeSafeStdout.gone = True
                stdout_gone()
        return len(text)

    def flush(self) -> None:
        if not PipeSafeStdout.gone:
            try:
                sys.stdout.flush()
            except BrokenPipeError:
                PipeSafeStdout.gone = True
                stdout_gone()

    def __getattr__(self, name: str):
        return getattr(sys.stdout, name)


console = Console(stderr=True)
out = Console(file=PipeSafeStdout())


def safe_name(name: str) -> str:
    """A run directory name made from free text (the procedure's name)."""
    cleaned = "".join(c if c.isalnum() or c in "-_." else "-" for c in name).strip(".-")
    if not cleaned:
        raise InputError("--name", "name", name, "letters, digits, '-', '_' and '.'", "not a usable run name")
    return cleaned


def run_name(name: str) -> str:
    """A run name given on the command line is used as is or refused: never a path."""
    if safe_name(name) != name or ".." in name:
        raise InputError("--name", "--name", name, "letters, digits, '-', '_' and '.' (not starting with '.' or '-', no '..')",
                         "a run name, not a path")
    return name


# ---------------------------------------------------------------------------------------------
# plan
# ---------------------------------------------------------------------------------------------

MAX_SEED = 2**32 - 1
TIME_SCALE_RANGE = (1.0, 10000.0)
FAULT_RATE_RANGE = (0.0, 1000.0)  # the sim config's faults.random_rate_per_h range
DOWNTIME_RANGE_S = (0.0, 2_592_000.0)  # 30 days


def number(option: str, lo: float, hi: float, integer: bool = False):
    """An argparse ``type`` for a finite number in [lo, hi]; the error names the option and the range."""
    fmt = (lambda v: str(int(v))) if integer else (lambda v: f"{v:g}")
    allowed = f"{'an integer' if integer else 'a number'} in [{fmt(lo)}, {fmt(hi)}]"

    def parse(text: str):
        try:
            value = int(text, 10) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"found {text!r}; allowed: {allowed}") from None
        if not math.isfinite(value) or not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text} is outside the allowed range; allowed: {allowed}")
        return value

    parse.__name__ = option  # argparse names the type in some messages
    return parse


# ---------------------------------------------------------------------------------------------
