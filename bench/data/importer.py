"""Foreign recordings: a typed mapping (docs/import.md) turns another set-up's CSV into the recording CSV.

A mapping names, for each column of the recording CSV (docs/recording-csv.md), where its values
come from (a column of the recording, a column of an optional second log joined by time, or a
constant) and in which unit (rad/s, °/s, mV, V, counts with a scale, °C, °F, K). It says how time
is written (seconds, milliseconds, time of day, ISO 8601) and, for a second log, how its rows pair
with the recording's. Everything is checked before anything is written: a mapping that does not
fit the file (a missing column, a cell that is not a number, a value out of the recording CSV's
range, a log that does not cover the recording) is an InputError naming the file, line and key.

The csv module reads (it copes with byte-order marks, CRLF and trailing empty columns); numpy
holds the columns; ``bench.data.recording.write_csv`` writes, so an import is the same format as an export.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np

from bench.core.errors import InputError, Place
from bench.core.inputs import PLAIN_DECIMAL_ALLOWED, plain_float
from bench.core.schema import F, ListOf, OneOf, Schema, did_you_mean, load_validated
from bench.data.recording import RANGES, open_text

# units, each to the recording's: rates to °/s, voltages to mV, temperatures to °C
RATE_UNITS = {"rad/s": 180.0 / math.pi, "°/s": 1.0, "deg/s": 1.0}
VOLT_UNITS = {"mV": 1.0, "V": 1000.0}
TEMP_UNITS = ("°C", "degC", "°F", "degF", "K")
COUNTS = "counts"
TIME_FORMATS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "clock": None, "iso": None}
MAX_SOURCE_BYTES = 500_000_000

_SOURCE_KEYS = {
    "column": F("str", doc="a column of the recording (its header name)"),
    "log": F("str", doc="a column of the joined log (its header name)"),
    "constant": F("float", min=-1e6, max=1e6, doc="the same value on every row"),
    "scale": F(
        "float",
        min=-1e9,
        max=1e9,
        doc="multiplies the value (after zero is subtracted); for counts: the unit per count",
    ),
    "zero": F("float", min=-1e9, max=1e9, default=0.0, doc="subtracted from the value first (counts at zero)"),
}


def _value_schema(name: str, units: tuple[str, ...], extra: dict | None = None) -> F:
    return F(Schema({**_SOURCE_KEYS, "unit": F("str", required=True, choices=units), **(extra or {})}, name))


GYRO = _value_schema(
    "gyro output",
    tuple(RATE_UNITS) + tuple(VOLT_UNITS) + (COUNTS,),
    {
        "scale_unit": F(
            "str", choices=tuple(RATE_UNITS) + tuple(VOLT_UNITS), doc="with unit counts: what scale × counts is"
        ),
        "mv_per_dps": F("float", min=1e-6, max=1e6, default=1.0, doc="for a rate output: the mV written per °/s"),
        "valid": F(Schema({"min": F("float"), "max": F("float")}, "valid range"), doc="rows outside it are dropped"),
    },
)
TEMP = _value_schema(
    "temperature",
    TEMP_UNITS + (COUNTS,),
    {
        "scale_unit": F("str", choices=TEMP_UNITS, doc="with unit counts: what scale × counts is"),
    },
)
RATE = _value_schema("table rate", tuple(RATE_UNITS))
RAW = _value_schema("raw ADC counts", (COUNTS,))
TIME = F(
    Schema(
        {"column": F("str", required=True), "format": F("str", required=True, choices=tuple(TIME_FORMATS))},
        "time column",
    ),
    required=True,
)

MAPPING_SCHEMA = Schema(
    {
        "description": F("str", default=""),
        "delimiter": F("str", default=",", choices=(",", ";", "\t", " ", "|")),
        "header_line": F("int", min=1, max=1000, default=1, doc="the line of the column names"),
        "time": TIME,
        "columns": F(
            Schema(
                {
                    "gyro": F(
                        OneOf([GYRO, F(ListOf(GYRO, 1, 16))]),
                        doc="one gyro output, or a list of them (DUT channels 1, 2, …: the axes of an IMU)",
                    ),
                    "gyro_temp": TEMP,
                    "chamber_temp": TEMP,
                    "chamber_setpoint": TEMP,
                    "rate": RATE,
                    "raw_rate": RAW,
                    "raw_temp": RAW,
                },
                "columns",
            ),
            required=True,
        ),
        "settle_s": F("float", min=0.0, max=86400.0, doc="samples this long after a rate change are not dwell samples"),
        "log": F(
            Schema(
                {
                    "file": F(
                        "str", required=True, doc="path of the log, relative to the mapping's folder and inside it"
                    ),
                    "delimiter": F("str", default=",", choices=(",", ";", "\t", " ", "|")),
                    "header_line": F("int", min=1, max=1000, default=1),
                    "time": TIME,
                    "pairing": F(
                        Schema(
                            {
                                "by": F("str", required=True, choices=("bursts", "time")),
                                "gap_s": F(
                                    "float", min=1e-3, max=1e6, doc="bursts: rows further apart start a new burst"
                                ),
                                "first_row": F(
                                    OneOf([F("int", min=1, max=1_000_000), F("str", choices=("auto",))]),
                                    doc="bursts: the filled log row of the first burst (1 = the first), or auto",
                                ),
                                "offset_s": F(
                                    OneOf([F("float", min=-1e8, max=1e8), F("str", choices=("auto",))]),
                                    doc="time: seconds from the log's first filled row to the recording's first row, "
                                    "or auto",
                                ),
                                "tolerance_s": F(
                                    "float",
                                    min=1e-3,
                                    max=1e6,
                                    doc="time: the farthest a log row may be from its sample",
                                ),
                                "evidence": F(
                                    Schema(
                                        {"column": F("str", required=True), "log": F("str", required=True)}, "evidence"
                                    )
                                ),
                            },
                            "pairing",
                        ),
                        required=True,
                    ),
                },
                "log",
            )
        ),
    },
    "import mapping",
)


@dataclass
class Table:
    """A delimited text file as named string columns, with the file line of each row."""

    file: str
    header: list[str]
    rows: list[list[str]]
    lines: list[int]

    def column(self, name: str, place: Place, key: str) -> int:
        if name not in self.header:
            shown = ", ".join(h for h in self.header if h)
            raise InputError(
                place,
                key,
                f"'{name}', which {self.file} does not have",
                f"a column of {self.file}: {shown}",
                "no such column" + did_you_mean(name, self.header),
            )
        return self.header.index(name)

    def numbers(self, name: str, place: Place, key: str, allow_empty: bool = False) -> np.ndarray:
        """The column as floats; a cell that is no number is refused with its file:line:column."""
        j = self.column(name, place, key)
        out = np.empty(len(self.rows))
        for i, row in enumerate(self.rows):
            cell = row[j].strip() if j < len(row) else ""
            if cell == "" and allow_empty:
                out[i] = math.nan
                continue
            try:
                out[i] = plain_float(cell)
            except ValueError:
                raise InputError(
                    Place(self.file, self.lines[i], j + 1),
                    name,
                    repr(cell),
                    f"{PLAIN_DECIMAL_ALLOWED} (mapping key {key})",
                    "not a plain decimal number",
                ) from None
            if not math.isfinite(out[i]):
                raise InputError(Place(self.file, self.lines[i], j + 1), name, cell, "a finite number")
        return out


def read_table(path: Path, delimiter: str, header_line: int) -> Table:
    """Read a delimited text file into a Table: a regular file of at most MAX_SOURCE_BYTES (.gz too,
    bounded once decompressed), UTF-8 with an optional byte-order mark (bench.core.inputs)."""
    text = open_text(path, MAX_SOURCE_BYTES, "delimited text file (.gz allowed)")
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delimiter)
    header: list[str] | None = None
    rows, lines = [], []
    try:
        for row in reader:
            line = reader.line_num
            if line < header_line:
                continue
            if header is None:
                header = [h.strip() for h in row]
                continue
            if not any(c.strip() for c in row):
                continue
            rows.append(row)
            lines.append(line)
    except csv.Error as exc:
        raise InputError(Place(str(path), reader.line_num), None, str(exc), "delimited text") from None
    if header is None:
        raise InputError(Place(str(path), header_line), "header_line", "no such line", "the line of the column names")
    if not rows:
        raise InputError(Place(str(path), header_line + 1), None, "no data rows", "at least one row after the header")
    return Table(str(path), header, rows, lines)


def parse_times(table: Table, spec: dict, place: Place, key: str) -> np.ndarray:
    """The time column in seconds: elapsed numbers scaled, a time of day since midnight (wrapping past
    it), or ISO 8601 as Unix seconds. Blank cells are NaN (a log row without time is refused later)."""
    fmt = spec["format"]
    if TIME_FORMATS[fmt] is not None:
        return table.numbers(spec["column"], place, key) * TIME_FORMATS[fmt]
    j = table.column(spec["column"], place, key)
    out = np.empty(len(table.rows))
    day = 0.0
    for i, row in enumerate(table.rows):
        cell = row[j].strip() if j < len(row) else ""
        where = Place(table.file, table.lines[i], j + 1)
        if fmt == "clock":
            m = re.fullmatch(r"([0-9]{1,2}):([0-9]{2})(?::([0-9]{2}(?:\.[0-9]*)?))?", cell)  # ASCII digits only
            if not m or int(m.group(1)) > 23 or int(m.group(2)) > 59 or float(m.group(3) or 0) >= 60:
                raise InputError(where, spec["column"], repr(cell), "a time of day H:MM or HH:MM:SS (format: clock)")
            t = int(m.group(1)) * 3600 + int(m.group(2)) * 60 + float(m.group(3) or 0)
            if i and t + day < out[i - 1] - 12 * 3600:
                day += 86400.0  # past midnight
            out[i] = t + day
        else:
            try:
                if not cell.isascii():  # fromisoformat takes other scripts' digits
                    raise ValueError(cell)
                out[i] = datetime.fromisoformat(cell.replace("Z", "+00:00")).timestamp()
            except ValueError:
                raise InputError(where, spec["column"], repr(cell), "an ISO 8601 date and time (format: iso)") from None
    return out


# ---------------------------------------------------------------------------------------------
# the mapping
# ---------------------------------------------------------------------------------------------


@dataclass
class ValueSpec:
    """Where one recording column comes from, and how its unit converts."""

    key: str  # columns.NAME in the mapping
    place: Place
    column: str | None
    log: str | None
    constant: float | None
    unit: str
    scale: float
    zero: float
    scale_unit: str | None = None
    mv_per_dps: float = 1.0
    valid: tuple[float | None, float | None] | None = None


@dataclass
class Pairing:
    by: str
    gap_s: float | None
    first_row: int | str | None
    offset_s: float | str | None
    tolerance_s: float | None
    evidence: tuple[str, str] | None
    place: Place


@dataclass
class Mapping:
    file: str
    description: str
    delimiter: str
    header_line: int
    time: dict
    values: dict[str, ValueSpec]
    settle_s: float | None
    log: dict | None = None
    pairing: Pairing | None = None
    doc: object = field(default=None, repr=False)
    gyros: list[ValueSpec] = field(default_factory=list)  # one per DUT channel (gyros[0] is values["gyro"])


REQUIRED_VALUES = ("gyro", "gyro_temp", "chamber_temp", "chamber_setpoint", "rate")


def load_mapping(path: str | Path) -> Mapping:
    """Read and check a mapping file; every fault names its line and key (exit 2)."""
    data, doc = load_validated(path, MAPPING_SCHEMA, "import mapping")
    values: dict[str, ValueSpec] = {}
    gyros: list[ValueSpec] = []
    for name, spec in data["columns"].items():
        if name == "gyro" and isinstance(spec, list):
            gyros = [
                _value_spec(doc, name, item, f"columns.gyro[{i}]", ("columns", name, i)) for i, item in enumerate(spec)
            ]
            values[name] = gyros[0]
            continue
        v = _value_spec(doc, name, spec, f"columns.{name}", ("columns", name))
        if v is not None:
            values[name] = v
    gyros = gyros or [values["gyro"]]
    log = data["log"] if data["log"] and data["log"].get("file") else None
    pairing = None
    if log is not None:
        p = log["pairing"]
        evidence = (
            (p["evidence"]["column"], p["evidence"]["log"]) if p["evidence"] and p["evidence"]["column"] else None
        )
        pairing = Pairing(
            p["by"],
            p["gap_s"],
            p["first_row"],
            p["offset_s"],
            p["tolerance_s"],
            evidence,
            doc.place(("log", "pairing")),
        )
        auto = (p["first_row"] if p["by"] == "bursts" else p["offset_s"]) == "auto"
        if auto and evidence is None:
            raise InputError(
                pairing.place,
                "log.pairing.evidence",
                "no evidence",
                "evidence: {column: RECORDING_COLUMN, log: LOG_COLUMN} whose linear relation decides",
                "an automatic pairing needs evidence",
            )
        wrong = "offset_s" if p["by"] == "bursts" else "first_row"
        if p[wrong] is not None:
            raise InputError(
                doc.place(("log", "pairing", wrong)),
                f"log.pairing.{wrong}",
                p[wrong],
                "first_row with by: bursts, offset_s with by: time",
                f"not used with by: {p['by']}",
            )
    uses_log = [v.key for v in values.values() if v.log is not None]
    if uses_log and log is None:
        raise InputError(
            values[uses_log[0].split(".")[1]].place,
            uses_log[0],
            "a log column but no log",
            "a log: section naming the file and its pairing, or a column of the recording",
            "no log to join",
        )
    return Mapping(
        str(path),
        data["description"],
        data["delimiter"],
        data["header_line"],
        data["time"],
        values,
        data["settle_s"],
        log,
        pairing,
        doc,
        gyros,
    )


def resolve_log(mapping: Mapping, given: str | Path | None = None, src: str | Path | None = None) -> Path | None:
    """The second log's path: ``given`` (``--log FILE``: anywhere, the user named it), else the mapping's
    ``log.file``, relative to the mapping's folder and inside it. A mapping names no file outside its
    folder (``/etc/passwd``, ``../../x``, a symlink out of it): that is refused (exit 2) before anything is
    read. ``src`` (the recording) only serves the hint when the log is beside it instead."""
    if given:
        return Path(given)
    if mapping.log is None:
        return None
    name = mapping.log["file"]
    path = Path(mapping.file).parent / name
    folder = Path(os.path.abspath(Path(mapping.file).parent))  # as errors name it
    place = mapping.doc.place(("log", "file"))
    real_folder, real = Path(os.path.realpath(folder)), Path(os.path.realpath(path))  # symlinks followed
    if real_folder not in real.parents:
        raise InputError(
            place,
            "log.file",
            repr(name),
            f"a file in the mapping's folder {folder} or below it (a relative path), or --log FILE for a log elsewhere",
            "outside the mapping's folder",
        )
    if not path.exists():
        beside = Path(src).parent / name if src is not None else None
        hint = (
            f"; {beside} is beside the recording: give --log {beside}" if beside is not None and beside.exists() else ""
        )
        raise InputError(
            place,
            "log.file",
            f"{name!r}: no {path}",
            f"a file in the mapping's folder {folder} (log.file is relative to the mapping), or --log FILE{hint}",
            "no such log file",
        )
    return path


def _value_spec(doc, name: str, spec: dict | None, key: str, path: tuple) -> ValueSpec | None:
    """One checked column source (None for an optional column the mapping leaves out)."""
    place = doc.place(path)
    if spec is None or not any(spec.get(k) is not None for k in ("column", "log", "constant")):
        if name in REQUIRED_VALUES:
            raise InputError(
                place, key, "nothing", "one of column, log or constant, and its unit", f"the recording CSV needs {name}"
            )
        return None
    given = [k for k in ("column", "log", "constant") if spec[k] is not None]
    if len(given) > 1:
        raise InputError(
            place, key, " and ".join(given), "exactly one of column, log or constant", "two sources for one column"
        )
    if spec["unit"] == COUNTS and name not in ("raw_rate", "raw_temp"):
        if spec["scale"] is None or spec.get("scale_unit") is None:
            raise InputError(
                place,
                key,
                "unit counts without " + ("scale" if spec["scale"] is None else "scale_unit"),
                "scale (the unit per count) and scale_unit (what scale × counts is)",
                "counts need a scale",
            )
    elif spec.get("scale_unit") is not None:
        raise InputError(
            doc.place(path + ("scale_unit",)),
            f"{key}.scale_unit",
            spec["scale_unit"],
            "scale_unit only with unit: counts",
            "not used with this unit",
        )
    if spec["scale"] == 0:
        raise InputError(
            doc.place(path + ("scale",)),
            f"{key}.scale",
            0,
            "a non-zero number from -1e9 to 1e9 (the unit per count)",
            "a zero scale makes every value zero",
        )
    valid = spec.get("valid")
    if valid and valid["min"] is not None and valid["max"] is not None and not valid["min"] < valid["max"]:
        raise InputError(
            doc.place(path + ("valid",)),
            f"{key}.valid",
            f"min {valid['min']:g}, max {valid['max']:g}",
            "min below max",
            "an inverted or empty valid range drops every row",
        )
    return ValueSpec(
        key,
        place,
        spec["column"],
        spec["log"],
        spec["constant"],
        spec["unit"],
        1.0 if spec["scale"] is None else spec["scale"],
        spec["zero"],
        spec.get("scale_unit"),
        spec.get("mv_per_dps", 1.0),
        (valid["min"], valid["max"]) if valid and (valid["min"] is not None or valid["max"] is not None) else None,
    )


# ---------------------------------------------------------------------------------------------
# conversion
# ---------------------------------------------------------------------------------------------


def to_celsius(x: np.ndarray, unit: str) -> np.ndarray:
    if unit in ("°F", "degF"):
        return (x - 32.0) / 1.8
    if unit == "K":
        return x - 273.15
    return x


def convert(spec: ValueSpec, x: np.ndarray) -> np.ndarray:
    """A source column in the recording's unit for that column (°/s, mV, °C, counts)."""
    y = (x - spec.zero) * spec.scale
    unit = spec.scale_unit if spec.unit == COUNTS and spec.scale_unit else spec.unit
    if spec.key == "columns.gyro" or spec.key.startswith("columns.gyro["):
        if unit in RATE_UNITS:
            return y * RATE_UNITS[unit] * spec.mv_per_dps
        if unit in VOLT_UNITS:
            return y * VOLT_UNITS[unit]
        return y
    if spec.key == "columns.rate":
        return y * RATE_UNITS[unit]
    if unit in TEMP_UNITS:
        return to_celsius(y, unit)
    return y


