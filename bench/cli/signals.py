"""SIGINT and SIGTERM during ``bench run`` and ``bench resume``: the first aborts through the safe state,
a second one does not skip it, one before the run starts stops it with nothing sent to the instruments,
and one after the run has ended is told that its outcome stands."""

from __future__ import annotations

import contextlib
import os
import signal

from bench.core.errors import BenchError


class RunSignals:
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
