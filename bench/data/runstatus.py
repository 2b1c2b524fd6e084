"""A run's status as a reader sees it: the stored status, judged by who holds the run (bench.data.runlock)."""

from __future__ import annotations

from pathlib import Path

from bench.core.states import RunStatus
from bench.data.runlock import holder

INTERRUPTED = "interrupted"
NO_STATUS_NOTE = (
    "the store holds no status: its `bench run` stopped while creating it (a full disk, a kill) before "
    "the run started; nothing was measured: start it again with `bench run` (--replace to reuse the name)"
)


def observed_status(run_dir: str | Path, stored: str | None) -> tuple[str | None, str | None]:
    """(status, note) as a reader should see it: a ``running`` store that nobody holds was interrupted,
    and one without a status (its creation stopped before ``running`` was written) was not started.

    The controller writes ``running`` when it starts and the final status when it ends. If it was
    killed (kill -9, a power cut) or its disk filled or went read-only, the final write never
    happened; the run lock (bench.data.runlock) tells the difference, since the kernel drops it with the
    last holder.
    """
    if stored is None:  # the store was being created when its disk filled (or the controller died)
        if holder(Path(run_dir)) is not None:
            return RunStatus.RUNNING, "the store is being created"
        return RunStatus.NOT_STARTED, NO_STATUS_NOTE
    if stored != "running":
        return stored, None

    if holder(Path(run_dir)) is not None:
        return stored, None
    return INTERRUPTED, (
        "the store says running, but no controller or guardian holds the run: it was killed, or its "
        "disk filled or went read-only before the end was written; `bench resume` continues it"
    )
