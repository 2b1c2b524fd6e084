"""One writer per run: an exclusive lock on the run store, held by the controller and its guardian.

The lock is an ``flock`` on ``RUN/run.lock``. The kernel drops it when the last process holding
the open file ends, so a lock can never outlive its holders (kill -9 included). The file also
holds a record of the holder (PID, host, process start time, command, guardian PID) so that a
second controller can say who drives the run. The guardian inherits the open file, so the lock
stays held while the controller lives and, after it dies, until the guardian has verified the
safe state.

A record left behind without a lock (the holder was killed, or the PID now belongs to another
process, or the record was written on another host) is stale: it is reported, never trusted.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from bench.core.errors import BenchError

LOCK_FILE = "run.lock"
GUARDIAN_WAIT_S = 5.0  # a guardian whose controller ended is given this long (wall) to let go
POLL_S = 0.05


def process_start_ticks(pid: int) -> int | None:
    """The process's start time in clock ticks since boot (/proc), to tell a reused PID from its holder."""
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


def process_alive(pid: int, start_ticks: int | None = None) -> bool:
    """True while ``pid`` runs (a zombie counts as dead) and, if given, started at ``start_ticks``."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    if state == "Z":
        return False
    return start_ticks is None or process_start_ticks(pid) in (None, start_ticks)


@dataclass
class LockRecord:
    """Who holds (or held) a run's lock."""

    pid: int
    host: str
    started_unix: float
    command: str
    start_ticks: int | None = None
    guardian_pid: int | None = None
    guardian_start_ticks: int | None = None

    def describe(self) -> str:
        when = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(self.started_unix))
        text = f"PID {self.pid} on host {self.host} (`bench {self.command}`, since {when})"
        if self.guardian_pid:
            text += f", guardian PID {self.guardian_pid}"
        return text

    def local(self) -> bool:
        return self.host == socket.gethostname()

    def controller_alive(self) -> bool:
        return self.local() and process_alive(self.pid, self.start_ticks)

    def guardian_alive(self) -> bool:
        return bool(self.guardian_pid) and self.local() and process_alive(self.guardian_pid, self.guardian_start_ticks)

    def staleness(self) -> str:
        """Why a record found without a lock cannot be trusted."""
        if not self.local():
            return f"written on host {self.host}, not this one ({socket.gethostname()})"
        if not process_alive(self.pid):
            return f"PID {self.pid} is no longer running (killed without releasing the run)"
        return f"PID {self.pid} now belongs to another process"


def flock_unless_held(
    fd: int, holder: Callable[[], LockRecord | None], deadline: float
) -> tuple[LockRecord | None, bool] | None:
    """Take an exclusive ``flock`` on ``fd``: None when taken, else (holder, guardian_busy).

    Only a guardian whose controller has ended is waited for, until ``deadline`` (monotonic): it
    lets go as soon as it has seen the safe state verified. ``guardian_busy`` says the wait ran out."""
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return None
        except BlockingIOError:
            rec = holder()
            guardian_only = rec is not None and not rec.controller_alive() and rec.guardian_alive()
            if not guardian_only:
                return rec, False
            if time.monotonic() >= deadline:
                return rec, True
            time.sleep(POLL_S)


class RunLocked(BenchError):
    """Another controller (or its guardian) holds the run: exit 2, naming the holder."""

    def __init__(self, run_dir: Path, holder: LockRecord | None, detail: str = ""):
        self.holder = holder
        who = holder.describe() if holder else "a process that left no record yet"
        super().__init__(
            f"{run_dir}: run is locked by {who}{detail}; only one controller may drive a run "
            "(wait for it to end, or stop it with Ctrl-C / SIGTERM)"
        )


def read_record(run_dir: Path) -> LockRecord | None:
    """The record in a run's lock file, or None (no file, empty, or unreadable)."""
    try:
        text = (Path(run_dir) / LOCK_FILE).read_text()
    except OSError:
        return None
    if not text.strip():
        return None
    try:
        return LockRecord(**json.loads(text))
    except (ValueError, TypeError):
        return None


def holder(run_dir: Path) -> LockRecord | None:
    """Who holds the run's lock now (None if nobody does), without taking it."""
    path = Path(run_dir) / LOCK_FILE
    if not path.exists():
        return None
    fd = os.open(path, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return read_record(run_dir) or LockRecord(0, "unknown", time.time(), "unknown")
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


class RunLock:
    """The held lock of one run. ``fd`` is inherited by the guardian (``pass_fds``)."""

    def __init__(self, run_dir: Path, fd: int, record: LockRecord, stale: LockRecord | None):
        self.run_dir = run_dir
        self.fd = fd
        self.record = record
        self.stale = stale  # a record left behind by a holder that died, reported by the caller

    @classmethod
    def acquire(cls, run_dir: str | Path, command: str, guardian_wait_s: float = GUARDIAN_WAIT_S) -> RunLock:
        """Take the run's lock or raise RunLocked naming the holder.

        A guardian whose controller has already ended is waited on (bounded): it lets go as soon
        as it has seen the safe state verified.
        """
        run_dir = Path(run_dir)
        fd = os.open(run_dir / LOCK_FILE, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        deadline = time.monotonic() + guardian_wait_s
        try:
            held = flock_unless_held(fd, lambda: read_record(run_dir), deadline)
            if held is not None:
                rec, guardian_busy = held
                raise RunLocked(
                    run_dir,
                    rec,
                    ": its guardian is still making the bench safe after the controller ended" if guardian_busy else "",
                )
            stale = read_record(run_dir)
            record = LockRecord(
                os.getpid(), socket.gethostname(), time.time(), command, process_start_ticks(os.getpid())
            )
            lock = cls(run_dir, fd, record, stale)
            lock._write()
            return lock
        except BaseException:
            os.close(fd)
            raise

    def _write(self) -> None:
        data = json.dumps(asdict(self.record)).encode()
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, data, 0)
        os.fsync(self.fd)

    def hand_to_guardian(self, pid: int) -> None:
        """Record the guardian that shares this lock (it inherited ``fd``)."""
        self.record.guardian_pid = pid
        self.record.guardian_start_ticks = process_start_ticks(pid)
        self._write()

    def stale_text(self) -> str | None:
        """The stale record found on acquiring, as a sentence for the event log; None if there was none."""
        if self.stale is None:
            return None
        return f"stale lock record of {self.stale.describe()} found and not trusted: {self.stale.staleness()}"

    def release(self) -> None:
        """Let go. The record is cleared unless a live guardian still holds the lock (it clears it itself)."""
        if self.fd < 0:
            return
        shared_with_live_guardian = self.record.pid == os.getpid() and self.record.guardian_alive()
        try:
            if not shared_with_live_guardian:
                os.ftruncate(self.fd, 0)
        except OSError:
            pass
        os.close(self.fd)
        self.fd = -1

    def __enter__(self) -> RunLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def adopt(run_dir: str | Path, fd: int) -> RunLock:
    """The guardian's side: the lock it inherited from its controller."""
    run_dir = Path(run_dir)
    rec = read_record(run_dir) or LockRecord(os.getppid(), socket.gethostname(), time.time(), "unknown")
    return RunLock(run_dir, fd, rec, None)
