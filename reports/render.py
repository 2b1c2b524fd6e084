"""Calibration report: self-contained HTML (plots embedded), Markdown, JSON, and a C header."""

from __future__ import annotations

import base64
import html
import re
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from bench.analysis import models as M
from bench.analysis.pipeline import AnalysisResult
from bench.config.spec import summary_line
from bench.core.errors import InputError, Place
from bench.core.markdown import md_cell, md_text
from bench.core.numbers import fmt, fmt_unc, pm
from bench.data.outputs import atomic_write_bytes, atomic_write_text, written_by_us
from bench.diagnosis.summary import markdown as diagnosis_markdown
from reports.diagnosis import figures as diagnosis_figures
from reports.diagnosis import html_section, write_diagnosis_report
from reports.figures import png
from reports.header import (
    c_header_text,
    coefficients_json_text,
    firmware_refusal,
)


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
            ax.errorbar(
                t,
                [p.value for p in pts],
                yerr=[1.96 * p.se for p in pts],
                fmt="o",
                color=colour,
                label=f"{direction} (measured, 95 %)",
            )
            fit = r.k_of_t.get(direction)
            if fit is not None:
                tt = np.linspace(t.min(), t.max(), 100)
                ax.plot(
                    tt,
                    fit.coef[0] + fit.coef[1] * tt + fit.coef[2] * tt**2,
                    color=colour,
                    label=f"{direction} fit, eq. (12)",
                )
        ax.set_xlabel("DUT temperature (°C)")
        ax.set_ylabel("scale factor (mV/(°/s))")
        ax.set_title("Scale factor vs temperature, per direction")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        figs["k_vs_t"] = png(fig)
    if r.k_points is not None and r.k_of_omega is not None:
        rate, temp, k, _se = r.k_points
        fig, ax = plt.subplots(figsize=(6.4, 4))
        sc = ax.scatter(rate, k, c=temp if np.ptp(temp) > 0 else None, s=14, cmap="coolwarm", label="per dwell")
        if np.ptp(temp) > 0:
            fig.colorbar(sc, ax=ax, label="DUT temperature (°C)")
        rr = np.linspace(rate.min(), rate.max(), 200)
        c = r.k_of_omega.coef
        ax.plot(rr, c[0] + c[1] * rr + c[2] * rr**2, color="k", label="fit, eq. (11)")
        ax.set_xlabel("rate (°/s)")
        ax.set_ylabel("scale factor (mV/(°/s))")
        ax.set_title("Scale factor vs rate (all temperatures)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        figs["k_vs_omega"] = png(fig)
    if r.combined is not None and r.dwells and r.kind != "summary":
        tab = M.DwellTable.from_stats([s for s in r.dwells if not any(f.startswith("clipped") for f in s.flags)])
        res = r.combined.residuals
        fig, ax = plt.subplots(figsize=(6.4, 4))
        lim = float(np.max(np.abs(res))) or 1.0
        sc = ax.scatter(
            tab.rate, tab.sp, c=res * 1000, cmap="RdBu_r", vmin=-lim * 1000, vmax=lim * 1000, s=60, marker="s"
        )
        fig.colorbar(sc, ax=ax, label="residual (µV)")
        ax.set_xlabel("rate (°/s)")
        ax.set_ylabel("chamber setpoint (°C)")
        ax.set_title("Combined-model residuals over (T, Ω)")
        figs["residual_map"] = png(fig)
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
        figs["compensation"] = png(fig)
    if r.allan:
        fig, ax = plt.subplots(figsize=(6.4, 4))
        cmap = plt.get_cmap("coolwarm")
        for i, row in enumerate(r.allan):
            colour = cmap(i / max(len(r.allan) - 1, 1))
            ax.loglog(row["tau_s"], row["adev_dps"], marker=".", color=colour, label=f"{row['setpoint_c']:g} °C")
            if row.get("arw_deg_per_sqrt_h"):  # the −1/2-slope line ARW is read from (at τ = 1 s)
                tau = np.array(row["tau_s"])
                ax.loglog(tau, row["arw_deg_per_sqrt_h"] / 60.0 / np.sqrt(tau), ls=":", lw=0.8, color=colour)
        ax.set_xlabel("τ (s)")
        ax.set_ylabel("Allan deviation (°/s)")
        ax.set_title("Allan deviation of the zero-rate dwell (dotted: ARW line)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, ncol=2)
        figs["allan"] = png(fig)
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
        figs["kalman"] = png(fig)
    return figs


@dataclass
class Section:
    """One table of the report, shared by the HTML and Markdown renderings: the first row is the header.

    ``kind`` "kv" is a two-column item/value table (left-aligned); "data" a table of numbers."""

    title: str
    rows: list[tuple[str, ...]]
    notes: list[str] = field(default_factory=list)
    kind: str = "data"


COEF_HEAD = ("coefficient", "value", "std error", "unit")


def _coef_rows(res) -> list[tuple[str, ...]]:
    """Each coefficient with value and standard error to the same decimal place (numbers.fmt_unc)."""
    return [
        (n, *fmt_unc(float(v), float(e)), u) for n, v, e, u in zip(res.names, res.coef, res.se, res.units, strict=True)
    ]


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "not recorded"
    return (
        f"{seconds / 3600:.2f} h"
        if seconds >= 3600
        else f"{seconds / 60:.1f} min"
        if seconds >= 60
        else f"{seconds:.1f} s"
    )


def _utc_text(iso: str | None) -> str:
    return "not recorded" if not iso else iso.replace("T", " ").replace("Z", " UTC")


def dut_label(r: AnalysisResult) -> str:
    """The DUT as the report names it: channel and serial (a summary table names none)."""
    if r.kind == "summary":
        return "not identified (summary table)"
    return f"channel {r.dut}, serial {r.dut_serial}" if r.dut_serial else f"channel {r.dut} (serial not recorded)"


def _count(r: AnalysisResult) -> str:
    """How much data the fit rests on: dwells, or a summary table's rows."""
    return (
        f"{len(r.summary_table['rows'])} rows" if r.kind == "summary" and r.summary_table else f"{len(r.dwells)} dwells"
    )


def run_section(r: AnalysisResult) -> Section:
    """Who, what, when and where: DUT, operator, run dates and duration, bench, procedure, campaign."""
    run = r.run
    nr = "not recorded"
    rows = [
        ("item", "value"),
        ("DUT", dut_label(r)),
        ("Operator", run.operator or nr),
        ("Run started", _utc_text(run.started_utc)),
        ("Run ended", _utc_text(run.ended_utc)),
    ]
    if run.bench_time_s is not None:
        wall = f"; {_duration(run.wall_time_s)} on the wall clock" if run.wall_time_s is not None else ""
        rows.append(("Duration", f"{_duration(run.bench_time_s)} bench time{wall}"))
    else:
        rows.append(("Duration", nr))
    mode = {"sim": "dry run on the simulated instruments", "hardware": "hardware"}.get(run.mode or "", run.mode or nr)
    rows += [("Mode", mode), ("Bench", run.bench or nr), ("Procedure", run.procedure or nr)]
    if r.campaign is not None:
        c = r.campaign
        planned = c["dwells_planned"] if c["dwells_planned"] is not None else "unknown"
        rows.append(("Campaign", f"{c['status']}, {c['dwells_stored']} of {planned} planned dwells stored"))
    rows.append(("Input", f"{r.source} ({r.kind.replace('_', ' ')}), {_count(r)}"))
    notes = [] if r.kind == "run_store" else ["A recording or summary table carries no run dates or instruments."]
    return Section("Run", rows, notes, "kv")


def instruments_section(r: AnalysisResult) -> Section | None:
    """Each instrument's identity as it answered at the start of the run."""
    if not r.run.instruments:
        return None
    names = {"chamber": "Temperature chamber", "rate_table": "Rate table", "daq": "DAQ"}
    rows = [("instrument", "identity")] + [(names.get(k, k.replace("_", " ")), v) for k, v in r.run.instruments.items()]
    return Section("Instruments", rows, [], "kv")


def acceptance_section(r: AnalysisResult) -> Section:
    """Every measurement with its value, units, limits and outcome, and the DUT's verdict."""
    if r.spec is None:  # nothing to judge: the measurements alone
        rows = [("measurement", "value", "where / how")] + [
            (m.name, m.value_text(), " ".join(x for x in (m.at, m.note) if x)) for m in r.measurements
        ]
        return Section("Measurements (no acceptance limits given)", rows, [summary_line(r.measurements, r.spec) + "."])
    title = f"Acceptance: {r.verdict.value} against {r.spec.name or 'the spec'}"
    rows = [("measurement", "value", "limits", "outcome", "where / how")] + [
        (m.name, m.value_text(), m.limit.text(), m.outcome.value, " ".join(x for x in (m.at, m.note) if x))
        for m in r.measurements
    ]
    notes = [
        summary_line(r.measurements, r.spec) + ".",
        f"Limits from {r.spec.source}. A FAIL is a finding about the DUT, not about the data: the "
        "coefficients below are still valid, and the command exited 0.",
    ]
    return Section(title, rows, notes)


def allan_section(r: AnalysisResult) -> Section | None:
    """ARW and bias instability per temperature, read off the Allan deviation (IEEE Std 952)."""
    if not r.allan:
        return None
    rows = [("setpoint °C", "samples", "duration s", "ARW °/√h", "bias instability °/h", "note")]
    for a in r.allan:
        arw = a.get("arw_deg_per_sqrt_h")
        bi = a.get("bias_instability_deg_per_h")
        note = (
            f"upper bound: still falling at τ = {fmt(a['tau_s'][-1], 3)} s"
            if a.get("bias_instability_is_bound")
            else ""
        )
        rows.append(
            (
                f"{a['setpoint_c']:g}",
                str(a["n_samples"]),
                f"{a['duration_s']:g}",
                "—" if arw is None else pm(arw, a.get("arw_uncertainty_deg_per_sqrt_h") or 0.0),
                "—" if bi is None else pm(bi, a.get("bias_instability_uncertainty_deg_per_h") or 0.0),
                note,
            )
        )
    return Section(
        "Noise: Allan deviation of the zero-rate dwells (IEEE Std 952)",
        rows,
        [
            "Overlapping Allan deviation of the zero-rate output in °/s (the mV series divided by that temperature's "
            "scale factor), octave-spaced τ. ARW N: a line of slope −1/2 through the white-noise part of the curve, "
            "read at τ = 1 s, in °/√h. Bias instability B: the curve's minimum / 0.664, in °/h; when the curve still "
            "falls at the longest τ the dwell was too short to reach the flat region and B is an upper bound. "
            "Uncertainties: the Allan deviation's percentage error 1/√(2(N/n − 1)) for clusters of n of the N samples "
            "(IEEE Std 952, annex C), at τ = 1 s for ARW and at the minimum for B."
        ],
    )


def _ieee_section(r: AnalysisResult) -> Section:
    basis = r.ieee[0].get("temperature_sensitivity_basis")
    if basis and basis.startswith("quadratic"):
        sens = "from the quadratic through the per-temperature scale factors (so it differs per row)."
    elif basis:
        sens = "from the straight line through the two temperatures, so the same in every row."
    else:
        sens = "not available from one temperature."
    rows = [("setpoint °C", "SF mV/(°/s)", "bias mV", "nonlinearity ppm FS", "asymmetry ppm", "T sens. ppm/°C")]
    rows += [
        (
            f"{x['setpoint_c']:g}",
            pm(x["scale_factor_mv_per_dps"], x["scale_factor_se"]),
            pm(x["bias_mv"], x.get("bias_se_mv") or 0.0),
            fmt(x["nonlinearity_ppm_fs"]),
            fmt(x["asymmetry_ppm"]),
            fmt(x.get("temperature_sensitivity_ppm_per_c")),
        )
        for x in r.ieee
    ]
    return Section(
        "IEEE 1431-style figures per temperature",
        rows,
        [
            "SF: least-squares slope of V over every rate at that temperature (± standard error); bias: the zero-rate "
            "output (± standard error); nonlinearity: largest deviation from that line, ppm of full-scale output; "
            "asymmetry: (K+ − K−)/K̄. T sens.: the local (dK/dT)/K at that temperature, " + sens
        ],
    )


def sections(r: AnalysisResult) -> list[Section]:
    """Every table of the report, in reading order."""
    out = [run_section(r)]
    instruments = instruments_section(r)
    if instruments is not None:
        out.append(instruments)
    out.append(acceptance_section(r))
    if r.combined is not None:
        d, se, _ = M.d_matrix(r.combined)
        rows = [(f"d{i}·", *[pm(float(d[i, j]), float(1.96 * se[i, j])) for j in range(3)]) for i in range(3)]
        out.append(
            Section(
                "Combined model k(Ω,T), eq. (13)/(17): d matrix (±95 %)",
                [("", "T⁰", "T¹ (/°C)", "T² (/°C²)")] + rows,
                [
                    f"k(Ω,T) = [1 Ω Ω²]·d·[1 T T²]ᵀ in mV/(°/s); row i multiplies Ωⁱ (units mV/(°/s)·(°/s)⁻ⁱ·°C⁻ʲ); "
                    f"Ω in °/s, T = DUT temperature output in °C. R² {r.combined.r2:.7f}, reduced χ² "
                    f"{fmt(r.combined.chi2 / max(r.combined.dof, 1), 3)}, condition number "
                    f"{fmt(r.combined.cond_scaled, 3)} in the fitted (centred, scaled) basis."
                ],
            )
        )
        out.append(Section("Combined model, all coefficients", [COEF_HEAD] + _coef_rows(r.combined)))
    for direction, res in r.k_of_t.items():
        out.append(
            Section(f"k(T), {direction} direction, eq. (12)", [COEF_HEAD] + _coef_rows(res), [f"R² {res.r2:.6f}"])
        )
    if r.k_of_omega is not None:
        out.append(Section("k(Ω), eq. (11)", [COEF_HEAD] + _coef_rows(r.k_of_omega), [f"R² {r.k_of_omega.r2:.6f}"]))
    if r.compensation:
        out.append(
            Section(
                "Compensation comparison (leave-one-temperature-out)",
                [("method", "RMS °/s", "max °/s", "RMS %", "max %")]
                + [
                    (c["label"], fmt(c["rms_dps"]), fmt(c["max_dps"]), fmt(c["rms_pct"]), fmt(c["max_pct"]))
                    for c in r.compensation
                ],
                ["Each temperature is predicted by a model fitted on the others; % is of the applied rate (Ω ≠ 0)."],
            )
        )
    if r.ieee:
        out.append(_ieee_section(r))
    allan = allan_section(r)
    if allan is not None:
        out.append(allan)
    prov = r.provenance
    items = [
        ("Input sha256", prov.get("input_sha256")),
        ("Procedure sha256", prov.get("procedure_sha256")),
        ("Simulator seed", prov.get("seed")),
        ("Recorded by", _software(prov.get("run_software_version"))),
        ("Analysed by", _software(prov.get("software_version"))),
        ("Kalman filter", "on (§4.1)" if prov.get("kalman") else "off"),
    ]
    out.append(Section("Provenance", [("item", "value")] + [(k, str(v)) for k, v in items if v is not None], [], "kv"))
    return out


def _software(version) -> str | None:
    return None if version is None else f"gyrobench {version}"


FIRMWARE_FILES = ("scale_factor.h", "scale_factor.json")


def firmware_texts(r: AnalysisResult) -> dict[str, str] | None:
    """The report's firmware files (header and coefficient JSON), or None when the fit lacks the data for them."""
    if firmware_refusal(r) is not None:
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
        raise InputError(
            Place(str(outdir)),
            "-o/--output",
            exc.strerror or str(exc),
            "a directory that can be created",
            "cannot create the report directory",
        ) from None
    written = []
    for name, data in figs.items():
        written.append(outdir / "figures" / f"{name}.png")
        atomic_write_bytes(written[-1], base64.b64decode(data))
    paths = [outdir / "report.html", outdir / "report.md", outdir / "fit.json"]
    texts = [None, None, json_text]
    for name, text in (firmware or {}).items():
        paths.append(outdir / name)
        texts.append(text)
    html_text, md_page = _html(r, figs, secs, firmware is not None), _markdown(r, figs, secs, firmware is not None)
    if diagnosis is not None:
        paths += write_diagnosis_report(diagnosis, outdir)
        dfigs = diagnosis_figures(diagnosis)
        html_text = html_text.replace(
            "</body></html>", "<h1>Mismatch diagnosis</h1>" + html_section(diagnosis, dfigs) + "</body></html>"
        )
        md_page += (
            "\n# Mismatch diagnosis\n\n"
            + diagnosis_markdown(diagnosis["json"])
            + "".join(f"\n![{cap}](figures/diagnosis_{name}.png)\n" for name, (_d, cap) in dfigs.items())
        )
    texts[0], texts[1] = html_text, md_page
    for p, text in zip(paths, texts, strict=False):
        if text is not None:
            atomic_write_text(p, text)
    if firmware is None:
        for name in FIRMWARE_FILES:  # an earlier report's firmware files would pass for this input's
            stale = outdir / name
            if stale.is_file() and written_by_us(stale):
                stale.unlink()
    return paths + written


CAPTIONS = {
    "k_vs_t": "Scale factor per temperature and direction.",
    "k_vs_omega": "Scale factor of every non-zero dwell against rate, coloured by temperature.",
    "residual_map": "Residuals of the combined model at every dwell.",
    "compensation": "Held-out rate error of each compensation method (log scale).",
    "allan": "Allan deviation (°/s) of the zero-rate dwell at each temperature.",
    "kalman": "One dwell before and after the Kalman filter (§4.1).",
}


def caption(r: AnalysisResult, name: str) -> str:
    """A figure's caption, saying only what the figure draws."""
    if name == "k_vs_t":
        drawn = [d for d in ("forward", "opposite") if d in r.k_of_t]
        if drawn:
            return (
                f"Scale factor per temperature and direction (95 % bars), with the quadratic k(T) fit of eq. (12) "
                f"drawn for the {' and '.join(drawn)} direction{'s' if len(drawn) > 1 else ''}."
            )
        return (
            "Scale factor per temperature and direction (95 % bars); no k(T) fit is drawn: the quadratic of "
            "eq. (12) needs three temperatures."
        )
    return CAPTIONS.get(name, name)


def firmware_note(r: AnalysisResult, firmware: bool) -> str:
    """What the report directory holds for firmware, or why it holds none."""
    if firmware:
        return (
            "Firmware export: scale_factor.h (the model in double and float, its valid range and "
            "sf_rate_dps(v_mv, temp_c)), scale_factor.json (the same coefficients with units); "
            "machine-readable results: fit.json."
        )
    reason = firmware_refusal(r)
    if r.combined is not None and reason:
        return (
            f"No firmware export (no scale_factor.h or scale_factor.json written): {reason}. "
            "Machine-readable results: fit.json."
        )
    return (
        "No firmware export: the combined k(Ω,T) model needs at least 3 temperatures and 3 rates in each "
        "direction, so no scale_factor.h or scale_factor.json was written. Machine-readable results: fit.json."
    )


def _css() -> str:
    return (Path(__file__).parent / "templates" / "report.css").read_text(encoding="utf-8")


def _outcome_class(text: str) -> str:
    return text.replace(" ", "-")


NUMERIC = re.compile(r"^[-+(≤≥]?\s?[0-9]|^—$")  # a cell that is a number (right-aligned): value, range, limit


def _html_table(sec: Section) -> list[str]:
    """A section as an HTML table: numbers right-aligned in tabular figures, text left, outcomes as badges."""
    esc = html.escape
    head, *body = sec.rows
    outcome_col = head.index("outcome") if "outcome" in head else None

    def cls(j: int, c: str) -> str:
        if j == outcome_col:
            return "text"
        return "num" if sec.kind != "kv" and j > 0 and NUMERIC.match(c) else "text"

    first = body[0] if body else head
    out = [
        f"<div class='scroll'><table{' class=kv' if sec.kind == 'kv' else ''}><thead><tr>"
        + "".join(f"<th class='{cls(j, c)}'>{esc(h)}</th>" for j, (h, c) in enumerate(zip(head, first, strict=False)))
        + "</tr></thead><tbody>"
    ]
    for row in body:
        cells = []
        for j, c in enumerate(row):
            inner = f"<span class='verdict {_outcome_class(c)}'>{esc(c)}</span>" if j == outcome_col else esc(c)
            cells.append(f"<td class='{cls(j, c)}'>{inner}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table></div>")
    out += [f"<p class='note'>{esc(n)}</p>" for n in sec.notes]
    return out


def _html(r: AnalysisResult, figs: dict, secs: list[Section], firmware: bool = True) -> str:
    esc = html.escape
    verdict = r.verdict.value
    parts = [
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>"
        "<meta name='viewport' content='width=device-width, initial-scale=1'>"
        f"<title>Scale-factor calibration report</title><style>{_css()}</style></head><body>",
        "<h1>Scale-factor calibration report</h1>",
        f"<p>DUT {esc(dut_label(r))} · {esc(_count(r))} · "
        + (
            f"acceptance <span class='verdict {_outcome_class(verdict)}'>{esc(verdict)}</span>"
            if r.spec is not None
            else "no acceptance limits given"
        )
        + "</p>",
    ]
    if r.warnings:
        parts.append("<h2>Warnings</h2>" + "".join(f"<div class='warn'>{esc(w)}</div>" for w in r.warnings))
    else:
        parts.append(
            "<p class='note'>No warnings: no dwell lost frames or clipped, and the model fits within its noise.</p>"
        )
    for sec in secs:
        if sec.title == "Provenance" and figs:
            parts.append("<h2>Plots</h2><div class='figures'>")
            for name, data in figs.items():
                parts.append(
                    f"<figure><img alt='{esc(name)}' src='data:image/png;base64,{data}'><figcaption>"
                    f"{esc(caption(r, name))}</figcaption></figure>"
                )
            parts.append("</div>")
        parts.append(f"<h2>{esc(sec.title)}</h2>")
        parts += _html_table(sec)
    parts.append(f"<p>{esc(firmware_note(r, firmware))}</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


def _markdown(r: AnalysisResult, figs: dict, secs: list[Section], firmware: bool = True) -> str:
    lines = [
        "# Scale-factor calibration report",
        "",
        f"DUT {md_text(dut_label(r))} · {md_text(_count(r))} · "
        + (f"acceptance **{r.verdict.value}**" if r.spec is not None else "no acceptance limits given"),
        "",
    ]
    if r.warnings:
        lines += ["## Warnings", ""] + [f"- {md_text(w)}" for w in r.warnings] + [""]
    for sec in secs:
        if sec.title == "Provenance" and figs:
            lines += ["## Plots", ""]
            for name in figs:
                lines += [f"![{md_text(caption(r, name))}](figures/{name}.png)", ""]
        head, *body = sec.rows
        lines += [
            f"## {md_text(sec.title)}",
            "",
            "| " + " | ".join(map(md_cell, head)) + " |",
            "|" + "---|" * len(head),
        ]
        lines += ["| " + " | ".join(map(md_cell, row)) + " |" for row in body]
        lines += [""] + [md_text(n) for n in sec.notes] + [""]
    lines += [md_text(firmware_note(r, firmware)), ""]
    return "\n".join(lines)
