"""The run store's schema: its file names, tables, versions and the records of its rows (docs/run-store.md).

``bench.data.store`` (the ``RunStore``) reads and writes it; ``bench.data.storecheck`` says whether a
file is an intact store of it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

SCHEMA_VERSION = 2
# 1: no soak tables. 2: adds ``soaks`` and ``soak_samples`` (the DUT's output during a powered soak);
# a version-1 store is read as one without soak samples, and opened for writing (resume) gains the tables.
SCHEMA_VERSIONS = (1, 2)
STORE_FILE = "run.sqlite"
COMMITTED_FILE = STORE_FILE + ".committed"  # how many dwells were committed, written after each commit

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

NOT_RECORDED = "not_recorded"  # a dwell's flag: measured without keeping its samples (``record: false``)
TABLES = ("meta", "events", "steps_done", "dwells", "samples", "monitor")
SOAK_TABLES = ("soaks", "soak_samples")  # schema_version 2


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
