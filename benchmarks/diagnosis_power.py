"""Detection power and false-positive rate of `bench diagnose` on the high-fidelity plant (not in `make test`).

For each plant part, on full paper-size campaigns: its matrix magnitude (benchmarks/diagnosis_matrix.py)
is halved down to 1/8; at each step three seeds are diagnosed. The smallest magnitude at which the
part's library name is among the findings (or in a reported confounded set) in all three is
reported. Then the null false-positive rate on N seeds. Usage: python benchmarks/diagnosis_power.py [N]

``--speed``: the time to diagnose one full paper campaign (a plant recording with a warm-up and
a sense lag), with the library's flexible forms and with only each effect's simplest form: what
the flexible forms cost.
"""

from __future__ import annotations

import importlib.util
import sys
import time
from multiprocessing import Pool
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
_spec = importlib.util.spec_from_file_location("diagnosis_matrix", ROOT / "benchmarks" / "diagnosis_matrix.py")
matrix = importlib.util.module_from_spec(_spec)
sys.modules["diagnosis_matrix"] = matrix
_spec.loader.exec_module(matrix)

SEEDS = (21, 22, 23)
FACTORS = (1.0, 0.5, 0.25, 0.125)
AMPLITUDES = {"sense_lag": (), "pickoff_gap": ()}  # shapes, not amplitudes: not scaled


def _scaled(part: str, factor: float) -> dict:
    mag = dict(matrix.MAGNITUDES[part])
    for k, v in mag.items():
        if k.endswith(("_mv", "_ppm")) or k in ("asymmetry", "mv_per_c", "mv_per_sqrt_h", "split_tc_hz_per_c"):
            mag[k] = v * factor
    return mag


def _found(args) -> tuple[str, float, int, bool]:
    part, factor, seed = args
    case = matrix.Case(f"{part} x{factor}", matrix.PAPER, {part: _scaled(part, factor)}, seed)
    row = matrix.run_case(case)
    truth = set(case.truth)
    return part, factor, seed, bool(truth & (set(row["named"]) | set().union(*map(set, row["confounded"] or [[]]))))


def _null(seed: int) -> bool:
    row = matrix.run_case(matrix.Case(f"null {seed}", matrix.PAPER, {}, seed))
    return bool(row["named"])


def speed() -> None:
    """Diagnosis time of a full campaign with all forms, and with each effect's simplest form only."""
    import dataclasses

    from bench.diagnosis.diagnose import diagnose_recording
    from bench.physics import effects

    case = matrix.Case(
        "speed", matrix.PAPER, {"warmup": matrix.MAGNITUDES["warmup"], "sense_lag": matrix.MAGNITUDES["sense_lag"]}, 7
    )
    rec = matrix.recording(case)
    full = dict(effects.EFFECTS)
    times = {}
    for label, lib in (
        ("all forms", full),
        ("simplest forms", {k: dataclasses.replace(e, forms=e.forms[:1]) for k, e in full.items()}),
    ):
        effects.EFFECTS.clear()
        effects.EFFECTS.update(lib)
        best = None
        for _ in range(2):
            t0 = time.perf_counter()
            res = diagnose_recording(rec)["json"]
            dt = time.perf_counter() - t0
            best = dt if best is None else min(best, dt)
        times[label] = (best, [f["effect"] for f in res["findings"]])
    effects.EFFECTS.clear()
    effects.EFFECTS.update(full)
    n = res["baseline"]["n_samples"]
    for label, (t, named) in times.items():
        print(f"{label}: {t:.1f} s for {n:,} settled samples (named {named})")
    print(
        f"the flexible forms cost {times['all forms'][0] - times['simplest forms'][0]:.1f} s "
        f"({times['all forms'][0] / times['simplest forms'][0]:.2f}×)"
    )


def main() -> None:
    if "--speed" in sys.argv:
        speed()
        return
    n_null = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    t0 = time.perf_counter()
    parts = [p for p in matrix.MAGNITUDES if p not in AMPLITUDES]
    jobs = [(p, f, s) for p in parts for f in FACTORS for s in SEEDS]
    with Pool(2) as pool:
        results = pool.map(_found, jobs)
        nulls = pool.map(_null, range(2000, 2000 + n_null))
    print("| plant part | smallest fraction of the matrix magnitude found (3/3 seeds) |")
    print("|---|---|")
    for part in parts:
        smallest = None
        for f in FACTORS:
            if all(ok for p, ff, _s, ok in results if p == part and ff == f):
                smallest = f
            else:
                break
        print(f"| {part} | {smallest if smallest is not None else 'not at the matrix magnitude'} |")
    fp = sum(nulls)
    print(f"\nnull recordings (paper-2014, plant network only): {fp} of {n_null} with a finding")
    print(f"wall time {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
