"""The run store: one SQLite database (WAL mode) per run.

It holds the procedure text and hash, bench and sim config, instrument identities, software
version, an event log, per-dwell records, monitor readings and raw samples in chunked blobs. A
dwell's samples and its record are committed in one transaction, so a crash loses at most the
dwell in progress (see docs/run-store.md).
"""

from __future__ import annotations

import json
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from bench import __version__
from bench.errors import InputError

SCHEMA_VERSION = 1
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
"""

CHUNK = 65536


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


class RunStore:
    """One run's database. Open an existing run with ``RunStore.open(path)``."""

    def __init__(self, path: Path, create: bool):
        self.dir = path
        self.file = path / STORE_FILE
        if create:
            path.mkdir(parents=True, exist_ok=True)
        elif not self.file.exists():
            raise InputError(str(path), None, "no run store here", f"a run directory containing {STORE_FILE}")
        self.db = sqlite3.connect(self.file, timeout=30, isolation_level=None, check_same_thread=False)
        self._monitor_buf: list[tuple] = []
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=FULL")
        self.db.executescript(DDL)
        if create:
            self.set_meta("schema_version", SCHEMA_VERSION)
            self.set_meta("software_version", __version__)
            self.set_meta("created_wall", time.time())

    @classmethod
    def create(cls, path: str | Path) -> "RunStore":
        return cls(Path(path), create=True)

    @classmethod
    def open(cls, path: str | Path) -> "RunStore":
        p = Path(path)
        if p.is_file() and p.name == STORE_FILE:
            p = p.parent
        return cls(p, create=False)

    def close(self) -> None:
        try:
            self.flush_monitor()
        finally:
            self.db.close()

    # -- meta --------------------------------------------------------------------------------
    def set_meta(self, key: str, value: Any) -> None:
        self.flush_monitor()
        self.db.execute("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)", (key, json.dumps(value)))

    def meta(self, key: str, default: Any = None) -> Any:
        row = self.db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return json.loads(row[0]) if row else default

    def all_meta(self) -> dict:
        return {k: json.loads(v) for k, v in self.db.execute("SELECT key, value FROM meta")}

    # -- events and progress --------------------------------------------------------------------
    def event(self, t_bench: float, kind: str, message: str, step: int | None = None, **context: Any) -> None:
        self.flush_monitor()
        self.db.execute("INSERT INTO events(t_bench, t_wall, kind, step, message, context) VALUES (?,?,?,?,?,?)",
                        (t_bench, time.time(), kind, step, message, json.dumps(context, default=str) if context else None))

    def events(self, kind: str | None = None) -> list[dict]:
        q = "SELECT t_bench, t_wall, kind, step, message, context FROM events"
        rows = self.db.execute(q + (" WHERE kind = ?" if kind else "") + " ORDER BY id", (kind,) if kind else ())
        return [{"t_bench": r[0], "t_wall": r[1], "kind": r[2], "step": r[3], "message": r[4],
                 "context": json.loads(r[5]) if r[5] else {}} for r in rows]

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
        rows = self.db.execute("SELECT t, chamber_sp_c, chamber_pv_c, table_rate_dps, dut_temp_c FROM monitor ORDER BY t").fetchall()
        out = np.array(rows, dtype=float).reshape(-1, 5)
        return out[np.isfinite(out[:, 2])] if with_chamber_reading else out

    # -- dwells --------------------------------------------------------------------------------
    def add_dwell(self, rec: DwellRecord, seq: np.ndarray, raw: np.ndarray, status: np.ndarray) -> int:
        """Write a dwell's record and samples, and mark its step done, in one durable transaction."""
        cols = list(rec.__dataclass_fields__)
        self.flush_monitor()
        with self.db:
            self.db.execute("BEGIN")
            self.db.execute(f"DELETE FROM samples WHERE dwell_id IN (SELECT id FROM dwells WHERE step = ?)", (rec.step,))
            self.db.execute("DELETE FROM dwells WHERE step = ?", (rec.step,))
            cur = self.db.execute(f"INSERT INTO dwells({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                                  [getattr(rec, c) for c in cols])
            dwell_id = cur.lastrowid
            seq32 = np.ascontiguousarray(seq, dtype="<u4")
            raw16 = np.ascontiguousarray(raw, dtype="<u2")
            st8 = np.ascontiguousarray(status, dtype="u1")
            for chunk, start in enumerate(range(0, max(len(seq32), 1), CHUNK)):
                end = start + CHUNK
                self.db.execute("INSERT INTO samples VALUES (?,?,?,?,?,?)",
                                (dwell_id, chunk, len(seq32[start:end]), seq32[start:end].tobytes(),
                                 raw16[start:end].tobytes(), st8[start:end].tobytes()))
            self.db.execute("INSERT OR REPLACE INTO steps_done(step, kind, t_end) VALUES (?,?,?)", (rec.step, "dwell", rec.t_end))
        return int(dwell_id)

    def dwells(self) -> list[DwellRecord]:
        cols = list(DwellRecord.__dataclass_fields__)
        rows = self.db.execute(f"SELECT {', '.join(cols)} FROM dwells ORDER BY t_command").fetchall()
        return [DwellRecord(*r) for r in rows]

    def dwell_ids(self) -> list[int]:
        return [r[0] for r in self.db.execute("SELECT id FROM dwells ORDER BY t_command")]

    def samples(self, dwell_step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(seq, raw (n, 4), status) of one dwell, by its step number."""
        rows = self.db.execute(
            "SELECT s.seq, s.raw, s.status FROM samples s JOIN dwells d ON d.id = s.dwell_id "
            "WHERE d.step = ? ORDER BY s.chunk", (dwell_step,)).fetchall()
        if not rows:
            return np.zeros(0, np.int64), np.zeros((0, 4), np.uint16), np.zeros(0, np.uint8)
        seq = np.concatenate([np.frombuffer(r[0], "<u4") for r in rows]).astype(np.int64)
        raw = np.concatenate([np.frombuffer(r[1], "<u2") for r in rows]).reshape(-1, 4)
        st = np.concatenate([np.frombuffer(r[2], "u1") for r in rows])
        return seq, raw, st

    def iter_samples(self) -> Iterator[tuple[DwellRecord, np.ndarray, np.ndarray, np.ndarray]]:
        for rec in self.dwells():
            yield (rec, *self.samples(rec.step))

    def size_bytes(self) -> int:
        return sum(p.stat().st_size for p in self.dir.glob(STORE_FILE + "*"))
