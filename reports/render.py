"""Calibration report: self-contained HTML (plots embedded), Markdown, JSON, and a C header."""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bench.analysis import models as M  # noqa: E402
from bench.analysis.pipeline import AnalysisResult, check_fits  # noqa: E402
from bench.errors import InputError, Place  # noqa: E402
from bench.outputs import atomic_write_bytes, atomic_write_text, written_by_us  # noqa: E402
from reports.header import c_header_text, c_text, coefficients_json_text, firmware_model, write_c_header  # noqa: E402,F401


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def figures(r: AnalysisResult) -> dict[str, str]:
    """Each plot as base64 PNG, keyed by a short name."""
    figs: dict[str, str] = {}
    if r.sf_points:
        fig, ax = plt.subplots(figsize=(6.4, 4))
        for direction, colour in (("forward", "tab:blue"), ("opposite", "tab:orange")):
            pts = [p for p in r.sf_points if p.direction == direction]
            if not pts:
                continue
            t = np.array([p.temp for p in pts])
            ax.errorbar(t, [p.value for p in pts], yerr=[1.96 * p.se for p in pts], fmt="o", color=colour,
                        label=f"{direction} (measured, 95 %)")
            fit = r.k_of_t.get(direction)
            if fit is not None:
                tt = np.linspace(t.min(), t.max(), 100)
                ax.plot(tt, fit.coef[0] + fit.coef[1] * tt + fit.coef[2] * tt ** 2, color=colour, label=f"{direction} fit, eq. (12)")
        ax.set_xlabel("DUT temperature (°C)")
        ax.set_ylabel("scale factor (mV/(°/s))")
        ax.set_title("Scale factor vs temperature, per direction")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        figs["k_vs_t"] = _png(fig)
    if r.k_points is not None and r.k_of_omega is not None:
        rate, temp, k, se = r.k_points
        fig, ax = plt.subplots(figsize=(6.4, 4))
        sc = ax.scatter(rate, k, c=temp if np.ptp(temp) > 0 else None, s=14, cmap="coolwarm", label="per dwell")
        if np.ptp(temp) > 0:
            fig.colorbar(sc, ax=ax, label="DUT temperature (°C)")
        rr = np.linspace(rate.min(), rate.max(), 200)
        c = r.k_of_omega.coef
        ax.plot(rr, c[0] + c[1] * rr + c[2] * rr ** 2, color="k", label="fit, eq. (11)")
        ax.set_xlabel("rate (°/s)")
        ax.set_ylabel("scale factor (mV/(°/s))")
        ax.set_title("Scale factor vs rate (all temperatures)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        figs["k_vs_omega"] = _png(fig)
    if r.combined is not None and r.dwells and r.kind != "summary":
        tab = M.DwellTable.from_stats([s for s in r.dwells if not any(f.startswith("clipped") for f in s.flags)])
        res = r.combined.residuals
        fig, ax = plt.subplots(figsize=(6.4, 4))
        lim = float(np.max(np.abs(res))) or 1.0
        sc = ax.scatter(tab.rate, tab.sp, c=res * 1000, cmap="RdBu_r", vmin=-lim * 1000, vmax=lim * 1000, s=60, marker="s")
        fig.colorbar(sc, ax=ax, label="residual (µV)")
        ax.set_xlabel("rate (°/s)")
        ax.set_ylabel("chamber setpoint (°C)")
        ax.set_title("Combined-model residuals over (T, Ω)")
        figs["residual_map"] = _png(fig)
    if r.compensation:
        fig, ax = plt.subplots(figsize=(6.4, 3.6))
        labels = [row["method"] for row in r.compensation]
        rms = [row["rms_dps"] for row in r.compensation]
        mx = [row["max_dps"] for row in r.compensation]
        x = np.arange(len(labels))
        ax.bar(x - 0.2, rms, 0.4, label="RMS")
        ax.bar(x + 0.2, mx, 0.4, label="max")
        ax.set_yscale("log")
        ax.set_xticks(x, ["none", "T only", "Ω only", "combined"][: len(labels)])
        ax.set_ylabel("rate error (°/s), held-out temperature")
        ax.set_title("Compensation methods, leave-one-temperature-out")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=8)
        figs["compensation"] = _png(fig)
    if r.allan:
        fig, ax = plt.subplots(figsize=(6.4, 4))
        cmap = plt.get_cmap("coolwarm")
        for i, row in enumerate(r.allan):
            ax.loglog(row["tau_s"], row["adev_dps"], marker=".", color=cmap(i / max(len(r.allan) - 1, 1)),
                      label=f"{row['setpoint_c']:g} °C")
        ax.set_xlabel("τ (s)")
        ax.set_ylabel("Allan deviation (°/s)")
        ax.set_title("Allan deviation of the zero-rate dwell")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, ncol=2)
        figs["allan"] = _png(fig)
    if r.kalman_example:
        ex = r.kalman_example
        raw = np.array(ex["raw_mv"])
        t = np.arange(len(raw)) / ex["sample_rate_hz"]
        fig, ax = plt.subplots(figsize=(6.4, 3.4))
        ax.plot(t, raw, lw=0.5, color="0.6", label="raw")
        ax.plot(t, ex["filtered_mv"], lw=1.2, color="tab:red", label="Kalman filtered")
        ax.set_xlabel("time in dwell (s)")
        ax.set_ylabel("rate output (mV)")
        ax.set_title(f"Signal before/after the Kalman filter (zero-rate dwell, {ex['setpoint_c']:g} °C)")
        ax.legend(fontsize=8)
        figs["kalman"] = _png(fig)
    return figs


