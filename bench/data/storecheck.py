"""Whether a file is an intact run store: the file and its schema when it is opened, then its rows.

A damaged store is an InputError naming the file, and the table, column and dwell where it is
damaged, rather than a crash or an export its own reader rejects. ``StoreChecks`` is mixed into
``bench.data.store.RunStore``: it reads through the store's ``db``, ``meta`` and row readers.
"""

from __future__ import annotations

import itertools
import json
import math
import sqlite3
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bench.config.dutslots import MAX_CHANNELS
from bench.config.procedure import compile_procedure
from bench.core.errors import InputError
from bench.core.schema import load_yaml
from bench.core.states import RunStatus
from bench.data.storeschema import (
    NOT_RECORDED,
    SCHEMA_VERSIONS,
    SOAK_TABLES,
    STORE_FILE,
    TABLES,
    DwellRecord,
    SoakRecord,
)

# what a dwell row may hold (a row outside these is store damage, refused rather than analysed)
SAMPLE_RATE_HZ = (1.0, 1000.0)  # the procedure's sample_rate_hz range
MAX_ABS_RATE_DPS = 1e5
TEMPERATURE_C = (-273.15, 1000.0)
SQLITE_MAGIC = b"SQLite format 3\x00"
INTACT = "an intact run store written by `bench run` (restore it from a backup, or start a new run)"
LATEST_WALL = 253402300799.0  # 9999-12-31T23:59:59Z: the latest wall time a date can show


def _number(v: Any, lo: float, hi: float) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and lo <= v <= hi  # NaN fails too


def _count(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, int) and v >= 0


def _counts(v: Any) -> bool:
    return isinstance(v, dict) and all(_count(n) for n in v.values())


def _dut(v: Any) -> bool:
    return (
        isinstance(v, dict)
        and not isinstance(v.get("channel"), bool)
        and isinstance(v.get("channel"), int)
        and 1 <= v["channel"] <= MAX_CHANNELS
        and isinstance(v.get("serial"), (str, type(None)))
    )


def _duts(duts: list[dict]) -> str:
    return (
        ", ".join(f"channel {d['channel']}" + (f" ({d['serial']})" if d.get("serial") else "") for d in duts) or "none"
    )


STATUSES = ", ".join(RunStatus)
# what each meta key `bench run` writes may hold: (holds, allowed); a key not listed is not read
META_RULES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "status": (lambda v: v in tuple(RunStatus), f"one of {STATUSES}"),
    "status_before_alarm": (lambda v: v in tuple(RunStatus), f"one of {STATUSES}"),
    "status_message": (lambda v: v is None or isinstance(v, str), "a text or null"),
    "created_wall": (lambda v: _number(v, 0.0, LATEST_WALL), f"a POSIX time 0 to {LATEST_WALL:.0f} s"),
    "t_bench_end": (lambda v: v is None or _number(v, 0.0, sys.float_info.max), "null or a finite time ≥ 0 s"),
    "wall_s": (lambda v: v is None or _number(v, 0.0, sys.float_info.max), "null or a finite time ≥ 0 s"),
    "mode": (lambda v: v in ("sim", "hardware"), "sim or hardware"),
    "procedure_file": (lambda v: isinstance(v, str), "a text"),
    "procedure_sha256": (lambda v: isinstance(v, str), "a text"),
    "software_version": (lambda v: isinstance(v, str), "a text"),
    "seed": (lambda v: not isinstance(v, bool) and isinstance(v, int), "an integer"),
    "bench_config": (lambda v: isinstance(v, dict), "an object"),
    "sim_config": (lambda v: isinstance(v, dict), "an object"),
    "sim_state_at_end": (lambda v: isinstance(v, dict), "an object"),
    "instruments": (
        lambda v: isinstance(v, dict) and all(isinstance(x, str) for x in v.values()),
        "an object of instrument identities (texts)",
    ),
    "instrument_segments": (lambda v: isinstance(v, list) and all(isinstance(x, dict) for x in v), "a list of objects"),
    "faults_injected": (_counts, "an object of fault counts (integers ≥ 0)"),
    "faults_injected_live": (lambda v: v is None or _counts(v), "null or an object of fault counts (integers ≥ 0)"),
    "dwells_lost_with_wal": (_count, "an integer ≥ 0"),
    "duts": (
        lambda v: isinstance(v, list) and all(_dut(d) for d in v),
        f"a list of DUTs {{channel: 1 to {MAX_CHANNELS}, serial: a text or null}}",
    ),
}


