"""The run store: one SQLite database (WAL mode) per run.

It holds the procedure text and hash, bench and sim config, instrument identities, software
version, an event log, per-dwell records, monitor readings and raw samples in chunked blobs. A
dwell's samples and its record are committed in one transaction, so a crash loses at most the
dwell in progress (see docs/run-store.md).
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench import __version__
from bench.config.procedure import compile_procedure
from bench.core.errors import InputError
from bench.core.schema import load_yaml
from bench.core.states import EventKind, RunStatus
from bench.data.runlock import holder

SCHEMA_VERSION = 2
# 1: no soak tables. 2: adds ``soaks`` and ``soak_samples`` (the DUT's output during a powered soak);
# a version-1 store is read as one without soak samples, and opened for writing (resume) gains the tables.
SCHEMA_VERSIONS = (1, 2)
STORE_FILE = "run.sqlite"
MONITOR_BATCH = 10

DDL = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS events (
  id INTEGER PRIMARY KEY, t_bench REAL NOT NULL, t_wall REAL NOT NULL, kind TEXT NOT NULL,
  step INTEGER, message TEXT NOT NULL, context TEXT);
CREATE TABLE IF NOT EXISTS steps_done (step INTEGER PRIMARY KEY, kind TEXT NOT NULL, t_end REAL NOT NULL);
CREATE TABLE IF NOT EXISTS dwells (
  id INTEGER PRIMARY KEY, step INTEGER NOT NULL UNIQUE, stage INTEGER NOT NULL, attempt INTEGER NOT NULL,
  temperature_sp_c REAL NOT NULL, rate_cmd_dps REAL NOT NULL, channel_mask INTEGER NOT NULL,
  t_command REAL NOT NULL, t_at_rate REAL NOT NULL, t_dwell_start REAL NOT NULL, t_end REAL NOT NULL,
  stream_t0 REAL NOT NULL, sample_rate_hz REAL NOT NULL, seq_from INTEGER NOT NULL, seq_to INTEGER NOT NULL,
  n_samples INTEGER NOT NULL, lost_frames INTEGER NOT NULL, clipped INTEGER NOT NULL,
  power_on_t REAL NOT NULL, chamber_pv_start_c REAL, chamber_pv_end_c REAL, table_rate_meas_dps REAL,
  flags TEXT NOT NULL DEFAULT '');
CREATE TABLE IF NOT EXISTS samples (
  dwell_id INTEGER NOT NULL REFERENCES dwells(id), chunk INTEGER NOT NULL, n INTEGER NOT NULL,
  seq BLOB NOT NULL, raw BLOB NOT NULL, status BLOB NOT NULL, PRIMARY KEY (dwell_id, chunk));
CREATE TABLE IF NOT EXISTS monitor (
  t REAL NOT NULL, chamber_sp_c REAL, chamber_pv_c REAL, table_rate_dps REAL, dut_temp_c REAL);
CREATE TABLE IF NOT EXISTS soaks (
  id INTEGER PRIMARY KEY, step INTEGER NOT NULL, stage INTEGER NOT NULL, attempt INTEGER NOT NULL,
  temperature_sp_c REAL NOT NULL, channel_mask INTEGER NOT NULL, t_start REAL NOT NULL, t_end REAL NOT NULL,
  stream_t0 REAL NOT NULL, sample_rate_hz REAL NOT NULL, seq_from INTEGER NOT NULL, seq_to INTEGER NOT NULL,
  n_samples INTEGER NOT NULL, lost_frames INTEGER NOT NULL, clipped INTEGER NOT NULL, power_on_t REAL NOT NULL);
CREATE TABLE IF NOT EXISTS soak_samples (
  soak_id INTEGER NOT NULL REFERENCES soaks(id), chunk INTEGER NOT NULL, n INTEGER NOT NULL,
  seq BLOB NOT NULL, raw BLOB NOT NULL, status BLOB NOT NULL, PRIMARY KEY (soak_id, chunk));
"""