def _coef_rows(res) -> list[tuple[str, str, str, str]]:
    return [(n, f"{v:.8g}", f"{s:.3g}", u) for n, v, s, u in zip(res.names, res.coef, res.se, res.units)]


def acceptance_section(r: AnalysisResult) -> tuple[str, list[tuple], list[str]]:
    """Every measurement with its value, units, limits and outcome, and the DUT's verdict."""
    from bench.spec import summary_line

    title = (f"Acceptance: {r.verdict.value} against {r.spec.name or 'the spec'}" if r.spec is not None
             else "Acceptance: no limits given (measured, not judged)")
    rows = [("measurement", "value", "limits", "outcome", "where / how")] + [
        (m.name, m.value_text(), m.limit.text(), m.outcome.value, " ".join(x for x in (m.at, m.note) if x))
        for m in r.measurements]
    notes = [summary_line(r.measurements, r.spec) + "."]
    if r.spec is not None:
        notes.append(f"Limits from {r.spec.source}. A FAIL is a finding about the DUT, not about the data: the "
                     "coefficients below are still valid, and the command exited 0.")
    return title, rows, notes


def sections(r: AnalysisResult) -> list[tuple[str, list[tuple], list[str]]]:
    """(title, table rows, notes) shared by the HTML and Markdown renderings."""
    out = [acceptance_section(r)]
    if r.combined is not None:
        d, se, _ = M.d_matrix(r.combined)
        rows = [(f"d{i}·", *[f"{d[i, j]:.6g} ± {1.96 * se[i, j]:.2g}" for j in range(3)]) for i in range(3)]
        out.append(("Combined model k(Ω,T), eq. (13)/(17): d matrix (±95 %)",
                    [("", "T⁰", "T¹ (/°C)", "T² (/°C²)")] + rows,
                    [f"k(Ω,T) = [1 Ω Ω²]·d·[1 T T²]ᵀ in mV/(°/s); Ω in °/s, T = DUT temperature output in °C. "
                     f"R² {r.combined.r2:.7f}, reduced χ² {r.combined.chi2 / max(r.combined.dof, 1):.2f}, "
                     f"condition number {r.combined.cond_scaled:.3g} in the fitted (centred, scaled) basis."]))
        out.append(("Combined model, all coefficients", [("coefficient", "value", "std error", "unit")] + _coef_rows(r.combined), []))
    for direction, res in r.k_of_t.items():
        out.append((f"k(T), {direction} direction, eq. (12)", [("coefficient", "value", "std error", "unit")] + _coef_rows(res),
                    [f"R² {res.r2:.6f}"]))
    if r.k_of_omega is not None:
        out.append(("k(Ω), eq. (11)", [("coefficient", "value", "std error", "unit")] + _coef_rows(r.k_of_omega),
                    [f"R² {r.k_of_omega.r2:.6f}"]))
    if r.compensation:
        out.append(("Compensation comparison (leave-one-temperature-out)",
                    [("method", "RMS °/s", "max °/s", "RMS %", "max %")] +
                    [(c["label"], f"{c['rms_dps']:.4f}", f"{c['max_dps']:.4f}", f"{c['rms_pct']:.3f}", f"{c['max_pct']:.3f}")
                     for c in r.compensation],
                    ["Each temperature is predicted by a model fitted on the others; % is of the applied rate (Ω ≠ 0)."]))
    if r.ieee:
        out.append(("IEEE 1431-style figures per temperature",
                    [("setpoint °C", "SF mV/(°/s)", "bias mV", "nonlinearity ppm FS", "asymmetry ppm", "T sens. ppm/°C")] +
                    [(f"{x['setpoint_c']:g}", f"{x['scale_factor_mv_per_dps']:.5f}", f"{x['bias_mv']:.3f}",
                      f"{x['nonlinearity_ppm_fs']:.0f}", f"{x['asymmetry_ppm']:.0f}",
                      f"{x.get('temperature_sensitivity_ppm_per_c', float('nan')):.1f}") for x in r.ieee], []))
    prov = r.provenance
    out.append(("Provenance", [("item", "value")] + [(k, str(v)) for k, v in prov.items() if v is not None], []))
    return out