@dataclass
class ImportResult:
    """The recording's columns and what the import did (rows dropped, the pairing chosen)."""

    columns: dict[str, np.ndarray]
    lines: np.ndarray  # the source line of each row
    notes: list[str]
    pairing: str | None = None


def import_recording(src: str | Path, mapping: Mapping, log_path: str | Path | None = None) -> ImportResult:
    """Read ``src`` (and its log) through ``mapping``; raise InputError on anything that does not fit."""
    src = Path(src)
    table = read_table(src, mapping.delimiter, mapping.header_line)
    notes: list[str] = []
    tplace = mapping.doc.place(("time",))
    t = parse_times(table, mapping.time, tplace, "time.column")
    lines = np.asarray(table.lines)
    back = np.flatnonzero(np.diff(t) <= 0)
    if len(back):
        i = int(back[0]) + 1
        raise InputError(
            Place(table.file, table.lines[i]),
            mapping.time["column"],
            f"{t[i]:g} s after {t[i - 1]:g} s",
            "time increasing strictly from row to row",
            "time going backwards",
        )
    raw: dict[str, np.ndarray] = {}
    for name, spec in mapping.values.items():
        if spec.column is not None:
            raw[name] = table.numbers(spec.column, spec.place, spec.key)
    gyro_out, keeps = [], []
    for spec in mapping.gyros:
        x = (
            raw["gyro"]
            if spec is mapping.values["gyro"]
            else (table.numbers(spec.column, spec.place, spec.key) if spec.column is not None else None)
        )
        keep = np.ones(len(t), bool)
        if x is not None and spec.valid is not None:
            lo, hi = spec.valid
            bad = ((x < lo) if lo is not None else False) | ((x > hi) if hi is not None else False)
            if np.any(bad):
                shown = ", ".join(str(table.lines[i]) for i in np.flatnonzero(bad)[:5])
                notes.append(
                    f"dropped {int(np.sum(bad))} row(s) of {src.name} with {spec.column} outside "
                    f"{spec.key}.valid [{lo}, {hi}] (line {shown})"
                )
                keep = ~bad
                if not keep.any():
                    raise InputError(
                        spec.place,
                        f"{spec.key}.valid",
                        f"[{lo}, {hi}], outside which every one of the {len(t)} rows of {src.name} lies",
                        f"a range that keeps rows of {spec.column}",
                        "the valid range drops every row",
                    )
        gyro_out.append((spec, x))
        keeps.append(keep)
    log_rows = None
    pairing_text = None
    if mapping.log is not None:
        log_rows, pairing_text = _join(src, table, t, raw, mapping, log_path)

    def source(spec: ValueSpec, x: np.ndarray | None) -> np.ndarray:
        if spec.constant is not None:
            return convert(spec, np.full(len(t), spec.constant))
        return convert(spec, x if spec.column is not None else log_rows[spec.log])

    out = {name: source(spec, raw.get(name)) for name, spec in mapping.values.items() if name != "gyro"}
    rec_t = t - t[0]
    common = {
        "time_s": rec_t,
        "chamber_setpoint_c": out["chamber_setpoint"],
        "chamber_temp_c": out["chamber_temp"],
        "rate_cmd_dps": out["rate"],
        "gyro_temp_c": out["gyro_temp"],
    }
    if mapping.settle_s is not None:
        common["in_dwell"] = _in_dwell(rec_t, out["rate"], out["chamber_setpoint"], mapping.settle_s)
    for name in ("raw_rate", "raw_temp"):
        if name in out:
            common[name] = out[name]
    parts, part_lines = [], []
    for channel, ((spec, x), keep) in enumerate(zip(gyro_out, keeps, strict=True), start=1):
        cols = {**common, "gyro_mv": source(spec, x)}
        if len(mapping.gyros) > 1:
            cols["dut"] = np.full(len(t), float(channel))
        cols = {k: v[keep] for k, v in cols.items()}
        _check_ranges(mapping, cols, lines[keep], table.file, spec)
        parts.append(cols)
        part_lines.append(lines[keep])
    names = ["time_s", "chamber_setpoint_c", "chamber_temp_c", "rate_cmd_dps", "gyro_mv", "gyro_temp_c"] + [
        c for c in ("dut", "in_dwell", "raw_rate", "raw_temp") if c in parts[0]
    ]  # the recording CSV's order
    cols = {k: np.concatenate([p[k] for p in parts]) for k in names}
    return ImportResult(cols, np.concatenate(part_lines), notes, pairing_text)