CHUNK = 65536
# How a dwell's samples are laid out (meta ``sample_layout``, docs/run-store.md):
# 1 (stores without the key): raw (n, 4) u16 rate1, temp1, rate2, temp2; status u8 (v1 frame flags).
# 2: raw (n, 2·k) u16, rate and temperature of each of the k channels in the dwell's channel_mask in
#    increasing channel order; status u32 (power mask | clip mask << 16).
SAMPLE_LAYOUT = 2
SAMPLE_LAYOUTS = (1, 2)  # the layouts this software reads
# what a dwell row may hold (a row outside these is store damage, refused rather than analysed)
SAMPLE_RATE_HZ = (1.0, 1000.0)  # the procedure's sample_rate_hz range
MAX_ABS_RATE_DPS = 1e5
TEMPERATURE_C = (-273.15, 1000.0)
COMMITTED_FILE = STORE_FILE + ".committed"  # how many dwells were committed, written after each commit
CHECKPOINT_WALL_S = 2.0  # a committed dwell lives only in the WAL for at most this long (wall clock)
_wall = time.monotonic


@dataclass
class DwellRecord:
    step: int
    stage: int
    attempt: int
    temperature_sp_c: float
    rate_cmd_dps: float
    channel_mask: int
    t_command: float
    t_at_rate: float
    t_dwell_start: float
    t_end: float
    stream_t0: float
    sample_rate_hz: float
    seq_from: int
    seq_to: int
    n_samples: int
    lost_frames: int
    clipped: int
    power_on_t: float
    chamber_pv_start_c: float | None
    chamber_pv_end_c: float | None
    table_rate_meas_dps: float | None
    flags: str = ""


@dataclass
class SoakRecord:
    """One piece of a powered soak's samples (the table at rest, the DUT powered; not a dwell).

    A soak is stored in pieces of at most ``SOAK_PIECE_S`` as it goes, each committed on its own,
    so a crash loses at most the piece in progress and a long soak is never held in memory."""

    step: int  # the soak step
    stage: int
    attempt: int
    temperature_sp_c: float
    channel_mask: int
    t_start: float  # the piece covers [t_start, t_end)
    t_end: float
    stream_t0: float
    sample_rate_hz: float
    seq_from: int
    seq_to: int
    n_samples: int
    lost_frames: int
    clipped: int
    power_on_t: float


TABLES = ("meta", "events", "steps_done", "dwells", "samples", "monitor")
SOAK_TABLES = ("soaks", "soak_samples")  # schema_version 2
SQLITE_MAGIC = b"SQLite format 3\x00"
INTACT = "an intact run store written by `bench run` (restore it from a backup, or start a new run)"


