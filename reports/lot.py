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

import base64
import html
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from bench import __version__
from bench.analysis.pipeline import finite_or_none
from bench.config.spec import Limit, Outcome, beyond_limit, yield_of
from bench.core.markdown import md_cell, md_text
from bench.core.numbers import axis_label, axis_power, fmt, pm
from bench.data.outputs import atomic_write_bytes, atomic_write_text

LOT_ALPHA = 0.05  # chance that a lot of normal DUTs shows any outlier, shared among the coefficients
MIN_LOT = 5
LIMIT_REACH = 3.0  # a limit within this many spans of the lot's values is drawn in the plot; beyond, an arrow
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


def _columns(duts: list[DutSummary], what: str) -> list[str]:
    names: list[str] = []
    for d in duts:
        for n in getattr(d, what):
            if n not in names:
                names.append(n)
    return names


def _values(duts: list[DutSummary], what: str, name: str, key: str = "value") -> np.ndarray:
    out = []
    for d in duts:
        v = getattr(d, what).get(name, {}).get(key)
        out.append(float(v) if v is not None else np.nan)
    return np.array(out)


def outliers(duts: list[DutSummary]) -> dict[str, dict[str, dict[str, float]]]:
    """label → {coefficient: {R, critical}} of every coefficient on which the DUT is an outlier of the lot."""
    flagged: dict[str, dict[str, dict[str, float]]] = {d.label: {} for d in duts}
    if len(duts) < MIN_LOT:
        return flagged
    names = _columns(duts, "coefficients")
    for name in names:
        for i, (dev, lam) in esd_outliers(_values(duts, "coefficients", name), LOT_ALPHA / len(names)).items():
            flagged[duts[i].label][name] = {"R": dev, "critical": lam}
    return flagged


def lot_json(duts: list[DutSummary], source: str) -> dict:
    """The lot summary as JSON.

    Per DUT its coefficients, verdict and outlier flags; per coefficient the lot's statistics.
    """
    flags = outliers(duts)
    stats = {}
    for name in _columns(duts, "coefficients"):
        x = _values(duts, "coefficients", name)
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
    names = _columns(duts, "measurements")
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


def _unit_of(duts: list[DutSummary], what: str, name: str) -> str:
    for d in duts:
        q = getattr(d, what).get(name)
        if q is not None:
            return q.get("unit") or q.get("units") or ""
    return ""


def _limit_of(duts: list[DutSummary], what: str, name: str) -> Limit:
    """The spec limit of a measurement (the first DUT that has one; a run's DUTs share one spec)."""
    if what != "measurements":
        return Limit()
    for d in duts:
        lim = (d.measurements.get(name) or {}).get("limits") or {}
        if lim.get("min") is not None or lim.get("max") is not None:
            return Limit(lim.get("min"), lim.get("max"))
    return Limit()


def draw_distribution(fig, cell, x: np.ndarray, bad: np.ndarray, name: str, unit: str, limit: Limit) -> None:
    """One distribution in ``cell`` of ``fig``: the lot's histogram (a labelled count axis) and, in a strip of
    its own below it, each DUT as a point (outliers a red ×), with the spec limits drawn as red lines."""
    from matplotlib.ticker import MaxNLocator  # lazy: start-up time (matplotlib only when a plot is drawn)

    grid = cell.subgridspec(2, 1, height_ratios=[4, 1], hspace=0.08)
    ax = fig.add_subplot(grid[0])
    strip = fig.add_subplot(grid[1], sharex=ax)
    ok = np.isfinite(x)
    bounds = [b for b in (limit.low, limit.high) if b is not None]
    lo, hi = float(np.nanmin(x[ok])), float(np.nanmax(x[ok]))
    span = hi - lo or abs(hi) * 0.1 or 1.0
    near = [b for b in bounds if lo - LIMIT_REACH * span <= b <= hi + LIMIT_REACH * span]
    far = [b for b in bounds if b not in near]
    e = axis_power([*x[ok], *near])
    k = 10.0**-e
    v = x * k
    ax.hist(v[ok], bins=min(10, max(3, int(ok.sum()))), color="0.8", edgecolor="0.5")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True, nbins=4))
    ax.set_ylabel("DUTs", fontsize=8)
    jitter = np.linspace(0.2, 0.8, len(x))
    strip.scatter(v[ok & ~bad], jitter[ok & ~bad], s=12, color="tab:blue", zorder=3)
    if (ok & bad).any():
        strip.scatter(v[ok & bad], jitter[ok & bad], s=26, color="tab:red", marker="x", zorder=4)
    strip.set_ylim(0, 1)
    strip.set_yticks([])
    strip.set_ylabel("each", fontsize=7, rotation=0, ha="right", va="center")
    for b in near:
        for a in (ax, strip):
            a.axvline(b * k, color="tab:red", ls="--", lw=1.2)
    lo, hi = min([lo, *near]) * k, max([hi, *near]) * k
    pad = 0.06 * (hi - lo or span * k)
    ax.set_xlim(lo - pad, hi + pad)
    if far:
        ax.set_ylim(0, ax.get_ylim()[1] * 1.3)  # room for the arrows above the bars
    for b in far:  # far off: an arrow at the edge pointing to it, the limit in the quantity's unit
        left = b * k < lo
        ax.annotate(
            ("◀ " if left else "") + f"limit {fmt(b)}" + ("" if left else " ▶"),
            (0.02 if left else 0.98, 0.9),
            xycoords="axes fraction",
            ha="left" if left else "right",
            va="top",
            color="tab:red",
            fontsize=7,
        )
    ax.tick_params(labelsize=7, labelbottom=False)
    strip.tick_params(labelsize=7)
    strip.xaxis.set_major_locator(MaxNLocator(nbins=4))
    strip.ticklabel_format(axis="x", style="plain", useOffset=False)
    strip.set_xlabel(axis_label(name, unit, e), fontsize=8)
    ax.set_title(f"limit {limit.text()} {unit}".rstrip() if bounds else "no spec limit", fontsize=8)


