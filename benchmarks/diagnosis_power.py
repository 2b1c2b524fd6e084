"""Detection power and false-positive rate of `bench diagnose` (not part of `make test`).

For each effect of the library, on full paper-size campaigns: the magnitude is stepped down by
halves from the proof suite's value; at each step three seeds are diagnosed. The smallest
magnitude at which the effect is named first in all three is reported, with the effect's size
relative to the white noise (2 mV per sample): its peak and its RMS over the settled samples.
Then the null false-positive rate on N seeds. Usage: python benchmarks/diagnosis_power.py [N]
"""

from __future__ import annotations

import json
import sys
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.test_diagnosis import CONCEALED  # noqa: E402  (one table of proof magnitudes)

SEEDS = (21, 22, 23)
FACTORS = (1.0, 0.5, 0.25, 0.125)
WHITE_MV = 2.0


def _scaled(effect: str, params: dict, factor: float) -> dict:
    if effect == "saturation":  # the rail moves out: compression at full scale scales by ~factor
        return {"rail_mv": params["rail_mv"] / factor ** (1 / params["sharpness"]), "sharpness": params["sharpness"]}
    if effect == "warmup_transient":
        return {"amplitude_mv": params["amplitude_mv"] * factor, "tau_s": params["tau_s"]}
    if effect == "bias_instability":
        return {"sigma_mv": params["sigma_mv"] * factor, "tau_s": params["tau_s"]}
    return {k: v * factor for k, v in params.items()}


def _size(procedure: str, effect: str, params: dict) -> tuple[float, float]:
    """Peak and RMS of the effect's contribution over settled samples, relative to white noise."""
    from bench.physics import GyroContext, GyroParams, gyro_mean_mv
    from bench.diagnosis.data import prepare
    from tests.test_diagnosis import recording

    if effect == "bias_instability":
        return params["sigma_mv"] / WHITE_MV, params["sigma_mv"] / WHITE_MV
    data = prepare(recording(procedure, {}, SEEDS[0]))
    ctx = GyroContext(t_s=data.t, omega_dps=data.omega, temp_c=data.temp, since_power_s=data.since_power,
                      dtemp_dt_c_per_s=data.dtdt, heating_branch=data.branch)
    delta = gyro_mean_mv(GyroParams(effects={effect: params}), ctx) - gyro_mean_mv(GyroParams(), ctx)
    return float(np.max(np.abs(delta)) / WHITE_MV), float(np.sqrt(np.mean(delta**2)) / WHITE_MV)


def _named_first(args) -> tuple[str, float, int, bool]:
    effect, factor, seed = args
    from bench.diagnosis import diagnose_recording
    from tests.test_diagnosis import recording

    procedure, params = CONCEALED[effect]
    res = diagnose_recording(recording(procedure, {effect: _scaled(effect, params, factor)}, seed))["json"]
    ok = bool(res["findings"]) and res["findings"][0]["effect"] == effect
    return effect, factor, seed, ok


def _null(seed: int) -> bool:
    from bench.diagnosis import diagnose_recording
    from tests.test_diagnosis import PAPER, recording

    return bool(diagnose_recording(recording(PAPER, {}, seed))["json"]["mismatch"])


def main() -> None:
    n_null = int(sys.argv[1]) if len(sys.argv) > 1 else 40
    t0 = time.perf_counter()
    jobs = [(e, f, s) for e in CONCEALED for f in FACTORS for s in SEEDS]
    with Pool(2) as pool:
        results = pool.map(_named_first, jobs)
        nulls = pool.map(_null, range(1000, 1000 + n_null))
    rows = []
    for effect in CONCEALED:
        procedure, params = CONCEALED[effect]
        smallest = None
        for f in FACTORS:
            if all(ok for e, ff, _s, ok in results if e == effect and ff == f):
                smallest = f
            else:
                break
        if smallest is None:
            rows.append((effect, procedure, "not at the proof magnitude", "", ""))
            continue
        p = _scaled(effect, params, smallest)
        peak, rms = _size(procedure, effect, p)
        rows.append((effect, procedure, json.dumps({k: float(f"{v:.3g}") for k, v in p.items()}), f"{peak:.3f}", f"{rms:.4f}"))
    print("| effect | procedure | smallest magnitude named first (3/3 seeds) | peak / σ | RMS / σ |")
    print("|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")
    fp = sum(nulls)
    print(f"\nnull recordings (paper-2014, full size): {fp} of {n_null} reported a mismatch "
          f"(false-positive rate {fp / n_null:.1%})")
    print(f"wall time {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
