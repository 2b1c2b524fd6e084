"""A summary table as the input (the paper's Table 1 and Table 2 kind): scale factors by temperature
and/or rate, fitted without bias terms."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from bench.analysis import models as M
from bench.analysis.lsq import FitError
from bench.analysis.result import AnalysisResult, check_fits
from bench.analysis.sufficiency import RATE_RESOLUTION_DPS, TEMPERATURE_RESOLUTION_C, distinct_count
from bench.core.errors import InputError, Place
from bench.core.inputs import PLAIN_DECIMAL_ALLOWED, plain_float
from bench.core.schema import did_you_mean
from bench.data.recording import open_text

SUMMARY_KINDS = {
    ("temperature_c", "direction", "scale_factor"): "k_of_t",
    ("rate_dps", "scale_factor"): "k_of_omega",
    ("temperature_c", "rate_dps", "scale_factor"): "k_of_omega_t",
}

SUMMARY_RANGES = {
    "temperature_c": (-100.0, 300.0, "°C"),
    "rate_dps": (-10000.0, 10000.0, "°/s"),
    "scale_factor": (-1e6, 1e6, "mV/(°/s)"),
}


SUMMARY_COLUMNS = {c for kind in SUMMARY_KINDS for c in kind}


def refuse_near_summary(path: Path, header: list[str]) -> None:
    """A header that is meant as a summary table (its columns, no ``time_s``) but matches none is refused
    listing the summary tables' headers, not the recording CSV's columns."""
    if "time_s" in header or not SUMMARY_COLUMNS & set(header):
        return

    kinds = " | ".join(",".join(k) for k in SUMMARY_KINDS)
    shown = ",".join(header)
    hint = did_you_mean(shown, [",".join(k) for k in SUMMARY_KINDS])
    raise InputError(
        Place(str(path), 1),
        None,
        shown,
        f"a summary table's header, exactly one of: {kinds}",
        "not a summary table header" + hint,
    )


def analyse_summary(path: Path, kind: str, prov: dict) -> AnalysisResult:
    """Fit a summary table of ``kind`` (scale factors by temperature and/or rate, the paper's Tables 1 and 2)."""
    text = open_text(
        path, what="summary table"
    )  # bounded; truncated gzip, non-UTF-8 bytes refused with line and column
    reader = csv.reader(io.StringIO(text))
    header = [h.strip() for h in next(reader)]
    rows = []
    for lineno, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise InputError(
                Place(str(path), lineno), None, f"{len(row)} fields", f"{len(header)} fields: {','.join(header)}"
            )
        vals = {}
        for j, (name, cell) in enumerate(zip(header, row, strict=True)):
            cell = cell.strip()
            if name == "direction":
                if cell not in ("forward", "opposite"):
                    raise InputError(Place(str(path), lineno, j + 1), name, repr(cell), "forward | opposite")
                vals[name] = cell
                continue
            try:
                v = plain_float(cell)
            except ValueError:
                raise InputError(
                    Place(str(path), lineno, j + 1),
                    name,
                    repr(cell),
                    PLAIN_DECIMAL_ALLOWED,
                    "not a plain decimal number",
                ) from None
            lo, hi, unit = SUMMARY_RANGES[name]
            if not math.isfinite(v) or not lo <= v <= hi:
                raise InputError(
                    Place(str(path), lineno, j + 1), name, cell, f"a finite number in [{lo:g}, {hi:g}] {unit}"
                )
            vals[name] = v
        rows.append(vals)
    if len(rows) < 3:
        raise InputError(Place(str(path)), None, f"{len(rows)} data rows", "at least 3 rows for a quadratic fit")
    result = AnalysisResult(str(path), "summary", prov)
    result.summary_table = {"kind": kind, "rows": rows}

    def distinct(column: str, values, need: int, what: str) -> None:
        res, unit = (TEMPERATURE_RESOLUTION_C, "°C") if column == "temperature_c" else (RATE_RESOLUTION_DPS, "°/s")
        n = distinct_count(values, res)
        if n < need:
            raise InputError(
                Place(str(path)),
                column,
                f"{n} distinct value(s) of {column} (at least {res:g} {unit} apart)",
                f"at least {need} values of {column} at least {res:g} {unit} apart {what}",
                "the fit is not determined by the table",
            )

    try:
        if kind == "k_of_t":
            for direction in ("forward", "opposite"):
                pts = [
                    M.SFPoint(r["temperature_c"], r["scale_factor"], 0.0, direction)
                    for r in rows
                    if r["direction"] == direction
                ]
                if len(pts) >= 3:
                    distinct(
                        "temperature_c", [p.temp for p in pts], 3, f"in the {direction} rows (quadratic k(T), eq. 12)"
                    )
                result.sf_points += pts
                r = M.fit_k_of_t(pts, direction)
                if r is not None:
                    result.k_of_t[direction] = r
            if not result.k_of_t:
                raise InputError(
                    Place(str(path)),
                    "direction",
                    "fewer than 3 rows in each direction",
                    "at least 3 rows of one direction (forward or opposite)",
                    "the fit is not determined by the table",
                )
        elif kind == "k_of_omega":
            rate = np.array([r["rate_dps"] for r in rows])
            k = np.array([r["scale_factor"] for r in rows])
            distinct("rate_dps", rate, 3, "(quadratic k(Ω), eq. 11)")
            result.k_of_omega = M.fit_k_of_omega(rate, k, None)
            result.k_points = (rate, np.zeros_like(rate), k, np.zeros_like(rate))
        else:
            rate = np.array([r["rate_dps"] for r in rows])
            temp = np.array([r["temperature_c"] for r in rows])
            k = np.array([r["scale_factor"] for r in rows])
            if len(rows) < 10:
                raise InputError(
                    Place(str(path)), None, f"{len(rows)} rows", "at least 10 rows for the 9-coefficient d matrix"
                )
            distinct("temperature_c", temp, 3, "(the d matrix is quadratic in T, eq. 13)")
            distinct("rate_dps", rate, 3, "(the d matrix is quadratic in Ω, eq. 13)")
            res = M.fit_k_of_omega_t(rate, temp, k, None)
            res.names = list(M.D_NAMES)
            result.combined = res
            result.warnings.append("combined fit on scale factors (no bias terms): a summary table has no voltages")
    except FitError as exc:
        raise InputError(
            Place(str(path)),
            None,
            str(exc),
            "rows that determine every coefficient of the model",
            "the fit is not determined by the table",
        ) from None
    check_fits(result)
    return result
