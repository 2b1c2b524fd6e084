"""The run store: one SQLite database (WAL mode) per run.

It holds the procedure text and hash, bench and sim config, instrument identities, software
version, an event log, per-dwell records, monitor readings and raw samples in chunked blobs. A
dwell's samples and its record are committed in one transaction, so a crash loses at most the
dwell in progress (see docs/run-store.md).

``RunStore`` writes and reads it; its parts live beside it: ``bench.data.storeschema`` (tables,
versions, row records), ``bench.data.samplelayout`` (how a dwell's samples are kept),
``bench.data.storecheck`` (whether a file is an intact store) and ``bench.data.runstatus`` (the
status a reader sees). ``bench.data.rundir`` deletes a run directory for ``--replace``.
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from bench import __version__
from bench.core.errors import InputError
from bench.core.states import EventKind, RunStatus
from bench.data.runstatus import observed_status
from bench.data.samplelayout import SAMPLE_LAYOUT, SampleLayout, mask_channels
from bench.data.storecheck import INTACT, StoreChecks, check_schema, check_store_file, store_error
from bench.data.storeschema import (
    COMMITTED_FILE,
    DDL,
    NOT_RECORDED,
    SCHEMA_VERSION,
    SOAK_TABLES,
    STORE_FILE,
    DwellRecord,
    SoakRecord,
    readonly_uri,
)

# The store's parts are re-exported: its readers import the records, file names and helpers from here.
__all__ = [
    "COMMITTED_FILE",
    "INTACT",
    "NOT_RECORDED",
    "STORE_FILE",
    "DwellRecord",
    "RunStore",
    "SoakRecord",
    "mask_channels",
    "observed_status",
    "readonly_uri",
    "store_error",
]

MONITOR_BATCH = 10
CHECKPOINT_WALL_S = 2.0  # a committed dwell lives only in the WAL for at most this long (wall clock)
_wall = time.monotonic


class RunStore(SampleLayout, StoreChecks):
    """One run's database. Open an existing run with ``RunStore.open(path)`` (``readonly=True`` to only read).

    Opening an existing store checks that it is one: an SQLite file with the run-store tables
    that passes SQLite's ``quick_check``. A truncated, empty or garbage file is an InputError
    naming the file, and a read-only open never writes to it.
    """

    def __init__(self, path: Path, create: bool, readonly: bool = False):
        self.dir = path
        self.file = path / STORE_FILE
        self.readonly = readonly
        self._monitor_buf: list[tuple] = []
        self._last_checkpoint = -math.inf  # the first dwell is checkpointed at once
        if create:
            if self.file.exists():
                raise InputError(
                    str(self.file), None, "an existing run store", "a new run directory", "run store exists"
                )
            try:
                path.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise InputError(
                    str(path),
                    None,
                    exc.strerror or str(exc),
                    "a writable directory for the run store",
                    "cannot create the run directory",
                ) from None
        else:
            check_store_file(self.file, path)
        try:
            if not create:  # checked through a read-only connection first: a damaged store gains no file
                probe = self._connect(readonly=True)
                try:
                    check_schema(probe, self.file)
                except BaseException:
                    probe.close()
                    raise
                if not readonly:
                    probe.close()
                self.db = probe if readonly else self._connect(readonly=False)
            else:
                self.db = self._connect(readonly=False)
            if not readonly:
                self.db.execute("PRAGMA journal_mode=WAL")
                self.db.execute("PRAGMA synchronous=FULL")
                self.db.executescript(DDL)
                if not create and self.meta("schema_version") != SCHEMA_VERSION:
                    self.set_meta(
                        "schema_version", SCHEMA_VERSION
                    )  # a v1 store resumed: DDL just added the soak tables
            if create:
                self.set_meta("schema_version", SCHEMA_VERSION)
                self.set_meta("software_version", __version__)
                self.set_meta("created_wall", time.time())
                self.set_meta("sample_layout", SAMPLE_LAYOUT)
            self.lost_dwells = 0 if create else self._check_committed()
        except (sqlite3.DatabaseError, UnicodeDecodeError) as exc:  # undecodable text in a damaged schema
            if getattr(self, "db", None) is not None:
                self.db.close()
            raise store_error(self.file, exc) from None
        except InputError:
            if getattr(self, "db", None) is not None:
                self.db.close()
            raise

    def _dwell_count(self) -> int:
        return int(self.db.execute("SELECT count(*) FROM dwells").fetchone()[0])

    def _check_committed(self) -> int:
        """Dwells committed (says ``run.sqlite.committed``) but absent: their ``-wal`` file was lost.

        Opened for writing (resume), the loss is logged once and the count reset, and those dwells
        are measured again; ``meta.dwells_lost_with_wal`` keeps the total for every later reader.
        """
        marker = self.dir / COMMITTED_FILE
        try:
            text = marker.read_text()
        except FileNotFoundError:
            return 0
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(
                str(marker),
                None,
                f"an unreadable file ({exc})",
                INTACT + f' (its {COMMITTED_FILE} is the JSON {{"dwells": N}} this tool writes)',
                "damaged run store",
            ) from None
        try:
            expected = json.loads(text)["dwells"]
            if isinstance(expected, bool) or not isinstance(expected, int) or expected < 0:
                raise TypeError
        except (ValueError, KeyError, TypeError):
            raise InputError(
                str(marker),
                None,
                f"not the committed-dwell count ({text[:40]!r})",
                INTACT + f' (its {COMMITTED_FILE} is the JSON {{"dwells": N}} this tool writes)',
                "damaged run store: a lost -wal file could not be detected",
            ) from None
        lost = max(expected - self._dwell_count(), 0)
        if lost and not self.readonly:
            self.set_meta("dwells_lost_with_wal", int(self.meta("dwells_lost_with_wal", 0) or 0) + lost)

            self.event(
                max([e["t_bench"] for e in self.events()] + [0.0]),
                EventKind.STORE_DAMAGE,
                f"{lost} committed dwell(s) were lost with the store's -wal file; they are measured again",
            )
            self._write_committed()
        return lost

    def _write_committed(self) -> None:
        try:  # never fails a dwell: the count only serves to detect a lost -wal file later
            tmp = self.dir / (COMMITTED_FILE + ".tmp")
            tmp.write_text(json.dumps({"dwells": self._dwell_count()}))
            os.replace(tmp, self.dir / COMMITTED_FILE)
        except OSError:
            pass

    def require_complete(self) -> None:
        """Refuse to analyse or export a store that lost committed dwells with its ``-wal`` file, or one
        whose creation stopped before the run started (no status: ``not_started``, nothing measured)."""
        lost = self.lost_dwells
        if lost:
            raise InputError(
                str(self.file) + "-wal",
                None,
                f"{lost} committed dwell(s) missing: the -wal file that held them is gone",
                "the store with its -wal file (restore it), or `bench resume RUN` to measure them again",
                "incomplete run store",
            )
        if self.meta("status") is None:
            status, note = observed_status(self.dir, None)
            raise InputError(
                str(self.file),
                None,
                f"status {status}: {note}",
                "a run store that `bench run` created completely",
                "incomplete run store",
            )

    def _connect(self, readonly: bool) -> sqlite3.Connection:
        if not readonly:
            return sqlite3.connect(self.file, timeout=30, isolation_level=None, check_same_thread=False)
        return sqlite3.connect(
            readonly_uri(self.file), uri=True, timeout=30, isolation_level=None, check_same_thread=False
        )

    @classmethod
    def create(cls, path: str | Path) -> RunStore:
        return cls(Path(path), create=True)

    @classmethod
    def open(cls, path: str | Path, readonly: bool = False, complete: bool = False) -> RunStore:
        """Open an existing store; with ``complete`` (what every command asks) it must hold its
        procedure: a store whose ``bench run`` was stopped while creating it holds only its version
        stamps, and is refused as incomplete rather than read as an empty run."""
        p = Path(path)
        if p.is_file() and p.name == STORE_FILE:
            p = p.parent
        store = cls(p, create=False, readonly=readonly)
        if complete:
            try:
                procedure = store.meta("procedure_text")
            except (sqlite3.DatabaseError, ValueError) as exc:
                store.close()
                raise store_error(store.file, exc) from None
            if not procedure:
                store.close()
                raise InputError(
                    str(store.file),
                    None,
                    "no procedure in the store (its `bench run` stopped while "
                    "creating it, before the run started: status not_started, nothing to read)",
                    INTACT,
                    "not a complete run store",
                )
            try:
                store.check_contents()
            except BaseException:
                store.close()
                raise
        return store

    def close(self) -> None:
        try:
            if not self.readonly:
                self.flush_monitor()
        finally:
            self.db.close()

    def checkpoint(self) -> bool:
        """Copy committed transactions from the WAL into the main file; True if all of them went.

        Called after a dwell once ``CHECKPOINT_WALL_S`` of wall time have passed since the last one
        (every dwell of a hardware run; a dry run's dwells in 2-s batches, since a checkpoint per
        dwell cost it 45 %). So a committed dwell lives in ``run.sqlite`` itself, and a lost ``-wal``
        file costs at most the last seconds (docs/run-store.md). A reader holding an old snapshot
        can delay it to the next dwell.
        """
        self._last_checkpoint = _wall()
        busy, log, done = self.db.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchone()
        return not busy and (log <= 0 or done >= log)

    # -- meta --------------------------------------------------------------------------------
    def set_meta(self, key: str, value: Any) -> None:
        self.flush_monitor()
        self.db.execute("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)", (key, json.dumps(value)))

    def mark_running(self) -> None:
        """A controller drives the run from now on: status ``running``, no message and no end of a
        previous segment (the segment's start is its ``run_start`` or ``resume_request`` event).

        The one way a run becomes ``running``: `bench run` at its start, `bench resume` once its
        instruments are accepted and before anything else is sent to them. A reader then sees a live
        run (and ``interrupted`` if the controller dies), and the guardian a controller that died."""
        self.set_meta("status", RunStatus.RUNNING)
        self.flush_monitor()
        self.db.execute("DELETE FROM meta WHERE key IN ('status_message', 't_bench_end')")

    def meta(self, key: str, default: Any = None) -> Any:
        row = self.db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return self._json(row[0]) if row else default

    def all_meta(self) -> dict:
        return {k: self._json(v) for k, v in self.db.execute("SELECT key, value FROM meta")}

    def _json(self, text: str) -> Any:
        """A stored JSON value; one that does not decode is store damage (InputError naming the file), not a crash."""
        try:
            return json.loads(text)
        except (ValueError, TypeError) as exc:
            raise store_error(self.file, exc) from None

    # -- events and progress --------------------------------------------------------------------
    def event(self, t_bench: float, kind: str, message: str, step: int | None = None, **context: Any) -> None:
        self.flush_monitor()
        self.db.execute(
            "INSERT INTO events(t_bench, t_wall, kind, step, message, context) VALUES (?,?,?,?,?,?)",
            (t_bench, time.time(), kind, step, message, json.dumps(context, default=str) if context else None),
        )

    def events(self, kind: str | None = None) -> list[dict]:
        q = "SELECT t_bench, t_wall, kind, step, message, context FROM events"
        rows = self.db.execute(q + (" WHERE kind = ?" if kind else "") + " ORDER BY id", (kind,) if kind else ())
        return [
            {
                "t_bench": r[0],
                "t_wall": r[1],
                "kind": r[2],
                "step": r[3],
                "message": r[4],
                "context": self._json(r[5]) if r[5] else {},
            }
            for r in rows
        ]

    def mark_step_done(self, step: int, kind: str, t_end: float) -> None:
        self.db.execute("INSERT OR REPLACE INTO steps_done(step, kind, t_end) VALUES (?,?,?)", (step, kind, t_end))

    def steps_done(self) -> dict[int, float]:
        return {r[0]: r[1] for r in self.db.execute("SELECT step, t_end FROM steps_done")}

    def monitor(self, t: float, sp: float | None, pv: float | None, rate: float | None, dut: float | None) -> None:
        """Record a monitor reading; readings are committed in batches (see ``flush_monitor``)."""
        self._monitor_buf.append((t, sp, pv, rate, dut))
        if len(self._monitor_buf) >= MONITOR_BATCH:
            self.flush_monitor()

    def flush_monitor(self) -> None:
        """Commit buffered monitor readings in one transaction.

        A durable commit per reading cost a sixth of a dry run's time. Batching means a crash loses at
        most MONITOR_BATCH readings (5 min of bench time at the default interval). Every other write
        flushes first, so the readings before an event or a dwell are always on disk with it.
        """
        if not self._monitor_buf:
            return
        rows, self._monitor_buf = self._monitor_buf, []
        with self.db:
            self.db.execute("BEGIN")
            self.db.executemany("INSERT INTO monitor VALUES (?,?,?,?,?)", rows)

    def monitor_rows(self, with_chamber_reading: bool = False) -> np.ndarray:
        """(t, setpoint, chamber pv, table rate, DUT temp) rows; optionally only those where the chamber answered."""
        self.flush_monitor()
        rows = self.db.execute(
            "SELECT t, chamber_sp_c, chamber_pv_c, table_rate_dps, dut_temp_c FROM monitor ORDER BY t"
        ).fetchall()
        out = np.array(rows, dtype=float).reshape(-1, 5)
        return out[np.isfinite(out[:, 2])] if with_chamber_reading else out

    # -- dwells --------------------------------------------------------------------------------
    def add_dwell(self, rec: DwellRecord, seq: np.ndarray, raw: np.ndarray, status: np.ndarray) -> int:
        """Write a dwell's record and samples, and mark its step done, in one durable transaction.

        ``raw`` and ``status`` are the box's (all its channels, see ``SampleBlock``); the store keeps
        the channels of ``rec.channel_mask`` (``sample_layout``).
        """
        raw, status = self._stored_columns(rec, np.asarray(raw), status)
        cols = list(rec.__dataclass_fields__)
        self.flush_monitor()
        with self.db:
            self.db.execute("BEGIN")
            self.db.execute("DELETE FROM samples WHERE dwell_id IN (SELECT id FROM dwells WHERE step = ?)", (rec.step,))
            self.db.execute("DELETE FROM dwells WHERE step = ?", (rec.step,))
            cur = self.db.execute(
                f"INSERT INTO dwells({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                [getattr(rec, c) for c in cols],
            )
            dwell_id = cur.lastrowid
            self._insert_chunks("samples", dwell_id, seq, raw, status)
            self.db.execute(
                "INSERT OR REPLACE INTO steps_done(step, kind, t_end) VALUES (?,?,?)", (rec.step, "dwell", rec.t_end)
            )
        if _wall() - self._last_checkpoint >= CHECKPOINT_WALL_S:
            self.checkpoint()
        self._write_committed()
        return int(dwell_id)

    # -- soaks: the DUT's output while powered during a soak (schema_version 2) -------------------
    @property
    def has_soak_tables(self) -> bool:
        """False for a version-1 store (read-only): it holds no soak samples."""
        if not hasattr(self, "_soak_tables"):
            names = {r[0] for r in self.db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            self._soak_tables = all(t in names for t in SOAK_TABLES)
        return self._soak_tables

    def add_soak_piece(self, rec: SoakRecord, seq: np.ndarray, raw: np.ndarray, status: np.ndarray) -> int:
        """Write one piece of a powered soak's samples (``raw``/``status`` as for ``add_dwell``) in one transaction."""
        raw, status = self._stored_columns(rec, np.asarray(raw), status)
        cols = list(rec.__dataclass_fields__)
        self.flush_monitor()
        with self.db:
            self.db.execute("BEGIN")
            cur = self.db.execute(
                f"INSERT INTO soaks({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                [getattr(rec, c) for c in cols],
            )
            piece_id = int(cur.lastrowid)
            self._insert_chunks("soak_samples", piece_id, seq, raw, status)
        if _wall() - self._last_checkpoint >= CHECKPOINT_WALL_S:
            self.checkpoint()
        return piece_id

    def soak_pieces(self) -> list[tuple[int, SoakRecord]]:
        """(id, record) of every stored soak piece, in time order (none in a version-1 store)."""
        if not self.has_soak_tables:
            return []
        cols = list(SoakRecord.__dataclass_fields__)
        rows = self.db.execute(f"SELECT id, {', '.join(cols)} FROM soaks ORDER BY t_start, id").fetchall()
        return [(int(r[0]), self._check_soak(int(r[0]), SoakRecord(*r[1:]))) for r in rows]

    def soak_samples(self, piece_id: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(seq, raw, status) of one soak piece, by its id, as stored (like ``samples``)."""
        cols = list(SoakRecord.__dataclass_fields__)
        row = self.db.execute(f"SELECT {', '.join(cols)} FROM soaks WHERE id = ?", (piece_id,)).fetchone()
        rec = None if row is None else self._check_soak(piece_id, SoakRecord(*row))
        rows = self.db.execute(
            "SELECT seq, raw, status, chunk, n FROM soak_samples WHERE soak_id = ? ORDER BY chunk", (piece_id,)
        ).fetchall()
        return self._chunks(rec, rows)

    def iter_soak_samples(self) -> Iterator[tuple[SoakRecord, np.ndarray, np.ndarray, np.ndarray]]:
        for rid, rec in self.soak_pieces():
            yield (rec, *self.soak_samples(rid))

    def dwells(self) -> list[DwellRecord]:
        cols = list(DwellRecord.__dataclass_fields__)
        rows = self.db.execute(f"SELECT {', '.join(cols)} FROM dwells ORDER BY t_command").fetchall()
        return [self._check_dwell(DwellRecord(*r)) for r in rows]

    def samples(self, dwell_step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(seq, raw, status) of one dwell, by its step number, as stored (``sample_layout``;
        ``channel_counts`` picks a channel's columns)."""
        cols = list(DwellRecord.__dataclass_fields__)
        row = self.db.execute(f"SELECT {', '.join(cols)} FROM dwells WHERE step = ?", (dwell_step,)).fetchone()
        rec = None if row is None else self._check_dwell(DwellRecord(*row))
        rows = self.db.execute(
            "SELECT s.seq, s.raw, s.status, s.chunk, s.n FROM samples s JOIN dwells d ON d.id = s.dwell_id "
            "WHERE d.step = ? ORDER BY s.chunk",
            (dwell_step,),
        ).fetchall()
        return self._chunks(rec, rows)

    def iter_samples(self) -> Iterator[tuple[DwellRecord, np.ndarray, np.ndarray, np.ndarray]]:
        for rec in self.dwells():
            yield (rec, *self.samples(rec.step))

    def size_bytes(self) -> int:
        """The store's size as its data fills it (pages in use, those still in the -wal file included).

        The same number while a run writes it and after it closed (when the -wal file has been folded
        into run.sqlite), so the completion line, `bench status` and `bench runs` agree."""
        pages = self.db.execute("PRAGMA page_count").fetchone()[0]
        return int(pages) * int(self.db.execute("PRAGMA page_size").fetchone()[0])