FIRMWARE_FILES = ("scale_factor.h", "scale_factor.json")


def firmware_texts(r: AnalysisResult) -> dict[str, str] | None:
    """The report's firmware files (header and coefficient JSON), or None when the fit lacks the data for them."""
    if r.combined is None:
        return None
    return {"scale_factor.h": c_header_text(r), "scale_factor.json": coefficients_json_text(r)}


def write_report(r: AnalysisResult, outdir: Path, diagnosis: dict | None = None) -> list[Path]:
    """The calibration report; with ``diagnosis`` (a `bench diagnose` result) it gains that section too.

    Returns every file written. Everything is computed (and a non-finite fit refused) before the
    first file is written; each file is written atomically.
    """
    json_text = r.json_text()
    firmware = firmware_texts(r)
    figs = figures(r)
    secs = sections(r)
    try:
        (outdir / "figures").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(Place(str(outdir)), "-o/--output", exc.strerror or str(exc), "a directory that can be created",
                         "cannot create the report directory") from None
    written = []
    for name, data in figs.items():
        written.append(outdir / "figures" / f"{name}.png")
        atomic_write_bytes(written[-1], base64.b64decode(data))
    paths = [outdir / "report.html", outdir / "report.md", outdir / "fit.json"]
    texts = [None, None, json_text]
    for name, text in (firmware or {}).items():
        paths.append(outdir / name)
        texts.append(text)
    html_text, md_text = _html(r, figs, secs, firmware is not None), _markdown(r, figs, secs, firmware is not None)
    if diagnosis is not None:
        from reports.diagnosis import figures as diagnosis_figures, html_section, write_diagnosis_report
        from bench.diagnosis.summary import markdown as diagnosis_markdown

        paths += write_diagnosis_report(diagnosis, outdir)
        dfigs = diagnosis_figures(diagnosis)
        html_text = html_text.replace("</body></html>", "<h1>Mismatch diagnosis</h1>" + html_section(diagnosis, dfigs)
                                      + "</body></html>")
        md_text += "\n# Mismatch diagnosis\n\n" + diagnosis_markdown(diagnosis["json"]) + "".join(
            f"\n![{cap}](figures/diagnosis_{name}.png)\n" for name, (_d, cap) in dfigs.items())
    texts[0], texts[1] = html_text, md_text
    for p, text in zip(paths, texts):
        if text is not None:
            atomic_write_text(p, text)
    if firmware is None:
        for name in FIRMWARE_FILES:  # an earlier report's firmware files would pass for this input's
            stale = outdir / name
            if stale.is_file() and written_by_us(stale):
                stale.unlink()
    return paths + written