def _in_dwell(t: np.ndarray, rate: np.ndarray, sp: np.ndarray, settle_s: float) -> np.ndarray:
    """1 from ``settle_s`` after each change of rate or setpoint on, 0 before."""
    change = np.concatenate([[True], (np.diff(rate) != 0) | (np.diff(sp) != 0)])
    start = t[np.maximum.accumulate(np.where(change, np.arange(len(t)), 0))]
    return (t - start >= settle_s).astype(float)


COLUMN_KEYS = {
    "chamber_setpoint_c": "chamber_setpoint",
    "chamber_temp_c": "chamber_temp",
    "rate_cmd_dps": "rate",
    "gyro_mv": "gyro",
    "gyro_temp_c": "gyro_temp",
    "raw_rate": "raw_rate",
    "raw_temp": "raw_temp",
}


def _check_ranges(
    mapping: Mapping, cols: dict[str, np.ndarray], lines: np.ndarray, src: str, gyro: ValueSpec | None = None
) -> None:
    """What the recording CSV reader would refuse is refused here, naming the source line and the mapping key."""
    for name, v in cols.items():
        if name not in RANGES:
            continue
        lo, hi, unit = RANGES[name]
        bad = np.flatnonzero(~np.isfinite(v) | (v < lo) | (v > hi))
        if name in ("raw_rate", "raw_temp"):
            bad = np.union1d(bad, np.flatnonzero(v != np.round(v)))
        if len(bad):
            i = int(bad[0])
            key = COLUMN_KEYS.get(name)
            spec = gyro if name == "gyro_mv" and gyro is not None else mapping.values.get(key) if key else None
            where = f"mapping {spec.key} (line {spec.place.line} of {mapping.file})" if spec else "time"
            raise InputError(
                Place(src, int(lines[i])),
                name,
                f"{v[i]:g} {unit} after {where}",
                f"{name} in [{lo:g}, {hi:g}] {unit}"
                + (" (whole counts)" if name.startswith("raw_") else "")
                + "; check the mapping's unit, scale and zero",
                "value out of the recording CSV's range",
            )