class StoreChecks:
    """The run store's own rules on its rows, beyond SQLite's checks."""

    def check_contents(self) -> None:
        """Refuse a store whose rows pass SQLite's checks but not the run store's own rules.

        The meta ``sample_layout`` and stored procedure, every dwell row (``dwells``) and the length
        of every sample chunk (read through SQL ``length()``, without loading the samples): a damaged
        value is an InputError naming the store, the table, column and dwell, rather than a crash or
        an export its own reader rejects.
        """
        _ = self.sample_layout  # read for its check: an unknown layout is an InputError naming meta.sample_layout
        plan = self._check_procedure()
        self._check_meta(plan)
        recs = {rec.step: rec for rec in self.dwells()}
        rows = self.db.execute(
            "SELECT d.step, s.chunk, s.n, length(s.seq), length(s.raw), length(s.status) "
            "FROM samples s JOIN dwells d ON d.id = s.dwell_id"
        ).fetchall()
        stored = dict.fromkeys(recs, 0)
        for step, chunk, n, *lengths in rows:
            self._check_chunk(recs[step], chunk, n, *lengths)
            stored[step] += n
        for step, rec in recs.items():
            want = 0 if NOT_RECORDED in rec.flags.split(",") else rec.n_samples
            if stored[step] != want:
                raise self._damage(
                    f"samples.n (dwell step {step})",
                    f"{stored[step]} frames in its sample chunks",
                    f"the {want} frames of its dwells.n_samples"
                    + (" (a dwell flagged not_recorded keeps none)" if want == 0 else ""),
                )
        pieces = dict(self.soak_pieces())
        if pieces:
            rows = self.db.execute(
                "SELECT soak_id, chunk, n, length(seq), length(raw), length(status) FROM soak_samples"
            ).fetchall()
            in_piece = dict.fromkeys(pieces, 0)
            for rid, chunk, n, *lengths in rows:
                if rid not in pieces:
                    raise self._damage(
                        f"soak_samples (soak piece {rid})",
                        "samples of no soak piece",
                        "samples of a row of the soaks table",
                    )
                self._check_chunk(pieces[rid], chunk, n, *lengths)
                in_piece[rid] += n
            for rid, rec in pieces.items():
                if in_piece[rid] != rec.n_samples:
                    raise self._damage(
                        f"soak_samples.n (soak step {rec.step}, piece {rid})",
                        f"{in_piece[rid]} frames in its sample chunks",
                        f"the {rec.n_samples} frames of its soaks.n_samples",
                    )

    def _damage(self, where: str, found: object, allowed: str) -> InputError:
        return InputError(str(self.file), where, found, allowed + " (" + INTACT + ")", "damaged run store")

    def _check_meta(self, plan: Any) -> None:
        """Every meta value is JSON of the type and range ``META_RULES`` allow, and ``duts`` are the
        procedure's DUT channels: the one check of the meta every reader relies on."""
        for key, text in self.db.execute("SELECT key, value FROM meta ORDER BY key"):
            try:
                value = json.loads(text)
            except (ValueError, TypeError):
                raise self._damage(f"meta.{key}", f"not JSON ({str(text)[:40]!r})", "a JSON value") from None
            rule = META_RULES.get(key)
            if rule is not None and not rule[0](value):
                raise self._damage(f"meta.{key}", value, rule[1])
        duts, planned = self.meta("duts"), [d.to_json() for d in plan.duts]
        if duts is not None and duts != planned:
            raise self._damage(
                "meta.duts",
                f"DUTs {_duts(duts)}",
                f"the stored procedure's dut.channels: {_duts(planned)}",
            )

    def _check_procedure(self) -> Any:
        """The stored procedure, compiled (a procedure that does not compile is store damage)."""
        text = self.meta("procedure_text")
        try:
            if not isinstance(text, str):
                raise TypeError(f"a {type(text).__name__}")
            return compile_procedure(load_yaml(text, f"{self.file} meta.procedure_text"))
        except (InputError, TypeError) as exc:
            raise self._damage(
                "meta.procedure_text",
                f"a procedure that does not compile ({exc})",
                "the procedure text `bench run` stored",
            ) from None

    def _check_frames(self, rec: DwellRecord | SoakRecord, at: str) -> None:
        """What dwells and soak pieces share: a channel mask within the layout, and frame counts that add
        up (``n_samples + lost_frames`` are the frames ``seq_from`` to ``seq_to``, as the DAQ counts them)."""
        limit = 3 if self.sample_layout == 1 else (1 << MAX_CHANNELS) - 1
        if not (isinstance(rec.channel_mask, int) and _number(rec.channel_mask, 1, limit)):
            raise self._damage(
                at % "channel_mask",
                rec.channel_mask,
                f"a channel mask 1 to {limit} (channels 1 to {limit.bit_length()})",
            )
        for col in ("seq_from", "seq_to", "n_samples", "lost_frames", "clipped"):
            v = getattr(rec, col)
            if not _count(v):
                raise self._damage(at % col, v, "an integer ≥ 0")
        if rec.seq_to < rec.seq_from:
            raise self._damage(at % "seq_to", f"{rec.seq_to} before seq_from {rec.seq_from}", "seq_to ≥ seq_from")
        frames = rec.seq_to - rec.seq_from + 1
        if rec.n_samples + rec.lost_frames != frames:
            raise self._damage(
                at % "n_samples",
                f"{rec.n_samples} samples and {rec.lost_frames} lost frames",
                f"n_samples + lost_frames = the {frames} frames seq_from {rec.seq_from} to seq_to {rec.seq_to}",
            )

    def _check_dwell(self, rec: DwellRecord) -> DwellRecord:
        """``rec`` if its values are ones `bench run` writes, else the store's InputError naming the column and
        dwell."""
        at = f"dwells.%s (dwell step {rec.step})"
        self._check_frames(rec, at)
        if not isinstance(rec.flags, str):
            raise self._damage(at % "flags", rec.flags, "a text of comma-separated flags")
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
        self._check_order(rec, at, ("t_command", "t_at_rate", "t_dwell_start", "t_end"))
        return rec

    def _check_order(self, rec: DwellRecord | SoakRecord, at: str, cols: tuple[str, ...]) -> None:
        """The times ``cols`` of ``rec`` come in that order (a dwell's phases, a soak piece's span)."""
        for before, col in itertools.pairwise(cols):
            if getattr(rec, col) < getattr(rec, before):
                raise self._damage(
                    at % col,
                    f"{getattr(rec, col):g} s, before {before} {getattr(rec, before):g} s",
                    " ≤ ".join(cols) + " (bench seconds)",
                )

    def _check_soak(self, rid: int, rec: SoakRecord) -> SoakRecord:
        """``rec`` if its values are ones `bench run` writes, else the store's InputError naming the column and
        piece."""
        at = f"soaks.%s (soak step {rec.step}, piece {rid})"
        self._check_frames(rec, at)
        for col, (lo, hi) in {"sample_rate_hz": SAMPLE_RATE_HZ, "temperature_sp_c": TEMPERATURE_C}.items():
            v = getattr(rec, col)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise self._damage(at % col, v, f"a finite number {lo:g} to {hi:g}")
        for col in ("t_start", "t_end", "stream_t0", "power_on_t"):
            v = getattr(rec, col)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise self._damage(at % col, v, "a finite time in seconds")
        self._check_order(rec, at, ("t_start", "t_end"))
        return rec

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


def check_store_file(file: Path, directory: Path) -> None:
    """The run store's database file exists, is a regular file and an SQLite database (else exit 2, naming it)."""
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


def check_schema(db: sqlite3.Connection, file: Path) -> None:
    """The store has every table of its schema (else exit 2, naming what is missing)."""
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
