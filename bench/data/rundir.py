"""A run directory as ``bench run --replace`` sees it: what may be deleted, and deleting it."""

from __future__ import annotations

from pathlib import Path

from bench.core.errors import InputError
from bench.data.store import RunStore
from bench.data.storeschema import STORE_FILE


def _store_owned(name: str) -> bool:
    """Files the controller itself keeps in a run directory: the database, its WAL and index, its lock."""
    return name.startswith(STORE_FILE) or name.endswith(".lock") or name == "lock"


def remove_run_store(path: str | Path) -> None:
    """Delete a run directory for ``bench run --replace``, only if it is a run store this tool created.

    Only the store's own files are unlinked, then the empty directory is removed (never a
    recursive delete). See ``check_replaceable`` for what is refused.
    """
    p = Path(path)
    for e in check_replaceable(p):
        e.unlink()
    p.rmdir()


def check_replaceable(path: str | Path) -> list[Path]:
    """The files of a run directory that ``--replace`` may delete; InputError naming the path otherwise.

    Refused: a file, a symlink, a directory without a valid ``run.sqlite``, or one holding any
    file the controller does not write there (a user's folder is never a run store).
    """
    p = Path(path)
    allowed = f"a run directory holding only {STORE_FILE} (and its -wal/-shm/lock files), as `bench run` creates it"
    if p.is_symlink() or not p.is_dir():
        raise InputError(
            str(p),
            "--replace",
            "a symlink" if p.is_symlink() else "not a directory",
            allowed,
            "refusing to delete what is not a run store",
        )
    entries = sorted(p.iterdir())
    foreign = [e.name for e in entries if not _store_owned(e.name) or e.is_dir() or e.is_symlink()]
    if foreign:
        raise InputError(
            str(p),
            "--replace",
            f"{len(foreign)} other entr{'y' if len(foreign) == 1 else 'ies'} "
            f"({', '.join(foreign[:3])}{' …' if len(foreign) > 3 else ''})",
            allowed,
            "refusing to delete what is not a run store",
        )
    try:
        RunStore.open(p, readonly=True).close()
    except InputError as exc:
        raise InputError(str(p), "--replace", str(exc), allowed, "refusing to delete what is not a run store") from None
    return entries
