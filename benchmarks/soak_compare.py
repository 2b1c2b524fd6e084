"""Fixed-hour vs adaptive soak on fast, nominal and slow DUT mounts (issue 7's evidence).

Each campaign is a full dry run through the engine, drivers and run store, on a simulator whose DUT
mount has the stated thermal time constant. For each one this reports:
- the campaign duration and the `bench plan` estimate of it;
- the error of the fitted scale factor against the simulator's truth: the RMS over −20…50 °C ×
  ±48 °/s of |k_fit − k_true| / k_true, in ppm, and the same in units of the fit's own standard
  error;
- each soak's length, and how far the DUT temperature moved during the sweep that followed (a
  soak that ended early shows as drift).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MOUNTS = {"fast": 150.0, "nominal": 600.0, "slow": 2400.0}
PROCEDURES = {"fixed": "paper-2014.yaml", "adaptive": "paper-2014-adaptive.yaml"}
SEEDS = (3, 4, 5)
# The second comparison: a DUT whose sense element lags its temperature output by a minute (the
# thermal gradient a soak exists to remove), with low white noise so that systematic error shows.
LAG_CASE = {"gyro": {"noise_mv": 0.3, "effects": {"thermal_lag": {"tau_s": 60.0}}}}


def k_error_ppm(run: Path) -> tuple[float, float, float]:
    """(realised RMS error in ppm, the same in standard errors, the fit's predicted RMS error in ppm)."""
    from bench.analysis import models as M
    from bench.analysis.pipeline import analyse
    from bench.physics.model import PAPER_LIKE_D, scale_factor

    r = analyse(run)
    d, _se, cov = M.d_matrix(r.combined)
    T, Om = np.meshgrid(np.linspace(-20, 50, 15), np.concatenate([np.linspace(-48, -3, 16), np.linspace(3, 48, 16)]))
    k_fit = scale_factor(d, Om.ravel(), T.ravel())
    k_true = scale_factor(PAPER_LIKE_D, Om.ravel(), T.ravel())
    rel = (k_fit - k_true) / k_true
    # standard error of k at each grid point from the d covariance
    J = np.stack([Om.ravel() ** i * T.ravel() ** j for i in range(3) for j in range(3)], axis=1)
    se = np.sqrt(np.einsum("ij,jk,ik->i", J, cov, J))
    return (
        float(np.sqrt(np.mean(rel**2)) * 1e6),
        float(np.sqrt(np.mean(((k_fit - k_true) / se) ** 2))),
        float(np.sqrt(np.mean((se / k_true) ** 2)) * 1e6),
    )


def soak_and_drift(run: Path) -> tuple[list[float], list[float]]:
    from bench.data.recording import recording_from_store
    from bench.data.store import RunStore

    store = RunStore.open(run)
    try:
        soaks = [
            e["context"]["seconds"] / 60 for e in store.events("soak_end") if e["context"].get("seconds") is not None
        ]
        rec = recording_from_store(store)
        drift = []
        for sp in np.unique(rec["chamber_setpoint_c"]):
            sel = (rec["chamber_setpoint_c"] == sp) & (rec["in_dwell"] > 0)
            temp = rec["gyro_temp_c"][sel]
            drift.append(float(abs(np.median(temp[-3000:]) - np.median(temp[:3000]))))
    finally:
        store.close()
    return soaks, drift


def run_one(tmp: Path, mount: str, kind: str, seed: int = 3, case: str = "noise") -> dict:
    name = f"{kind}-{mount}-{case}-{seed}"
    cfg = tmp / f"{name}.yaml"
    extra = LAG_CASE if case == "lag" else {}
    cfg.write_text(yaml.safe_dump({"seed": seed, "thermal": {"die_tau_s": MOUNTS[mount]}, **extra}))
    proc = ROOT / "procedures" / PROCEDURES[kind]
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "bench.cli",
            "run",
            str(proc),
            "--sim",
            "--sim-config",
            str(cfg),
            "--runs",
            str(tmp),
            "--name",
            name,
            "--json",
        ],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    result = json.loads(out.stdout.strip().splitlines()[-1])
    plan = subprocess.run(
        [sys.executable, "-m", "bench.cli", "plan", str(proc), "--sim-config", str(cfg), "--json"],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    est = json.loads(plan.stdout)["estimated_duration_s"]
    ppm, z, se_ppm = k_error_ppm(tmp / name)
    soaks, drift = soak_and_drift(tmp / name)
    return {
        "mount": mount,
        "kind": kind,
        "seed": seed,
        "case": case,
        "hours": result["bench_time_s"] / 3600,
        "estimate_h": est / 3600,
        "k_err_ppm": ppm,
        "k_err_z": z,
        "k_se_ppm": se_ppm,
        "soak_min": soaks,
        "max_drift_c": max(drift),
    }


def compare(seeds=SEEDS) -> list[dict]:
    from concurrent.futures import ThreadPoolExecutor

    jobs = [(m, k, s, "noise") for m in MOUNTS for k in PROCEDURES for s in seeds]
    jobs += [(m, k, seeds[0], "lag") for m in MOUNTS for k in PROCEDURES]
    with tempfile.TemporaryDirectory() as d, ThreadPoolExecutor(2) as pool:
        return list(pool.map(lambda j: run_one(Path(d), *j), jobs))


def summarize(rows: list[dict]) -> dict:
    """Per mount and procedure: mean over seeds (white-noise case) and the thermal-lag case."""
    out = {}
    for m in MOUNTS:
        for k in PROCEDURES:
            noise = [r for r in rows if r["mount"] == m and r["kind"] == k and r["case"] == "noise"]
            lag = [r for r in rows if r["mount"] == m and r["kind"] == k and r["case"] == "lag"]
            out[(m, k)] = {
                "hours": float(np.mean([r["hours"] for r in noise])),
                "estimate_h": float(np.mean([r["estimate_h"] for r in noise])),
                "k_err_ppm": float(np.sqrt(np.mean([r["k_err_ppm"] ** 2 for r in noise]))),
                "k_err_z": float(np.sqrt(np.mean([r["k_err_z"] ** 2 for r in noise]))),
                "k_se_ppm": float(np.mean([r["k_se_ppm"] for r in noise])),
                "lag_k_err_ppm": lag[0]["k_err_ppm"] if lag else float("nan"),
                "soak_min": [x for r in noise for x in r["soak_min"]],
                "max_drift_c": max(r["max_drift_c"] for r in noise),
            }
    return out


def main() -> None:
    summary = summarize(compare())
    print(
        f"| mount (die τ) | soak | campaign h | estimate h | k uncertainty ppm (fit SE) | k error ppm, 2 mV noise "
        f"(RMS over {len(SEEDS)} seeds) | k error / SE | k error ppm, 1-min thermal lag, 0.3 mV noise | soaks (min) | "
        "DUT drift in sweep °C |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (m, k), r in summary.items():
        soaks = f"{min(r['soak_min']):.0f}–{max(r['soak_min']):.0f}" if r["soak_min"] else "60 (fixed)"
        print(
            f"| {m} ({MOUNTS[m]:.0f} s) | {k} | {r['hours']:.2f} | {r['estimate_h']:.2f} | "
            f"{r['k_se_ppm']:.1f} | {r['k_err_ppm']:.1f} | "
            f"{r['k_err_z']:.2f} | {r['lag_k_err_ppm']:.1f} | {soaks} | {r['max_drift_c']:.3f} |"
        )
    for m in MOUNTS:
        f, a = summary[(m, "fixed")], summary[(m, "adaptive")]
        print(
            f"{m}: adaptive saves {100 * (1 - a['hours'] / f['hours']):.1f} % of campaign time; k uncertainty "
            f"adaptive/fixed {a['k_se_ppm'] / f['k_se_ppm']:.2f}; realised error {a['k_err_ppm'] / f['k_err_ppm']:.2f} "
            f"(noise), {a['lag_k_err_ppm'] / f['lag_k_err_ppm']:.2f} (thermal lag); "
            f"estimate off by {100 * (a['estimate_h'] / a['hours'] - 1):+.1f} % (adaptive), "
            f"{100 * (f['estimate_h'] / f['hours'] - 1):+.1f} % (fixed)"
        )


if __name__ == "__main__":
    main()
