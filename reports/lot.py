"""The lot summary of a multi-DUT run: every DUT's coefficients and verdict in one table, the
distribution of each coefficient across the lot, and the DUTs that lie outside it.

Outliers (docs/report.md, "A lot of DUTs"): for each coefficient, Rosner's generalized extreme
studentized deviate test (generalized ESD; NIST/SEMATECH e-Handbook §1.3.5.17) for up to ⌊n/4⌋
outliers among the n DUTs. Its significance is ``LOT_ALPHA`` (5 %) shared among the coefficients
(Bonferroni), so a lot of normal DUTs has about a 5 % chance of any false flag (simulated: 4–8 %
for 5–16 DUTs). Small lots have little power: of 5 DUTs only a gross outlier stands out. A median/MAD
z-score was tried first and rejected: with 5–16 DUTs the MAD is too uncertain, and across twelve
coefficients it flagged a DUT in most normal lots. The test needs at least ``MIN_LOT`` DUTs; a
smaller lot is summarised but nothing is flagged. An outlier is flagged for review: its verdict
stays what its own acceptance limits say.
"""

from __future__ import annotations

import html
import json
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np

from bench import __version__
from bench.analysis.pipeline import finite_or_none
from bench.config.spec import Limit, Outcome, beyond_limit, yield_of
from bench.core.markdown import md_cell, md_text
from bench.core.numbers import fmt, pm
from bench.data.outputs import atomic_write_bytes, atomic_write_text
from reports.lotfigures import column_names, grid_png, panel_svg, panels_of, unit_of, values_of

LOT_ALPHA = 0.05  # chance that a lot of normal DUTs shows any outlier, shared among the coefficients
MIN_LOT = 5
OPEN_FAILURES = 16  # the per-DUT failure table is shown open up to this many rows, folded beyond
LOT_FILES = ("lot.html", "lot.md", "lot.json", "figures/lot_coefficients.png", "figures/lot_measurements.png")


@dataclass
class DutSummary:
    """What the lot summary needs of one DUT's fit (small, so a worker process can hand it back)."""

    channel: int
    serial: str | None
    label: str
    report: str  # the DUT's report, relative to the lot summary
    verdict: str  # its acceptance verdict (bench.config.spec.Outcome value)
    model: str  # which fit the coefficients come from
    coefficients: dict[str, dict] = field(default_factory=dict)  # name → {value, std_error, unit}
    measurements: dict[str, dict] = field(default_factory=dict)  # name → {value, units, outcome}
    warnings: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return {
            "channel": self.channel,
            "serial": self.serial,
            "label": self.label,
            "report": self.report,
            "verdict": self.verdict,
            "model": self.model,
            "coefficients": self.coefficients,
            "measurements": self.measurements,
            "warnings": self.warnings,
        }


def dut_summary(result, label: str, report: str) -> DutSummary:
    """The lot-summary row of one DUT's ``AnalysisResult``: the combined k(Ω,T) coefficients when the
    data determine them, else k(Ω)'s; the acceptance measurements and the verdict."""
    fit, model = (
        (result.combined, "combined k(Ω,T), eq. 13/17")
        if result.combined is not None
        else (result.k_of_omega, "k(Ω), eq. 11")
    )
    coefs = {}
    if fit is not None:
        for c in fit.to_json()["coefficients"]:
            coefs[c["name"]] = {"value": c["value"], "std_error": c["std_error"], "unit": c["unit"]}
    meas = {}
    for m in result.measurements:
        j = m.to_json()
        meas[j["name"]] = {
            "value": j["value"],
            "uncertainty": j["uncertainty"],
            "units": j["units"],
            "outcome": j["outcome"],
            "limits": j["limits"],
            "at": j["at"],
            "note": j["note"],
        }
    return DutSummary(
        result.dut, result.dut_serial, label, report, result.verdict.value, model, coefs, meas, list(result.warnings)
    )


