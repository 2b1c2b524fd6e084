"""The second log of an import: where it lies (inside the mapping's folder, or ``--log FILE``) and how its
rows pair with the recording's: by bursts or by time, as the mapping gives, or chosen where the mapping's
evidence columns are most nearly linear. A log that does not cover the recording is an InputError naming
the mapping's key.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from bench.core.errors import InputError, Place
from bench.data.importmapping import Mapping, Pairing
from bench.data.sourcetable import Table, parse_times, read_table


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


def join_log(src: Path, table: Table, t: np.ndarray, mapping: Mapping, log_path) -> tuple[dict, str]:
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