CAPTIONS = {
    "k_vs_t": "Scale factor per temperature and direction with its quadratic fit.",
    "k_vs_omega": "Scale factor of every non-zero dwell against rate, coloured by temperature.",
    "residual_map": "Residuals of the combined model at every dwell.",
    "compensation": "Held-out rate error of each compensation method (log scale).",
    "allan": "Allan deviation of the zero-rate dwell at each temperature.",
    "kalman": "One dwell before and after the Kalman filter (§4.1).",
}


def firmware_note(r: AnalysisResult, firmware: bool) -> str:
    """What the report directory holds for firmware, or why it holds none."""
    if firmware:
        return ("Firmware export: scale_factor.h (the model in double and float, its valid range and "
                "sf_rate_dps(v_mv, temp_c)), scale_factor.json (the same coefficients with units); "
                "machine-readable results: fit.json.")
    return ("No firmware export: the combined k(Ω,T) model needs at least 3 temperatures and 3 rates in each "
            "direction, so no scale_factor.h or scale_factor.json was written. Machine-readable results: fit.json.")


def _html(r: AnalysisResult, figs: dict, secs: list, firmware: bool = True) -> str:
    esc = html.escape
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>Scale-factor calibration report</title>"
             "<style>body{font-family:system-ui,sans-serif;max-width:980px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #ccc;padding:3px 8px;"
             "font-size:13px;text-align:right}td:first-child,th:first-child{text-align:left}th{background:#f3f3f3}"
             ".warn{background:#fff4d6;border-left:4px solid #e0a800;padding:6px 10px;margin:6px 0}"
             "figure{display:inline-block;margin:0 10px 16px 0;width:46%;vertical-align:top}figure img{width:100%}"
             "figcaption{font-size:12px;color:#555}</style></head><body>",
             "<h1>Scale-factor calibration report</h1>",
             f"<p>Input: <code>{esc(r.source)}</code> ({esc(r.kind)}), DUT {r.dut}, {len(r.dwells)} dwells.</p>"]
    if r.warnings:
        parts.append("<h2>Warnings</h2>" + "".join(f"<div class='warn'>{esc(w)}</div>" for w in r.warnings))
    else:
        parts.append("<p>No warnings: no dwell lost frames or clipped, and the model fits within its noise.</p>")
    if figs:
        parts.append("<h2>Plots</h2>")
        for name, data in figs.items():
            parts.append(f"<figure><img alt='{name}' src='data:image/png;base64,{data}'><figcaption>"
                         f"{esc(CAPTIONS.get(name, name))}</figcaption></figure>")
    for title, rows, notes in secs:
        parts.append(f"<h2>{esc(title)}</h2><table>")
        head, *body = rows
        parts.append("<tr>" + "".join(f"<th>{esc(c)}</th>" for c in head) + "</tr>")
        for row in body:
            parts.append("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in row) + "</tr>")
        parts.append("</table>")
        for n in notes:
            parts.append(f"<p>{esc(n)}</p>")
    parts.append(f"<p>{esc(firmware_note(r, firmware))}</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


def _markdown(r: AnalysisResult, figs: dict, secs: list, firmware: bool = True) -> str:
    lines = ["# Scale-factor calibration report", "", f"Input: `{r.source}` ({r.kind}), DUT {r.dut}, {len(r.dwells)} dwells.", ""]
    if r.warnings:
        lines += ["## Warnings", ""] + [f"- {w}" for w in r.warnings] + [""]
    for name in figs:
        lines += [f"![{CAPTIONS.get(name, name)}](figures/{name}.png)", ""]
    for title, rows, notes in secs:
        head, *body = rows
        lines += [f"## {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(row) + " |" for row in body]
        lines += [""] + notes + [""]
    lines += [firmware_note(r, firmware), ""]
    return "\n".join(lines)