def esd_outliers(values: np.ndarray, alpha: float, max_outliers: int | None = None) -> dict[int, tuple[float, float]]:
    """Generalized ESD (Rosner 1983) of ``values``: index → (its studentized deviate R, the critical value λ)
    of each outlier found at significance ``alpha``, testing up to ``max_outliers`` (default ⌊n/4⌋)."""
    from scipy import stats  # lazy: start-up time (scipy.stats only for the outlier test)

    x = np.asarray(values, dtype=float)
    work = [i for i in range(len(x)) if np.isfinite(x[i])]
    n = len(work)
    r = max(1, n // 4) if max_outliers is None else max_outliers
    tested: list[tuple[int, float, float]] = []
    for i in range(1, r + 1):
        if n - i - 1 < 1:
            break
        v = x[work]
        mean, sd = float(np.mean(v)), float(np.std(v, ddof=1))
        if sd == 0:
            break
        j = int(np.argmax(np.abs(v - mean)))
        dev = abs(v[j] - mean) / sd
        t = stats.t.ppf(1 - alpha / (2 * (n - i + 1)), n - i - 1)
        lam = (n - i) * t / np.sqrt((n - i - 1 + t * t) * (n - i + 1))
        tested.append((work[j], float(dev), float(lam)))
        del work[j]
    found = max((k + 1 for k, (_i, dev, lam) in enumerate(tested) if dev > lam), default=0)
    return {i: (dev, lam) for i, dev, lam in tested[:found]}


def outliers(duts: list[DutSummary]) -> dict[str, dict[str, dict[str, float]]]:
    """label → {coefficient: {R, critical}} of every coefficient on which the DUT is an outlier of the lot."""
    flagged: dict[str, dict[str, dict[str, float]]] = {d.label: {} for d in duts}
    if len(duts) < MIN_LOT:
        return flagged
    names = column_names(duts, "coefficients")
    for name in names:
        for i, (dev, lam) in esd_outliers(values_of(duts, "coefficients", name), LOT_ALPHA / len(names)).items():
            flagged[duts[i].label][name] = {"R": dev, "critical": lam}
    return flagged


def lot_json(duts: list[DutSummary], source: str) -> dict:
    """The lot summary as JSON.

    Per DUT its coefficients, verdict and outlier flags; per coefficient the lot's statistics.
    """
    flags = outliers(duts)
    stats = {}
    for name in column_names(duts, "coefficients"):
        x = values_of(duts, "coefficients", name)
        x = x[np.isfinite(x)]
        unit = next((d.coefficients[name]["unit"] for d in duts if name in d.coefficients), "")
        if len(x):
            med = float(np.median(x))
            stats[name] = {
                "unit": unit,
                "n": len(x),
                "median": med,
                "mad": float(np.median(np.abs(x - med))),
                "mean": float(np.mean(x)),
                "std": float(np.std(x, ddof=1)) if len(x) > 1 else None,
                "min": float(np.min(x)),
                "max": float(np.max(x)),
            }
    verdicts = [d.verdict for d in duts]
    return {
        "generator": f"gyrobench {__version__}",
        "source": source,
        "duts": len(duts),
        "verdicts": {v: verdicts.count(v) for v in sorted(set(verdicts))},
        "yield": dict(zip(("passed", "judged"), yield_of(verdicts), strict=True)),
        "failures": failures(duts),
        "outlier_rule": {
            "test": "generalized ESD (Rosner) per coefficient, up to n/4 outliers",
            "alpha_per_lot": LOT_ALPHA,
            "min_lot": MIN_LOT,
            "applied": len(duts) >= MIN_LOT,
        },
        "coefficient_statistics": stats,
        "dut_list": [
            dict(d.to_json(), outlier=bool(flags[d.label]), outlier_coefficients=flags[d.label]) for d in duts
        ],
    }


def failures(duts: list[DutSummary]) -> list[dict]:
    """Every measurement that failed its limit or could not be measured, per DUT, in measurement then channel
    order: the value, the limit and how far beyond it (``beyond``, in the measurement's units)."""
    out = []
    names = column_names(duts, "measurements")
    for name in names:
        for d in duts:
            m = d.measurements.get(name)
            if m is None or m["outcome"] not in (Outcome.FAIL.value, Outcome.NOT_MEASURED.value):
                continue
            lim = m.get("limits") or {}
            limit = Limit(lim.get("min"), lim.get("max"))
            over = beyond_limit(m["value"], limit) if m["value"] is not None else None
            high = over is not None and limit.high is not None and m["value"] > limit.high
            bound = limit.high if high else limit.low
            out.append(
                {
                    "measurement": name,
                    "dut": d.label,
                    "channel": d.channel,
                    "report": d.report,
                    "outcome": m["outcome"],
                    "value": m["value"],
                    "uncertainty": m.get("uncertainty"),
                    "units": m["units"],
                    "limit": limit.text(),
                    "beyond": over,
                    "beyond_fraction": over / abs(bound) if over is not None and bound else None,
                    "at": m.get("at"),
                    "note": m.get("note"),
                }
            )
    return out


def _coef_cell(c: dict | None) -> str:
    if c is None or c.get("value") is None:
        return "–"
    se = c.get("std_error")
    return pm(c["value"], se) if se is not None and np.isfinite(se) and se > 0 else fmt(c["value"])


def _table_rows(duts: list[DutSummary], names: list[str], flags) -> list[list[str]]:
    rows = []
    for d in duts:
        mark = (
            "OUTLIER (" + ", ".join(f"{k} R={v['R']:.1f}" for k, v in flags[d.label].items()) + ")"
            if flags[d.label]
            else ""
        )
        failed = [
            n for n, m in d.measurements.items() if m["outcome"] in (Outcome.FAIL.value, Outcome.NOT_MEASURED.value)
        ]
        rows.append(
            [str(d.channel), d.serial or "–", d.verdict, ", ".join(failed), mark]
            + [_coef_cell(d.coefficients.get(n)) for n in names]
        )
    return rows


def _failure_cells(f: dict) -> list[str]:
    """measurement, DUT, value, limit, beyond the limit by: one failure's row of the verdict summary."""
    units = f["units"]
    if f["value"] is None:
        value, by = "not measured", f["note"] or ""
    else:
        u = f["uncertainty"]
        value = f"{pm(f['value'], u) if u else fmt(f['value'])} {units}" + (f" {f['at']}" if f["at"] else "")
        by = f"{fmt(f['beyond'])} {units}" + (
            f" ({fmt(100 * f['beyond_fraction'], 3)} % over)" if f["beyond_fraction"] is not None else ""
        )
    return [f["measurement"], f["dut"], value, f"{f['limit']} {units}", by]


def _measurement_rows(failures: list[dict], n_duts: int) -> list[list[str]]:
    """One row per failed measurement: its limit, how many DUTs fail it, and the worst of them."""
    rows = []
    for name in dict.fromkeys(f["measurement"] for f in failures):
        mine = [f for f in failures if f["measurement"] == name]
        measured = [f for f in mine if f["beyond"] is not None]
        worst = max(measured, key=lambda f: f["beyond"], default=None)
        unmeasured = len(mine) - len(measured)
        count = f"{len(measured)} of {n_duts} fail" + (f", {unmeasured} not measured" if unmeasured else "")
        rows.append(
            [name, f"{mine[0]['limit']} {mine[0]['units']}", count]
            + (_failure_cells(worst)[1:3] + _failure_cells(worst)[4:] if worst else ["–", "–", "–"])
        )
    return rows


def verdict_text(data: dict) -> str:
    """The lot's verdict in one sentence: the yield and the count of each verdict."""
    passed, judged = data["yield"]["passed"], data["yield"]["judged"]
    counts = ", ".join(f"{n} {v}" for v, n in data["verdicts"].items())
    if not judged:
        return f"No yield: no DUT was judged (no spec limits: give one with --spec or a spec: key). {counts}."
    return f"Yield {passed} of {judged} judged DUTs pass ({fmt(100 * passed / judged, 3)} %). Verdicts: {counts}."


def write_lot_report(duts: list[DutSummary], outdir: Path, source: str) -> list[Path]:
    """lot.html, lot.md, lot.json and the distribution figures in ``outdir``; returns the files written."""
    data = lot_json(duts, source)
    flags = outliers(duts)
    names = column_names(duts, "coefficients")
    panels = {
        "lot_coefficients": panels_of(duts, "coefficients", flags),
        "lot_measurements": panels_of(duts, "measurements", flags),
    }
    titles = {
        "lot_coefficients": "Coefficients across the lot (red ×: outlier; coefficients have no spec limits)",
        "lot_measurements": "Acceptance measurements across the lot (red dashes: spec limits)",
    }
    figs = {k: grid_png(p, titles[k]) for k, p in panels.items()}
    (outdir / "figures").mkdir(parents=True, exist_ok=True)
    written = []
    for name, png in figs.items():
        if png is not None:
            written.append(outdir / "figures" / f"{name}.png")
            atomic_write_bytes(written[-1], png)
    units = {n: unit_of(duts, "coefficients", n) for n in names}
    head = ["channel", "serial", "verdict", "failed", "outlier"] + [
        f"{n} ({units[n]})" if units[n] else n for n in names
    ]
    rows = _table_rows(duts, names, flags)
    fail_head = ["measurement", "DUT", "value", "limit", "beyond the limit by"]
    fail_rows = [_failure_cells(f) for f in data["failures"]]
    meas_head = ["measurement", "limit", "DUTs", "worst DUT", "its value", "beyond the limit by"]
    meas_rows = _measurement_rows(data["failures"], len(duts))
    by_measurement = {}
    for f in data["failures"]:
        by_measurement.setdefault(f["measurement"], []).append(f["dut"])
    per_measurement = "; ".join(f"{m}: {len(v)} DUT{'s' * (len(v) > 1)}" for m, v in by_measurement.items())
    verdict = verdict_text(data) + (f" Failures by measurement: {per_measurement}." if per_measurement else "")
    rule = (
        f"Outliers: generalized ESD test per coefficient (R: studentized deviation), "
        f"{LOT_ALPHA:.0%} chance of any false flag in a normal lot"
        + ("" if data["outlier_rule"]["applied"] else f" (not applied: fewer than {MIN_LOT} DUTs)")
        + "."
    )
    model = duts[0].model if duts and all(d.model == duts[0].model for d in duts) else "per DUT (see its report)"
    md = [f"# Lot summary: {len(duts)} DUTs", "", md_text(verdict), ""]
    if fail_rows:
        md += ["| " + " | ".join(map(md_cell, meas_head)) + " |", "|" + "---|" * len(meas_head)]
        md += ["| " + " | ".join(map(md_cell, r)) + " |" for r in meas_rows] + [""]
        md += ["| " + " | ".join(map(md_cell, fail_head)) + " |", "|" + "---|" * len(fail_head)]
        md += ["| " + " | ".join(map(md_cell, r)) + " |" for r in fail_rows]
        md += [""]
    md += [
        f"Source: `{source}`. Coefficients: {md_text(model)}, value ± standard error.",
        "",
        rule,
        "",
        "| " + " | ".join(map(md_cell, head)) + " |",
        "|" + "---|" * len(head),
    ]
    md += ["| " + " | ".join(map(md_cell, r)) + " |" for r in rows]
    md += ["", "Each DUT's report: " + ", ".join(f"[{md_text(d.label)}]({d.report})" for d in duts), ""]
    md += [f"![{n}](figures/{n}.png)" for n in figs if figs[n] is not None]
    esc = html.escape
    link = {d.label: d.report for d in duts}

    def _row(cells: list[str]) -> str:
        return "<tr>" + "".join(f"<td>{esc(c)}</td>" for c in cells) + "</tr>"

    def table(header: list[str], body: str, cls: str) -> str:
        return (
            f"<div class='scroll'><table class='{cls}'><tr>"
            + "".join(f"<th>{esc(h)}</th>" for h in header)
            + "</tr>"
            + body
            + "</table></div>"
        )

    fails = "".join(
        "<tr>"
        + "".join(
            f'<td><a href="{esc(link[f["dut"]])}">{esc(c)}</a></td>' if j == 1 else f"<td>{esc(c)}</td>"
            for j, c in enumerate(r)
        )
        + "</tr>"
        for f, r in zip(data["failures"], fail_rows, strict=True)
    )
    cells = "".join(
        "<tr"
        + (' class="outlier"' if flags[d.label] else "")
        + ">"
        + "".join(
            f"<td>{esc(c)}</td>" if j != 1 else f'<td><a href="{esc(d.report)}">{esc(c)}</a></td>'
            for j, c in enumerate(r)
        )
        + "</tr>"
        for d, r in zip(duts, rows, strict=True)
    )
    figures_html = "".join(
        f"<h2>{esc(titles[k])}</h2><div class='figs'>"
        + "".join(f"<img class='hist' src='{panel_svg(p)}' alt='{esc(p[0])}'>" for p in ps)
        + "</div>"
        for k, ps in panels.items()
        if ps
    )
    page = (
        "<!doctype html><html><head><meta charset='utf-8'>"
        "<meta name='viewport' content='width=device-width, initial-scale=1'><title>Lot summary</title><style>"
        "body{font-family:sans-serif;margin:1em;max-width:80em}table{border-collapse:collapse;font-size:12px}"
        "td,th{border:1px solid #ccc;padding:2px 6px;text-align:right;white-space:nowrap}tr.outlier{background:#fdd}"
        ".scroll{overflow-x:auto;max-width:100%}.verdict{font-size:110%}table.fail td{color:#900}"
        ".figs{display:grid;grid-template-columns:repeat(auto-fill,minmax(min(100%,320px),1fr));gap:.5em}"
        "img.hist{width:100%;height:auto;display:block}"
        "</style></head><body>"
        f"<h1>Lot summary: {len(duts)} DUTs</h1><h2>Verdict</h2><p class='verdict'>{esc(verdict)}</p>"
        + (
            table(meas_head, "".join(_row(r) for r in meas_rows), "bymeasurement")
            + f"<details{' open' if len(fail_rows) <= OPEN_FAILURES else ''}><summary>Each failure, per DUT "
            f"({len(fail_rows)})</summary>" + table(fail_head, fails, "fail") + "</details>"
            if fail_rows
            else ""
        )
        + f"<h2>Each DUT</h2><p>Source: <code>{esc(source)}</code>. Coefficients: {esc(model)}, value ± standard "
        f"error, rounded to the error's second significant figure.</p><p>{esc(rule)}</p>"
        + table(head, cells, "duts")
        + figures_html
        + "</body></html>"
    )
    for name, text in (
        ("lot.html", page),
        ("lot.md", "\n".join(md) + "\n"),
        ("lot.json", json.dumps(finite_or_none(data), indent=2, allow_nan=False, default=_json_default)),
    ):
        atomic_write_text(outdir / name, text)
        written.append(outdir / name)
    return written


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    raise TypeError(type(x).__name__)