class RunStore:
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
            _check_store_file(self.file, path)
        try:
            if not create:  # checked through a read-only connection first: a damaged store gains no file
                probe = self._connect(readonly=True)
                try:
                    _check_schema(probe, self.file)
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

    def check_contents(self) -> None:
        """Refuse a store whose rows pass SQLite's checks but not the run store's own rules.

        The meta ``sample_layout`` and stored procedure, every dwell row (``dwells``) and the length
        of every sample chunk (read through SQL ``length()``, without loading the samples): a damaged
        value is an InputError naming the store, the table, column and dwell, rather than a crash or
        an export its own reader rejects.
        """
        _ = self.sample_layout  # read for its check: an unknown layout is an InputError naming meta.sample_layout
        self._check_procedure()
        recs = {rec.step: rec for rec in self.dwells()}
        rows = self.db.execute(
            "SELECT d.step, s.chunk, s.n, length(s.seq), length(s.raw), length(s.status) "
            "FROM samples s JOIN dwells d ON d.id = s.dwell_id"
        ).fetchall()
        for step, chunk, n, *lengths in rows:
            self._check_chunk(recs[step], chunk, n, *lengths)
        pieces = dict(self.soak_pieces())
        if pieces:
            rows = self.db.execute(
                "SELECT soak_id, chunk, n, length(seq), length(raw), length(status) FROM soak_samples"
            ).fetchall()
            for rid, chunk, n, *lengths in rows:
                if rid not in pieces:
                    raise self._damage(
                        f"soak_samples (soak piece {rid})",
                        "samples of no soak piece",
                        "samples of a row of the soaks table",
                    )
                self._check_chunk(pieces[rid], chunk, n, *lengths)

    def _damage(self, where: str, found: object, allowed: str) -> InputError:
        return InputError(str(self.file), where, found, allowed + " (" + INTACT + ")", "damaged run store")

    def _check_procedure(self) -> None:
        text = self.meta("procedure_text")
        try:
            if not isinstance(text, str):
                raise TypeError(f"a {type(text).__name__}")
            compile_procedure(load_yaml(text, f"{self.file} meta.procedure_text"))
        except (InputError, TypeError) as exc:
            raise self._damage(
                "meta.procedure_text",
                f"a procedure that does not compile ({exc})",
                "the procedure text `bench run` stored",
            ) from None

    def _check_dwell(self, rec: DwellRecord) -> DwellRecord:
        """``rec`` if its values are ones `bench run` writes, else the store's InputError naming the column and
        dwell."""
        at = f"dwells.%s (dwell step {rec.step})"
        limit = 3 if self.sample_layout == 1 else (1 << 32) - 1
        if (
            isinstance(rec.channel_mask, bool)
            or not isinstance(rec.channel_mask, int)
            or not 0 < rec.channel_mask <= limit
        ):
            raise self._damage(at % "channel_mask", rec.channel_mask, f"a channel mask 1 to {limit}")
        ranges = {
            "sample_rate_hz": SAMPLE_RATE_HZ,
            "rate_cmd_dps": (-MAX_ABS_RATE_DPS, MAX_ABS_RATE_DPS),
            "temperature_sp_c": TEMPERATURE_C,
            "table_rate_meas_dps": (-MAX_ABS_RATE_DPS, MAX_ABS_RATE_DPS),
            "chamber_pv_start_c": TEMPERATURE_C,
            "chamber_pv_end_c": TEMPERATURE_C,
        }
        for col, (lo, hi) in ranges.items():
            v = getattr(rec, col)
            if v is None and col in ("table_rate_meas_dps", "chamber_pv_start_c", "chamber_pv_end_c"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:  # NaN fails too
                raise self._damage(at % col, v, f"a finite number {lo:g} to {hi:g}")
        for col in ("t_command", "t_at_rate", "t_dwell_start", "t_end", "stream_t0", "power_on_t"):
            v = getattr(rec, col)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise self._damage(at % col, v, "a finite time in seconds")
        return rec

    def _check_soak(self, rid: int, rec: SoakRecord) -> SoakRecord:
        """``rec`` if its values are ones `bench run` writes, else the store's InputError naming the column and
        piece."""
        at = f"soaks.%s (soak step {rec.step}, piece {rid})"
        limit = 3 if self.sample_layout == 1 else (1 << 32) - 1
        if (
            isinstance(rec.channel_mask, bool)
            or not isinstance(rec.channel_mask, int)
            or not 0 < rec.channel_mask <= limit
        ):
            raise self._damage(at % "channel_mask", rec.channel_mask, f"a channel mask 1 to {limit}")
        for col, (lo, hi) in {"sample_rate_hz": SAMPLE_RATE_HZ, "temperature_sp_c": TEMPERATURE_C}.items():
            v = getattr(rec, col)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise self._damage(at % col, v, f"a finite number {lo:g} to {hi:g}")
        for col in ("t_start", "t_end", "stream_t0", "power_on_t"):
            v = getattr(rec, col)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise self._damage(at % col, v, "a finite time in seconds")
        return rec

    def _width(self, rec: DwellRecord | SoakRecord) -> int:
        """u16 columns of a stored sample frame of dwell ``rec``."""
        return 4 if self.sample_layout == 1 else 2 * len(mask_channels(rec.channel_mask))

    def _check_chunk(
        self, rec: DwellRecord | SoakRecord, chunk: int, n: Any, seq_len: Any, raw_len: Any, st_len: Any
    ) -> None:
        """A sample chunk's blobs hold ``n`` frames each: seq u32, raw ``_width`` u16, status u8/u32 (by layout)."""
        st_size = 1 if self.sample_layout == 1 else 4
        want = (4, 2 * self._width(rec), st_size)
        if (
            isinstance(n, bool)
            or not isinstance(n, int)
            or n < 0
            or [seq_len, raw_len, st_len] != [n * w for w in want]
        ):
            where = (
                f"samples (dwell step {rec.step}, chunk {chunk})"
                if isinstance(rec, DwellRecord)
                else f"soak_samples (soak step {rec.step}, chunk {chunk})"
            )
            raise self._damage(
                where,
                f"n={n!r} with blobs seq/raw/status of {seq_len}/{raw_len}/{st_len} bytes",
                f"n frames of {want[0]}/{want[1]}/{want[2]} bytes each (channel_mask {rec.channel_mask}, "
                f"sample_layout {self.sample_layout})",
            )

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
    @property
    def sample_layout(self) -> int:
        """1 for stores written before N-channel fixtures, else ``SAMPLE_LAYOUT``."""
        if not hasattr(self, "_layout"):
            layout = self.meta("sample_layout", 1)
            if layout not in SAMPLE_LAYOUTS or isinstance(layout, bool):
                raise InputError(
                    str(self.file),
                    "meta.sample_layout",
                    layout,
                    f"one of {', '.join(map(str, SAMPLE_LAYOUTS))} "
                    "(the layouts this version reads; a newer one needs a newer gyrobench)",
                    "unknown run store sample layout",
                )
            self._layout = int(layout)
        return self._layout

    def _stored_columns(
        self, rec: DwellRecord | SoakRecord, raw: np.ndarray, status: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The box's samples (raw: channel c at columns 2(c-1), 2(c-1)+1; status: power | clip << 16) as this
        store keeps them."""
        status = np.asarray(status, dtype=np.uint32)
        if self.sample_layout == 1:
            out = np.zeros((len(raw), 4), dtype=np.uint16)
            out[:, : min(4, raw.shape[1])] = raw[:, :4]
            return out, ((status & 0x3) | (((status >> 16) & 0x3) << 2)).astype(np.uint8)
        cols = [j for c in mask_channels(rec.channel_mask) for j in (2 * (c - 1), 2 * (c - 1) + 1)]
        return np.ascontiguousarray(raw[:, cols]), status

    def channel_counts(
        self, rec: DwellRecord | SoakRecord, raw: np.ndarray, channel: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """(rate counts, temperature counts) of ``channel`` in a dwell's stored ``raw``, whatever the layout."""
        if self.sample_layout == 1:
            j = 2 * (channel - 1)
        else:
            chans = mask_channels(rec.channel_mask)
            if channel not in chans:
                raise KeyError(f"channel {channel} was not recorded in dwell {rec.step}")
            j = 2 * chans.index(channel)
        return raw[:, j], raw[:, j + 1]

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

    def _insert_chunks(self, table: str, row_id: int, seq: np.ndarray, raw: np.ndarray, status: np.ndarray) -> None:
        """The chunked blobs of one dwell or soak piece (inside the caller's transaction)."""
        seq32 = np.ascontiguousarray(seq, dtype="<u4")
        raw16 = np.ascontiguousarray(raw, dtype="<u2")
        st8 = np.ascontiguousarray(status, dtype="u1" if self.sample_layout == 1 else "<u4")
        for chunk, start in enumerate(range(0, max(len(seq32), 1), CHUNK)):
            end = start + CHUNK
            self.db.execute(
                f"INSERT INTO {table} VALUES (?,?,?,?,?,?)",
                (
                    row_id,
                    chunk,
                    len(seq32[start:end]),
                    seq32[start:end].tobytes(),
                    raw16[start:end].tobytes(),
                    st8[start:end].tobytes(),
                ),
            )

    def _chunks(self, rec: DwellRecord | SoakRecord | None, rows: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(seq, raw, status) from chunk rows (seq, raw, status, chunk, n), each checked against ``rec``."""
        width = 4 if rec is None else self._width(rec)
        st_type = "u1" if self.sample_layout == 1 else "<u4"
        if rec is not None:
            for r in rows:
                self._check_chunk(rec, r[3], r[4], *(len(b) if isinstance(b, bytes) else None for b in r[:3]))
        if not rows:
            return np.zeros(0, np.int64), np.zeros((0, width), np.uint16), np.zeros(0, np.dtype(st_type))
        seq = np.concatenate([np.frombuffer(r[0], "<u4") for r in rows]).astype(np.int64)
        raw = np.concatenate([np.frombuffer(r[1], "<u2") for r in rows]).reshape(-1, width)
        st = np.concatenate([np.frombuffer(r[2], st_type) for r in rows])
        return seq, raw, st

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


def readonly_uri(file: str | Path) -> str:
    """The SQLite URI that opens ``file`` read-only: the one way every reader builds it.

    ``Path.as_uri`` percent-escapes the path, so a ``?``, ``#`` or ``%`` in a run's name stays part of
    the file name (unescaped, ``runs/ok?x`` opened ``runs/ok`` read-write and created it) and a name
    that is not valid UTF-8 is escaped byte by byte. Without a ``-wal`` file everything committed is
    in the main file, read as immutable, so that not even the ``-shm`` index is created (a reader never
    adds a file to a store, nor to a damaged one).
    """
    path = Path(file).resolve()
    uri = path.as_uri() + "?mode=ro"
    if not Path(str(path) + "-wal").exists():
        uri += "&immutable=1"
    return uri


def mask_channels(mask: int) -> list[int]:
    """The channels (1-based, increasing) of a channel mask."""
    return [c for c in range(1, 33) if mask & (1 << (c - 1))]


def store_error(file: Path, exc: Exception) -> InputError:
    """A damaged or unusable store as an InputError naming its file."""
    text = str(exc)
    if "readonly" in text or "read-only" in text:
        return InputError(str(file), None, text, "a run store on a writable disk", "cannot write the run store")
    if "full" in text:
        return InputError(
            str(file), None, text, "a disk with free space for the run store", "cannot write the run store"
        )
    return InputError(str(file), None, f"a damaged database ({text})", INTACT, "not a usable run store")


def _check_store_file(file: Path, directory: Path) -> None:
    if not file.exists():
        raise InputError(str(directory), None, "no run store here", f"a run directory containing {STORE_FILE}")
    if not file.is_file():
        raise InputError(str(file), None, "not a regular file", INTACT, "not a usable run store")
    try:
        with open(file, "rb") as fh:
            head = fh.read(len(SQLITE_MAGIC))
    except OSError as exc:
        raise InputError(
            str(file), None, exc.strerror or str(exc), "a readable run store", "cannot read the run store"
        ) from None
    if len(head) == 0:
        raise InputError(str(file), None, "an empty file (0 bytes)", INTACT, "not a usable run store")
    if head != SQLITE_MAGIC:
        raise InputError(str(file), None, "not an SQLite database", INTACT, "not a usable run store")


def _check_schema(db: sqlite3.Connection, file: Path) -> None:
    names = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    missing = [t for t in TABLES if t not in names]
    if missing:
        raise InputError(
            str(file), None, f"an SQLite database without the table(s) {', '.join(missing)}", INTACT, "not a run store"
        )
    problems = [r[0] for r in db.execute("PRAGMA quick_check(5)")]
    if problems != ["ok"]:
        raise InputError(
            str(file), None, "a damaged database (" + "; ".join(problems) + ")", INTACT, "not a usable run store"
        )
    row = db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
    if row is None:
        raise InputError(str(file), None, "no schema_version in its meta table", INTACT, "not a run store")
    try:
        version = json.loads(row[0])
    except (ValueError, TypeError):
        version = row[0]
    if version not in SCHEMA_VERSIONS or isinstance(version, bool):
        raise InputError(
            str(file),
            "meta.schema_version",
            version,
            f"{' or '.join(map(str, SCHEMA_VERSIONS))} (the "
            "schemas this version reads; a newer one needs a newer gyrobench)",
            "unknown run store schema",
        )
    missing = [t for t in SOAK_TABLES if t not in names] if version >= 2 else []
    if missing:
        raise InputError(
            str(file),
            None,
            f"a schema_version {version} store without the table(s) {', '.join(missing)}",
            INTACT,
            "not a run store",
        )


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
