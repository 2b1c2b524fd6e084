"""The diagnosis scored on the high-fidelity plant: a matrix of concealed physics, strictly scored.

Every recording comes from the plant (`bench/physics/plant/`), never from the effect library's `apply`,
so the diagnosis is judged on shapes it did not generate. Cases: every plant part alone on the
paper procedure and on the separating one; pairs; DUTs at 25 Hz and of other scale factors; 40
nulls (the plant with white noise and quantisation only). Magnitudes keep the paper model's R²
above 0.9999 (checked and printed per case): the mismatches a calibration engineer would not see
in the fit's R², only in its residuals.

Each case's truth is the set of library names its plant parts correspond to (``PlantPart.truth``,
written once next to the parts). Scoring is strict: a case is right when the named findings equal
the truth, or when a reported confounded set contains the truth and nothing outside it is named;
any extra finding makes it wrong; a null is right only with no finding.

Usage: python benchmarks/diagnosis_matrix.py [--quick] [--write-readme] [--json OUT] [--workers N]
                                             [--only NAME ...] [--from-json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, field
from multiprocessing import Pool
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # the cases run in parallel processes: one BLAS thread each (set before numpy)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.physics.plant import PARTS, truth_of  # noqa: E402

PAPER = "paper-2014"
SEPARATING = "paper-2014-separating"
R2_FLOOR = 0.9999
GOAL_RIGHT = 0.95
README_START = "<!-- diagnosis-matrix:start -->"
README_END = "<!-- diagnosis-matrix:end -->"

# Magnitudes of each part in the matrix: small against the signal (R² > 0.9999), and material by the
# diagnosis' rule (docs/effects.md, "Materiality": a 5 % fall of the held-out RMS of the 10-s block
# means), which needs what a part leaves after the paper model to be at least about half the 10-s
# block noise (0.1 mV at 2 mV and 10 Hz), the floor diagnosis_fuzz.py draws from too. Parts that left
# less on the paper procedure before issue 19 (sense_lag 0.060 mV, sf_mode_split 0.076, warmup 0.083,
# aging 0.087, sf_asymmetry 0.066, gradient_stress 0.048) are scaled to that floor; pickoff_gap
# (0.085) stays, since a wider one takes the output stage + pickoff gap pair past the R² floor.
MAGNITUDES: dict[str, dict[str, float]] = {
    "sense_lag": {"tau_s": 1500.0},
    "bias_arrhenius": {"amplitude_mv": 0.3, "activation_ev": 0.3},
    "sf_mode_split": {"split_hz": 200.0, "split_tc_hz_per_c": 0.55},
    "warmup": {"electrical_mv": 2.0, "electrical_tau_s": 40.0, "drive_mv": 1.4, "drive_tau_s": 600.0},
    "output_stage": {"knee_mv": 1000.0, "soft_limit_mv": 1500.0, "rail_high_mv": 3640.0},
    "flicker": {"sigma_mv": 0.3, "tau_min_s": 1.0, "tau_max_s": 1e4},
    "random_walk": {"mv_per_sqrt_h": 0.15},
    "aging": {"bias_mv": 0.4, "tau_s": 36000.0},
    "sf_asymmetry": {"asymmetry": 2.4e-3, "transition_dps": 2.0},
    "pickoff_gap": {"gap_rate_dps": 250.0},
    "hysteresis": {"bias_mv": 0.3, "width_c": 3.0},
    "gradient_stress": {"mv_per_c": 2.2},
    "table_wobble": {"once_mv": 0.3, "twice_mv": 0.1, "phase_deg": 30.0},
    "mount_slip": {"at_h": 20.0, "bias_mv": 0.5},
}

PAIRS: list[tuple[str, str, str]] = [
    ("sense_lag", "bias_arrhenius", SEPARATING),
    ("warmup", "aging", PAPER),
    ("bias_arrhenius", "aging", SEPARATING),
    ("output_stage", "pickoff_gap", PAPER),
    ("hysteresis", "bias_arrhenius", SEPARATING),
    ("sf_asymmetry", "sf_mode_split", PAPER),
    ("flicker", "warmup", PAPER),
    ("table_wobble", "bias_arrhenius", PAPER),
    ("mount_slip", "sf_asymmetry", PAPER),
    ("gradient_stress", "sense_lag", SEPARATING),
    ("pickoff_gap", "sf_mode_split", SEPARATING),
    ("warmup", "sense_lag", PAPER),
]


@dataclass(frozen=True)
class Case:
    """One recording of the matrix: procedure, plant parts with magnitudes, seed, rate, DUT."""

    name: str
    procedure: str
    parts: dict = field(default_factory=dict)
    seed: int = 1
    rate_hz: int = 10
    sf_mv_per_dps: float = 24.0

    @property
    def truth(self) -> frozenset[str]:
        return truth_of(list(self.parts))

    def sim_config(self) -> dict:
        """The sim config that makes this recording: the plant only, never ``gyro.effects``."""
        import numpy as np

        from bench.physics.model import PAPER_LIKE_D

        gyro: dict = {"plant": {"enabled": True, **{k: dict(v) for k, v in self.parts.items()}}}
        if self.sf_mv_per_dps != 24.0:
            gyro["d"] = (np.asarray(PAPER_LIKE_D) * self.sf_mv_per_dps / 24.0).tolist()
        return {"seed": self.seed, "gyro": gyro}


def magnitude(part: str, procedure: str, sf_mv_per_dps: float = 24.0) -> dict[str, float]:
    """A part's matrix magnitude on a procedure and DUT.

    The output stage is set relative to the largest output the procedure drives (its largest rate
    times the DUT's scale factor), so it compresses the top of every sweep by the same fraction and
    the paper model's R² stays above the floor, whatever the procedure's full scale.
    """
    mag = dict(MAGNITUDES[part])
    if part == "output_stage":
        scale = max(abs(d.rate_dps) for d in plan_for(procedure, 10).dwells) / 48.0 * sf_mv_per_dps / 24.0
        v0 = 2500.0
        mag = {
            "knee_mv": mag["knee_mv"] * scale,
            "soft_limit_mv": mag["soft_limit_mv"] * scale,
            "rail_high_mv": v0 + (mag["rail_high_mv"] - v0) * scale,
        }
    return mag


def cases() -> list[Case]:
    """The full matrix."""
    out: list[Case] = []
    seed = 100
    for proc in (PAPER, SEPARATING):
        for part in PARTS:
            seed += 1
            out.append(Case(f"{part} / {proc}", proc, {part: magnitude(part, proc)}, seed))
    for a, b, proc in PAIRS:
        seed += 1
        out.append(Case(f"{a} + {b} / {proc}", proc, {a: magnitude(a, proc), b: magnitude(b, proc)}, seed))
    out.append(Case("mount_slip sf / paper-2014", PAPER, {"mount_slip": {"at_h": 15.0, "sf_ppm": 300.0}}, 301))
    for part in ("warmup", "sense_lag", "output_stage", "flicker"):
        out.append(Case(f"{part} / {PAPER} @25 Hz", PAPER, {part: magnitude(part, PAPER)}, 310 + len(out), rate_hz=25))
    # other DUTs: effects proportional to k shrink with it on an 8 mV/(°/s) DUT, so its gap is narrower
    other = {
        8.0: {
            "warmup": MAGNITUDES["warmup"],
            "pickoff_gap": {"gap_rate_dps": 170.0},
            "mount_slip": MAGNITUDES["mount_slip"],
        },
        40.0: {
            "sf_asymmetry": MAGNITUDES["sf_asymmetry"],
            "bias_arrhenius": MAGNITUDES["bias_arrhenius"],
            "warmup": MAGNITUDES["warmup"],
        },
    }
    for sf, parts in other.items():
        for part, mag in parts.items():
            out.append(
                Case(f"{part} / {PAPER} / {sf:g} mV/(°/s)", PAPER, {part: dict(mag)}, 330 + len(out), sf_mv_per_dps=sf)
            )
    for i in range(40):
        proc = SEPARATING if i % 4 == 3 else PAPER
        rate = 25 if i in (5, 17) else 10
        sf = 8.0 if i == 9 else (40.0 if i == 21 else 24.0)
        tag = (" @25 Hz" if rate == 25 else "") + (f" / {sf:g} mV/(°/s)" if sf != 24.0 else "")
        out.append(Case(f"null {i} / {proc}{tag}", proc, {}, 1000 + i, rate_hz=rate, sf_mv_per_dps=sf))
    return out


QUICK = (
    "null 0 / paper-2014",
    "warmup / paper-2014",
    "sense_lag / paper-2014",
    "mount_slip / paper-2014",
    "table_wobble / paper-2014",
    "warmup + aging / paper-2014",
)


def plan_for(procedure: str, rate_hz: int):
    """The procedure, at its own or another sample rate."""
    from bench.config.procedure import compile_procedure
    from bench.core.schema import load_yaml

    path = ROOT / "procedures" / f"{procedure}.yaml"
    text = path.read_text()
    if rate_hz != 10:
        text = text.replace("sample_rate_hz: 10", f"sample_rate_hz: {rate_hz}")
    return compile_procedure(load_yaml(text, str(path)))


def recording(case: Case):
    """The case's recording, synthesized from the plant (the same physics as a dry run)."""
    from bench.config.simconfig import validate_sim_dict
    from bench.sim.synth import synthesize

    return synthesize(plan_for(case.procedure, case.rate_hz), validate_sim_dict(case.sim_config(), case.name))


def confounded_sets(result: dict) -> list[frozenset[str]]:
    """The reported confounded sets of a diagnosis JSON."""
    out = []
    for c in result.get("confounded") or []:
        names = (c.get("effects") or c.get("pair") or c.get("set") or []) if isinstance(c, dict) else c
        out.append(frozenset(str(n) for n in names))
    return out


def score(truth: frozenset[str], named: set[str] | frozenset[str], confounded: list[frozenset[str]]) -> bool:
    """Strict: named == truth; or the truth lies in reported confounded sets and nothing else is named.

    A confounded set counts only if it meets the truth (it is a statement about the truth's
    causes). Then every true effect must be named or in such a set, and every named effect must be
    true or in such a set. A null (empty truth) is right only with no finding.
    """
    named = frozenset(named)
    if not truth:
        return not named
    if named == truth:
        return True
    relevant = frozenset().union(*[c for c in confounded if c & truth]) if confounded else frozenset()
    if not relevant:
        return False
    return truth <= (named | relevant) and named <= (truth | relevant)


def effect_size(case: Case, rec) -> tuple[float, float]:
    """RMS and peak (mV) of what the plant parts add and the paper model cannot absorb.

    The same seed without the parts gives the same white noise, so the difference of the two
    recordings is the parts' contribution (with their own noise, for flicker and random walk).
    Over 10-s block means of the settled samples, the paper model (V0 + Σ d_ij·Ω^(i+1)·T^j) is
    fitted to it by least squares; the size is what is left.
    """
    if not case.parts:
        return 0.0, 0.0
    null = recording(Case(case.name + " (null)", case.procedure, {}, case.seed, case.rate_hz, case.sf_mv_per_dps))
    return unabsorbed_size(rec, null, case.rate_hz)


def unabsorbed_size(rec, null, rate_hz: int) -> tuple[float, float]:
    """RMS and peak (mV) of ``rec − null`` left by the paper model, over 10-s block means of the settled samples.

    ``null`` is the same design and seed without what is measured (so the same white noise).
    """
    import numpy as np

    keep = np.asarray(rec["in_dwell"]) > 0.5
    diff = (np.asarray(rec["gyro_mv"]) - np.asarray(null["gyro_mv"]))[keep]
    omega = np.asarray(rec["rate_cmd_dps"])[keep]
    temp = np.asarray(null["gyro_temp_c"])[keep]
    block = 10 * rate_hz
    n = len(diff) // block * block

    def means(x):
        return x[:n].reshape(-1, block).mean(1)

    cols = [np.ones(n // block)] + [means(omega ** (i + 1) * temp**j) for i in range(3) for j in range(3)]
    x = np.column_stack(cols)
    y = means(diff)
    resid = y - x @ np.linalg.lstsq(x, y, rcond=None)[0]
    return float(np.sqrt(np.mean(resid**2))), float(np.abs(resid).max())


def run_case(case: Case) -> dict:
    """Synthesize, diagnose, score one case; an exception is a wrong case that says what it was."""
    try:
        return _run_case(case)
    except Exception as exc:
        return {
            "name": case.name,
            "procedure": case.procedure,
            "truth": sorted(case.truth),
            "named": [],
            "confounded": [],
            "heldout_gain_pct": [],
            "r2": float("nan"),
            "size_rms_mv": 0.0,
            "size_peak_mv": 0.0,
            "right": False,
            "null": not case.parts,
            "unexplained": False,
            "synth_s": 0.0,
            "diagnose_s": 0.0,
            "error": f"{type(exc).__name__}: {exc}",
        }


def _run_case(case: Case) -> dict:
    """Synthesize, diagnose, score one case."""
    t0 = time.perf_counter()
    rec = recording(case)
    t_synth = time.perf_counter() - t0
    return diagnose_row(case, rec, effect_size(case, rec), t_synth)


def diagnose_row(case, rec, size: tuple[float, float], t_synth: float = 0.0) -> dict:
    """Diagnose a case's recording and score it: the matrix's row (``size``: RMS, peak left by the paper model).

    ``case`` needs ``name``, ``procedure``, ``truth`` (a null has an empty truth).
    """
    from bench.diagnosis.diagnose import diagnose_recording

    t1 = time.perf_counter()
    res = diagnose_recording(rec)["json"]
    t_diag = time.perf_counter() - t1
    findings = res.get("findings") or []
    named = [f["effect"] for f in findings]
    gains = []
    for f in findings:
        before, after = f.get("heldout_rms_before"), f.get("heldout_rms_after")
        gains.append(100.0 * (1.0 - after / before) if before else float("nan"))
    conf = confounded_sets(res)
    return {
        "name": case.name,
        "procedure": case.procedure,
        "truth": sorted(case.truth),
        "named": named,
        "confounded": [sorted(c) for c in conf],
        "heldout_gain_pct": gains,
        "r2": float(res["baseline"]["r2"]),
        "size_rms_mv": size[0],
        "size_peak_mv": size[1],
        "right": score(case.truth, set(named), conf),
        "null": not case.truth,
        "unexplained": bool((res.get("unexplained") or {}).get("present")),
        "synth_s": t_synth,
        "diagnose_s": t_diag,
    }


def table(rows: list[dict]) -> str:
    """The matrix as markdown."""
    lines = [
        "| case | truth | left by the paper model, RMS / peak (mV) | named | confounded | held-out gain "
        "| R² ok | right |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        gain = ", ".join(f"{g:.1f} %" for g in r["heldout_gain_pct"]) or "–"
        conf = "; ".join("{" + ", ".join(c) + "}" for c in r["confounded"]) or "–"
        size = f"{r['size_rms_mv']:.3f} / {r['size_peak_mv']:.2f}" if r.get("size_rms_mv") else "–"
        named = ", ".join(r["named"]) or ("error: " + r["error"] if r.get("error") else "–")
        r2_ok = "yes" if r["r2"] > R2_FLOOR else f"NO ({r['r2']:.6f})"
        lines.append(
            f"| {r['name']} | {', '.join(r['truth']) or '(null)'} | {size} | {named} | {conf} | "
            f"{gain} | {r2_ok} | {'right' if r['right'] else 'WRONG'} |"
        )
    return "\n".join(lines)


def summary(rows: list[dict], wall_s: float) -> str:
    n = len(rows)
    right = sum(r["right"] for r in rows)
    nulls = [r for r in rows if r["null"]]
    null_fp = sum(bool(r["named"]) for r in nulls)
    effects = [r for r in rows if not r["null"]]
    r2_bad = sum(not r["r2"] > R2_FLOOR for r in rows)
    goal = right >= GOAL_RIGHT * n and null_fp == 0
    return (
        f"**Score: {right}/{n} right ({100 * right / max(n, 1):.1f} %)**; effect cases "
        f"{sum(r['right'] for r in effects)}/{len(effects)}; nulls with a finding {null_fp}/{len(nulls)}; "
        f"cases with the paper model's R² ≤ {R2_FLOOR}: {r2_bad}. Goal (≥ {100 * GOAL_RIGHT:.0f} % right, "
        f"no null with a finding): **{'met' if goal else 'not met'}**. Wall time {wall_s:.0f} s; "
        f"diagnosis per case median {sorted(r['diagnose_s'] for r in rows)[n // 2]:.1f} s."
    )


def write_readme(
    text: str, path: Path = ROOT / "benchmarks" / "README.md", start: str = README_START, end: str = README_END
) -> None:
    """Replace the section of benchmarks/README.md between the markers ``start`` and ``end`` (appended the first
    time)."""
    body = path.read_text()
    block = f"{start}\n{text}\n{end}"
    if start in body and end in body:
        head, rest = body.split(start, 1)
        _, tail = rest.split(end, 1)
        body = head + block + tail
    else:
        body = body.rstrip("\n") + "\n\n" + block + "\n"
    path.write_text(body)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a small subset")
    ap.add_argument("--only", nargs="*", help="case names to run")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", help="write the rows as JSON here")
    ap.add_argument("--from-json", help="print (and --write-readme) the rows of an earlier --json run, without running")
    ap.add_argument("--write-readme", action="store_true", help="replace the matrix section of benchmarks/README.md")
    args = ap.parse_args(argv)
    todo = cases()
    if args.quick:
        todo = [c for c in todo if c.name in QUICK]
    if args.only:
        todo = [c for c in todo if c.name in set(args.only)]
    t0 = time.perf_counter()
    if args.from_json:
        saved = json.loads(Path(args.from_json).read_text())
        rows = saved["rows"] if isinstance(saved, dict) else saved
        wall = saved["wall_s"] if isinstance(saved, dict) else sum(r["synth_s"] + r["diagnose_s"] for r in rows) / 2
    else:
        rows = []
        with Pool(max(args.workers, 1)) as pool:
            for row in pool.imap(run_case, todo, chunksize=1):  # in order; progress on stderr
                rows.append(row)
                print(
                    f"[{len(rows)}/{len(todo)}] {'right' if row['right'] else 'WRONG'}  {row['name']}: "
                    f"named {row['named']}",
                    file=sys.stderr,
                    flush=True,
                )
        wall = time.perf_counter() - t0
    text = table(rows) + "\n\n" + summary(rows, wall)
    print(text)
    wrong = [r for r in rows if not r["right"]]
    if wrong:
        print("\nWrong:")
        for r in wrong:
            print(
                f"- {r['name']}: truth {r['truth'] or '(null)'}, named {r['named']}, confounded {r['confounded']}"
                + (f", error {r['error']}" if r.get("error") else "")
            )
    if args.json and not args.from_json:
        Path(args.json).write_text(json.dumps({"rows": rows, "wall_s": wall}, indent=1))
    if args.write_readme:
        stamp = time.strftime("%Y-%m-%d", time.gmtime())
        head = (
            f"## Diagnosis on the high-fidelity plant (diagnosis_matrix.py{' --quick' if args.quick else ''}, "
            f"{stamp})\n\n"
            "Recordings from `bench/physics/plant/` only (no library `apply`); full paper-size campaigns, 2 mV white "
            "noise. Truth: the library names of the plant parts (`PlantPart.truth`). Strict scoring: the named "
            "set equals the truth, or a reported confounded set holds the truth and nothing outside it is "
            "named. Held-out gain: 1 − held-out RMS after / before, per finding.\n"
        )
        write_readme(head + "\n" + text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
