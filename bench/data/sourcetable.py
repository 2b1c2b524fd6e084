"""A source table: another set-up's delimited text file (a recording, or the log joined to it) as named
string columns with the file line of each row, and its cells read as numbers or times. A cell that is not
what the mapping says is an InputError naming its file, line and column.

The csv module reads (it copes with byte-order marks, CRLF and trailing empty columns); numpy holds the columns.
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from bench.core.errors import InputError, Place
from bench.core.inputs import PLAIN_DECIMAL_ALLOWED, plain_float
from bench.core.schema import did_you_mean
from bench.data.recording import open_text

TIME_FORMATS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "clock": None, "iso": None}
MAX_SOURCE_BYTES = 500_000_000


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