# ---------------------------------------------------------------------------------------------
# the second log, joined by time
# ---------------------------------------------------------------------------------------------


def _join(src: Path, table: Table, t: np.ndarray, raw: dict, mapping: Mapping, log_path) -> tuple[dict, str]:
    """Each recording row's log values (held from the paired log row), and a sentence saying which pairing."""
    log = mapping.log
    path = resolve_log(mapping, log_path, src)
    lt = read_table(path, log["delimiter"], log["header_line"])
    p = mapping.pairing
    needed = sorted(
        {v.log for v in mapping.values.values() if v.log is not None} | ({p.evidence[1]} if p.evidence else set())
    )
    lplace = mapping.doc.place(("log",))
    cols = {name: lt.numbers(name, lplace, "log column", allow_empty=True) for name in needed}
    full = np.all([np.isfinite(c) for c in cols.values()], axis=0)
    if not full.any():
        raise InputError(Place(lt.file), None, "no row with every needed column filled", ", ".join(needed))
    # rows with a blank needed cell (the log went on after the test) take no part in the join
    lrows = np.flatnonzero(full)
    ltimes = parse_times(
        Table(lt.file, lt.header, [lt.rows[i] for i in lrows], [lt.lines[i] for i in lrows]),
        log["time"],
        mapping.doc.place(("log", "time")),
        "log.time.column",
    )
    lcols = {k: v[lrows] for k, v in cols.items()}
    llines = [lt.lines[i] for i in lrows]
    skipped = len(lt.rows) - len(lrows)
    evidence = None
    if p.evidence:
        evidence = table.numbers(p.evidence[0], p.place, "log.pairing.evidence.column")
    if p.by == "bursts":
        gap = p.gap_s if p.gap_s is not None else 10.0 * float(np.median(np.diff(t))) if len(t) > 1 else 1.0
        burst = np.concatenate([[0], np.cumsum(np.diff(t) > gap)])
        n_bursts = int(burst[-1]) + 1
        if n_bursts > len(lrows):
            raise InputError(
                p.place,
                "log.pairing",
                f"{n_bursts} bursts in {src.name} (gaps over {gap:g} s) but {len(lrows)} filled rows in {path.name}",
                "a log row for every burst (check gap_s)",
                "the log does not cover the recording",
            )
        candidates = range(len(lrows) - n_bursts + 1)

        def rows_for(j: int) -> np.ndarray:
            return j + burst

        if p.first_row == "auto":
            chosen, text = _best(candidates, rows_for, evidence, lcols[p.evidence[1]], burst, p)
        else:
            chosen = int(p.first_row) - 1
            if chosen not in candidates:
                raise InputError(
                    p.place,
                    "log.pairing.first_row",
                    p.first_row,
                    f"1 … {len(lrows) - n_bursts + 1} (the log's filled rows that leave one for each of "
                    f"the {n_bursts} bursts)",
                    "the log does not cover the recording from that row",
                )
            text = "first_row given in the mapping"
        idx = rows_for(chosen)
        sentence = (
            f"pairing: burst i of {src.name} ({n_bursts} bursts, gaps over {gap:g} s) ↔ filled row "
            f"{chosen + 1}+i of {path.name} (first burst ↔ line {llines[chosen]}, last ↔ line "
            f"{llines[int(idx[-1])]}); {text}"
        )
    else:
        tol = (
            p.tolerance_s
            if p.tolerance_s is not None
            else 0.5 * float(np.median(np.diff(ltimes)))
            if len(ltimes) > 1
            else 1.0
        )
        rel = t - t[0]

        def rows_for_offset(offset: float) -> np.ndarray | None:
            target = rel + offset + ltimes[0]
            k = (
                np.clip(np.searchsorted(ltimes, target), 1, len(ltimes) - 1)
                if len(ltimes) > 1
                else np.zeros(len(t), int)
            )
            if len(ltimes) > 1:
                k = np.where(np.abs(ltimes[k - 1] - target) <= np.abs(ltimes[k] - target), k - 1, k)
            return k if np.all(np.abs(ltimes[k] - target) <= tol) else None

        if p.offset_s == "auto":
            offsets = list(ltimes - ltimes[0])
            j, text = _best(
                range(len(offsets)), lambda j: rows_for_offset(offsets[j]), evidence, lcols[p.evidence[1]], None, p
            )
            offset = offsets[j]
        else:
            offset, text = float(p.offset_s), "offset_s given in the mapping"
        idx = rows_for_offset(offset)
        if idx is None:
            raise InputError(
                p.place,
                "log.pairing.offset_s",
                offset,
                f"an offset at which every row of {src.name} has a log row within {tol:g} s (tolerance_s)",
                "the log does not cover the recording",
            )
        sentence = (
            f"pairing: each row of {src.name} ↔ the row of {path.name} nearest in time, the recording's first "
            f"row at {offset:g} s after the log's first filled row (line {llines[0]}), within {tol:g} s; {text}"
        )
    if skipped:
        sentence += f"; {skipped} log row(s) with a blank needed cell left out"
    return {k: v[idx] for k, v in lcols.items()}, sentence


