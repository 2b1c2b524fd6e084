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
from bench.core.markdown import md_cell, md_text
from bench.data.outputs import atomic_write_bytes, atomic_write_text

LOT_ALPHA = 0.05  # chance that a lot of normal DUTs shows any outlier, shared among the coefficients
MIN_LOT = 5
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
        meas[j["name"]] = {"value": j["value"], "units": j["units"], "outcome": j["outcome"]}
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


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


def _strip_grid(duts: list[DutSummary], what: str, flags: dict[str, dict[str, float]], title: str) -> bytes | None:
    """One panel per quantity: a histogram of the lot with each DUT as a point under it (outliers red)."""
    names = [n for n in _columns(duts, what) if np.isfinite(_values(duts, what, n)).any()]
    if not names:
        return None
    cols = min(4, len(names))
    rows = (len(names) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.5 * rows), squeeze=False)
    for ax, name in zip(axes.flat, names, strict=False):
        x = _values(duts, what, name)
        ok = np.isfinite(x)
        ax.hist(x[ok], bins=min(10, max(3, int(ok.sum()))), color="0.8", edgecolor="0.5")
        top = ax.get_ylim()[1]
        bad = (
            np.array([name in flags.get(d.label, {}) for d in duts])
            if what == "coefficients"
            else np.zeros(len(duts), bool)
        )
        jitter = np.linspace(-0.08, 0.08, len(x)) * top
        ax.scatter(x[ok & ~bad], (-0.15 * top + jitter)[ok & ~bad], s=12, color="tab:blue", zorder=3)
        if (ok & bad).any():
            ax.scatter(x[ok & bad], (-0.15 * top + jitter)[ok & bad], s=22, color="tab:red", marker="x", zorder=4)
        ax.set_ylim(-0.3 * top, top)
        unit = next(
            (
                getattr(d, what)[name].get("unit") or getattr(d, what)[name].get("units") or ""
                for d in duts
                if name in getattr(d, what)
            ),
            "",
        )
        ax.set_title(f"{name}" + (f" ({unit})" if unit else ""), fontsize=8)
        ax.tick_params(labelsize=7)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4), useOffset=True)
    for ax in list(axes.flat)[len(names) :]:
        ax.axis("off")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _png(fig)


def _fmt(v) -> str:
    return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.6g}"


def _table_rows(duts: list[DutSummary], names: list[str], flags) -> list[list[str]]:
    rows = []
    for d in duts:
        mark = (
            "OUTLIER (" + ", ".join(f"{k} R={v['R']:.1f}" for k, v in flags[d.label].items()) + ")"
            if flags[d.label]
            else ""
        )
        rows.append(
            [str(d.channel), d.serial or "–", d.verdict, mark]
            + [_fmt(d.coefficients.get(n, {}).get("value")) for n in names]
        )
    return rows


def write_lot_report(duts: list[DutSummary], outdir: Path, source: str) -> list[Path]:
    """lot.html, lot.md, lot.json and the distribution figures in ``outdir``; returns the files written."""
    data = lot_json(duts, source)
    flags = outliers(duts)
    names = _columns(duts, "coefficients")
    figs = {
        "lot_coefficients": _strip_grid(duts, "coefficients", flags, "Coefficients across the lot (red ×: outlier)"),
        "lot_measurements": _strip_grid(duts, "measurements", flags, "Acceptance measurements across the lot"),
    }
    (outdir / "figures").mkdir(parents=True, exist_ok=True)
    written = []
    for name, png in figs.items():
        if png is not None:
            written.append(outdir / "figures" / f"{name}.png")
            atomic_write_bytes(written[-1], png)
    head = ["channel", "serial", "verdict", "outlier"] + names
    rows = _table_rows(duts, names, flags)
    counts = ", ".join(f"{n} {v}" for v, n in data["verdicts"].items())
    rule = (
        f"Outliers: generalized ESD test per coefficient (R: studentized deviation), "
        f"{LOT_ALPHA:.0%} chance of any false flag in a normal lot"
        + ("" if data["outlier_rule"]["applied"] else f" (not applied: fewer than {MIN_LOT} DUTs)")
        + "."
    )
    model = duts[0].model if duts and all(d.model == duts[0].model for d in duts) else "per DUT (see its report)"
    md = [
        f"# Lot summary: {len(duts)} DUTs",
        "",
        f"Source: `{source}`. Verdicts: {counts}. Coefficients: {md_text(model)}.",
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
    imgs = "".join(
        f'<p><img src="data:image/png;base64,{base64.b64encode(png).decode()}" alt="{n}"></p>'
        for n, png in figs.items()
        if png is not None
    )
    page = (
        "<!doctype html><html><head><meta charset='utf-8'><title>Lot summary</title><style>"
        "body{font-family:sans-serif;margin:2em}table{border-collapse:collapse;font-size:12px}"
        "td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}tr.outlier{background:#fdd}"
        "</style></head><body>"
        f"<h1>Lot summary: {len(duts)} DUTs</h1><p>Source: <code>{esc(source)}</code>. Verdicts: {esc(counts)}. "
        f"Coefficients: {esc(model)}.</p><p>{esc(rule)}</p><table><tr>"
        + "".join(f"<th>{esc(h)}</th>" for h in head)
        + "</tr>"
        + cells
        + "</table>"
        + imgs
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
