"""An import mapping (docs/import.md): what another set-up's columns are, read and checked before any
source file is.

A mapping names, for each column of the recording CSV (docs/recording-csv.md), where its values
come from (a column of the recording, a column of an optional second log joined by time, or a
constant) and in which unit (rad/s, °/s, mV, V, counts with a scale, °C, °F, K). It says how time
is written (seconds, milliseconds, time of day, ISO 8601) and, for a second log, how its rows pair
with the recording's. A mapping that contradicts itself (two sources for one column, counts without a
scale, an automatic pairing without evidence) is an InputError naming its line and key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from bench.core.errors import InputError, Place
from bench.core.schema import F, ListOf, OneOf, Schema, load_validated
from bench.data.sourcetable import TIME_FORMATS

# units, each to the recording's: rates to °/s, voltages to mV, temperatures to °C
RATE_UNITS = {"rad/s": 180.0 / math.pi, "°/s": 1.0, "deg/s": 1.0}
VOLT_UNITS = {"mV": 1.0, "V": 1000.0}
TEMP_UNITS = ("°C", "degC", "°F", "degF", "K")
COUNTS = "counts"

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