def _best(candidates, rows_for, evidence: np.ndarray, log_values: np.ndarray, burst, p: Pairing) -> tuple[int, str]:
    """The candidate pairing under which the evidence columns are most nearly linear (largest |r|)."""
    scores = []
    for j in candidates:
        idx = rows_for(j)
        if idx is None:
            continue
        if burst is not None:  # one point per burst: its mean against its log row
            n = int(burst[-1]) + 1
            y = np.bincount(burst, weights=evidence, minlength=n) / np.bincount(burst, minlength=n)
            x = log_values[j + np.arange(n)]
        else:
            x, y = log_values[idx], evidence
        if np.ptp(x) == 0 or np.ptp(y) == 0:
            continue
        scores.append((abs(float(np.corrcoef(x, y)[0, 1])), j))
    if not scores:
        raise InputError(
            p.place,
            "log.pairing",
            "no pairing that covers the recording with varying evidence",
            "a log that covers the recording, and evidence columns that vary",
            "no pairing found",
        )
    scores.sort(reverse=True)
    best_r, best = scores[0]
    text = f"chosen as the best linear fit of {p.evidence[0]} against {p.evidence[1]}: |r| = {best_r:.5f}"
    if len(scores) > 1:
        r2, j2 = scores[1]
        text += f" (next best: filled row {j2 + 1}, |r| = {r2:.5f})"
    return best, text