def _panels(duts: list[DutSummary], what: str, flags: dict[str, dict[str, float]]) -> list[tuple]:
    """(name, values, outlier mask, unit, limit) of each quantity with at least one finite value."""
    out = []
    for name in _columns(duts, what):
        x = _values(duts, what, name)
        if not np.isfinite(x).any():
            continue
        bad = np.array([what == "coefficients" and name in flags.get(d.label, {}) for d in duts])
        out.append((name, x, bad, _unit_of(duts, what, name), _limit_of(duts, what, name)))
    return out


def _panel_svg(panel: tuple) -> str:
    """One distribution as an SVG ``<img>`` source, its text as text (small, sharp at any size)."""
    name, x, bad, unit, limit = panel
    with plt.rc_context({"svg.fonttype": "none"}):
        fig = plt.figure(figsize=(3.4, 2.5))
        draw_distribution(
            fig, fig.add_gridspec(1, 1, left=0.17, right=0.96, top=0.88, bottom=0.2)[0], x, bad, name, unit, limit
        )
        buf = io.BytesIO()
        fig.savefig(buf, format="svg")
        plt.close(fig)
    return "data:image/svg+xml;base64," + base64.b64encode(buf.getvalue()).decode()


def _grid_png(panels: list[tuple], title: str) -> bytes | None:
    """Every distribution of one kind in one PNG (for lot.md), the panels as in the HTML page."""
    if not panels:
        return None
    cols = min(4, len(panels))
    rows = (len(panels) + cols - 1) // cols
    fig = plt.figure(figsize=(3.4 * cols, 2.7 * rows))
    grid = fig.add_gridspec(
        rows, cols, left=0.05, right=0.99, top=1 - 0.35 / rows, bottom=0.08 / rows, hspace=0.55, wspace=0.3
    )
    for i, (name, x, bad, unit, limit) in enumerate(panels):
        draw_distribution(fig, grid[i // cols, i % cols], x, bad, name, unit, limit)
    fig.suptitle(title, fontsize=10)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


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
    names = _columns(duts, "coefficients")
    panels = {
        "lot_coefficients": _panels(duts, "coefficients", flags),
        "lot_measurements": _panels(duts, "measurements", flags),
    }
    titles = {
        "lot_coefficients": "Coefficients across the lot (red ×: outlier; coefficients have no spec limits)",
        "lot_measurements": "Acceptance measurements across the lot (red dashes: spec limits)",
    }
    figs = {k: _grid_png(p, titles[k]) for k, p in panels.items()}
    (outdir / "figures").mkdir(parents=True, exist_ok=True)
    written = []
    for name, png in figs.items():
        if png is not None:
            written.append(outdir / "figures" / f"{name}.png")
            atomic_write_bytes(written[-1], png)
    units = {n: _unit_of(duts, "coefficients", n) for n in names}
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
        + "".join(f"<img class='hist' src='{_panel_svg(p)}' alt='{esc(p[0])}'>" for p in ps)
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
