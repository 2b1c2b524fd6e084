"""Proof of `bench diagnose`: concealed effects named first, pairs, confounding, nulls, the model round trip.

Recordings are full paper-size campaigns synthesized in-process from the simulator's own physics
(bench/synth.py: the same models the doubles use, without the wire), with one or two effects of
the library switched on at magnitudes where the paper-model fit still looks excellent. The
round-trip test goes through the real engine, drivers and run store.
"""

from __future__ import annotations

import json
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
import yaml

from bench.diagnosis import diagnose_path, diagnose_recording
from bench.procedure import load_procedure
from bench.recording import write_csv
from bench.simconfig import sim_config_from_dict
from bench.synth import synthesize
from tests.conftest import bench_cmd

ROOT = Path(__file__).resolve().parents[1]
PAPER = "paper-2014"
SEPARATING = "paper-2014-separating"

# effect → (procedure, parameters). White noise is 2 mV per sample; every magnitude here is a
# fraction of it, and the paper-model fit stays above R² = 0.9999 with dwell residuals < 1 % of reading.
CONCEALED = {
    "bias_temperature": (SEPARATING, {"b1_mv_per_c": 0.01}),
    "warmup_transient": (PAPER, {"amplitude_mv": 1.0, "tau_s": 200.0}),
    "thermal_lag": (SEPARATING, {"tau_s": 300.0}),
    "temperature_rate_bias": (SEPARATING, {"coeff_mv_per_c_per_min": 2.0}),
    "sf_asymmetry": (PAPER, {"asymmetry": 1e-3}),
    "saturation": (PAPER, {"rail_mv": 1600.0, "sharpness": 8.0}),
    "bias_instability": (PAPER, {"sigma_mv": 0.4, "tau_s": 40.0}),
    "time_drift": (SEPARATING, {"bias_mv_per_h": 0.01}),
    "thermal_hysteresis": (SEPARATING, {"bias_mv": 0.2}),
    "rate_high_order": (PAPER, {"c3": 1e-7}),
    "temperature_high_order": (PAPER, {"e3": 1e-7}),
}

PAIRS = {
    ("warmup_transient", "bias_instability"): SEPARATING,
    ("bias_temperature", "sf_asymmetry"): SEPARATING,
    ("saturation", "time_drift"): SEPARATING,
}

# correlated noise hides a small transient: in the pair the warm-up is twice as large (still concealed)
PAIR_OVERRIDES = {"warmup_transient": {"amplitude_mv": 2.0}}

NULL_SEEDS = range(100, 120)


@lru_cache(maxsize=None)
def _plan(name: str):
    return load_procedure(ROOT / "procedures" / f"{name}.yaml")


def recording(procedure: str, effects: dict, seed: int = 7):
    return synthesize(_plan(procedure), sim_config_from_dict({"seed": seed, "gyro": {"effects": effects}}))


@lru_cache(maxsize=None)
def diagnosed(procedure: str, effects_json: str, seed: int = 7) -> dict:
    return diagnose_recording(recording(procedure, json.loads(effects_json), seed))["json"]


def _concealed(result: dict) -> None:
    b = result["baseline"]
    assert b["r2"] > 0.9999, b["r2"]
    assert b["max_residual_percent_of_reading"] < 1.0, b["max_residual_percent_of_reading"]


@pytest.mark.slow
@pytest.mark.parametrize("effect", sorted(CONCEALED))
def test_concealed_effect_is_named_first_and_improves_heldout(effect):
    procedure, params = CONCEALED[effect]
    res = diagnosed(procedure, json.dumps({effect: params}))
    _concealed(res)
    assert res["mismatch"] is True
    assert res["findings"], res["located"][:3]
    top = res["findings"][0]
    assert top["effect"] == effect, [f["effect"] for f in res["findings"]]
    assert top["heldout_rms_after"] < top["heldout_rms_before"]
    assert top["rms_after"] < top["rms_before"]
    assert top["delta_bic"] < -10
    assert top["physics"]
    # the fitted amplitude recovers the truth within 4 standard errors where both exist
    for name, true in params.items():
        p = top["params"].get(name)
        if p is not None and p.get("se") and name not in ("rail_mv", "sharpness"):
            assert abs(p["value"] - true) < 4 * p["se"] + 0.15 * abs(true), (name, p, true)


@pytest.mark.slow
@pytest.mark.parametrize("pair", sorted(PAIRS))
def test_two_concealed_effects_are_both_named(pair):
    effects = {e: dict(CONCEALED[e][1], **PAIR_OVERRIDES.get(e, {})) for e in pair}
    res = diagnosed(PAIRS[pair], json.dumps(effects))
    _concealed(res)
    names = [f["effect"] for f in res["findings"]]
    assert set(names[:2]) == set(pair), names
    for f in res["findings"][:2]:
        assert f["heldout_rms_after"] < f["heldout_rms_before"]


@pytest.mark.slow
def test_null_recordings_report_no_mismatch_in_at_least_19_of_20():
    false_positives = []
    for seed in NULL_SEEDS:
        res = diagnosed(PAPER, "{}", seed)
        if res["mismatch"]:
            false_positives.append((seed, [f["effect"] for f in res["findings"]], res["unexplained"]["where"]))
        else:
            assert res["findings"] == [] and res["confounded"] == []
    assert len(false_positives) <= 1, false_positives


@pytest.mark.slow
def test_time_drift_on_a_monotonic_campaign_is_confounded_with_temperature():
    res = diagnosed(PAPER, json.dumps({"time_drift": {"bias_mv_per_h": 0.01}}))
    assert res["mismatch"]
    pair = sorted(res["confounded"][0])
    assert pair == ["bias_temperature", "time_drift"], res["confounded"]
    change = res["separating_changes"][0]["procedure_change"]
    assert "non-monotonic" in change
    # the proposed change works: on the separating procedure the drift is named and not confounded
    sep = diagnosed(SEPARATING, json.dumps({"time_drift": {"bias_mv_per_h": 0.01}}))
    assert sep["findings"][0]["effect"] == "time_drift" and sep["confounded"] == []


def test_a_mismatch_outside_the_library_is_located_and_nothing_is_claimed():
    """A resonance at one rate: no effect of the library has that shape."""
    rec = recording(PAPER, {}, seed=5)
    rec.columns["gyro_mv"] = rec["gyro_mv"] + 0.6 * (rec["rate_cmd_dps"] == 21)
    res = diagnose_recording(rec)["json"]
    assert res["mismatch"] is True
    assert res["findings"] == []
    where = res["unexplained"]["where"]
    assert where and where[0]["variable"] == "rate" and "+21" in where[0]["where"]
    assert where[0]["size_mv"] == pytest.approx(0.6, abs=0.1)


@pytest.mark.slow
def test_json_contract_and_cli_outputs(tmp_path):
    rec = recording(PAPER, {"warmup_transient": CONCEALED["warmup_transient"][1]})
    csv = tmp_path / "rec.csv.gz"
    write_csv(rec, csv)
    out = tmp_path / "d.json"
    proc = subprocess.run([sys.executable, "-m", "bench.cli", "diagnose", str(csv), "--json", str(out),
                           "--save-model", str(tmp_path / "aug.yaml"), "--report", str(tmp_path / "rep")],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert set(data) >= {"mismatch", "baseline", "findings", "confounded", "unexplained"}
    f = data["findings"][0]
    assert set(f) >= {"effect", "where", "located", "physics", "params", "rms_before", "rms_after",
                      "heldout_rms_before", "heldout_rms_after", "delta_bic"}
    assert f["effect"] == "warmup_transient"
    assert f["params"]["tau_s"]["unit"] == "s" and f["params"]["amplitude_mv"]["unit"] == "mV"
    gains = [x["heldout_rms_before"] - x["heldout_rms_after"] for x in data["findings"]]
    assert gains == sorted(gains, reverse=True)
    # the human output says what the JSON says
    assert "warmup_transient" in proc.stdout and "MISMATCH" in proc.stdout
    md = (tmp_path / "rep" / "diagnosis.md").read_text()
    assert "warmup_transient" in md and "figures/diagnosis_overlay.png" in md
    assert (tmp_path / "rep" / "figures" / "diagnosis_residual_warmup_transient.png").stat().st_size > 5000
    cfg = yaml.safe_load((tmp_path / "aug.yaml").read_text())
    assert cfg["gyro"]["effects"]["warmup_transient"]["tau_s"] == pytest.approx(200, rel=0.2)
    # the calibration report's diagnosis section says what the terminal and diagnosis.md say
    rep = subprocess.run([sys.executable, "-m", "bench.cli", "report", str(csv), "-o", str(tmp_path / "cal"), "--diagnose"],
                         capture_output=True, text=True, cwd=ROOT)
    assert rep.returncode == 0, rep.stderr
    from bench.diagnosis.summary import markdown

    section = markdown(data)
    assert section in (tmp_path / "cal" / "report.md").read_text()
    assert section in md
    assert "Mismatch diagnosis" in (tmp_path / "cal" / "report.html").read_text()
    # the contract example in docs/effects.md names only keys the tool writes
    text = (ROOT / "docs" / "effects.md").read_text()
    example = json.loads(text.split("```json\n", 1)[1].split("```", 1)[0])
    assert set(example) <= set(data)
    assert set(example["baseline"]) <= set(data["baseline"])
    assert set(example["findings"][0]) <= set(f)
    assert set(example["findings"][0]["params"]["tau_s"]) <= set(f["params"]["tau_s"])


def test_null_json_says_no_mismatch(tmp_path):
    res = diagnosed(PAPER, "{}", NULL_SEEDS[0])
    assert res["mismatch"] is False and res["findings"] == [] and res["unexplained"]["where"] == []


@pytest.mark.slow
def test_diagnosing_against_the_augmented_model_finds_nothing_more(tmp_path):
    """--model: the baseline includes the given sim model's physics, so the effect is not reported again."""
    effects = {"sf_asymmetry": CONCEALED["sf_asymmetry"][1]}
    rec = recording(PAPER, effects)
    model = tmp_path / "m.yaml"
    model.write_text(yaml.safe_dump({"gyro": {"effects": effects}}))
    csv = tmp_path / "r.csv"
    write_csv(rec, csv)
    res = diagnose_path(csv, model=model)["json"]
    assert res["mismatch"] is False, [f["effect"] for f in res["findings"]]
    assert "sf_asymmetry" in res["baseline"]["model"]


ROUND_TRIP = """\
procedure: round-trip
sample_rate_hz: 10
dut: {channels: [1]}
table: {acceleration_dps2: 20}
chamber: {tolerance_c: 0.5, reach_timeout: 2 h}
temperatures_c: [0, 40, 20]
soak: {mode: fixed, duration: 10 min}
sweep:
  rates_dps: {range: {start: -40, stop: 40, step: 10}}
  settle: 10 s
  dwell: 90 s
after_sweep: {stand: 20 min}
"""


def _dwell_means(run: Path) -> np.ndarray:
    from bench.analysis.dwells import dwells_from_store
    from bench.store import RunStore

    store = RunStore.open(run)
    try:
        return np.array([d.mean_mv for d in dwells_from_store(store)])
    finally:
        store.close()


@pytest.mark.slow
def test_saved_model_reproduces_the_recording_through_the_real_bench(tmp_path):
    """Record through engine + drivers with an effect, diagnose, save the model, re-run with it."""
    proc = tmp_path / "rt.yaml"
    proc.write_text(ROUND_TRIP)
    truth = tmp_path / "truth.yaml"
    truth.write_text(yaml.safe_dump({"seed": 11, "gyro": {"effects": {"warmup_transient": {"amplitude_mv": 4.0, "tau_s": 150.0}}}}))
    runs = tmp_path / "runs"

    def run(name: str, sim_config: Path, seed: int) -> Path:
        p = subprocess.run(bench_cmd() + ["run", str(proc), "--sim", "--sim-config", str(sim_config), "--runs", str(runs),
                                        "--name", name, "--seed", str(seed), "--quiet"], capture_output=True, text=True)
        assert p.returncode == 0, p.stderr + p.stdout
        return runs / name

    original = run("original", truth, 11)
    aug = tmp_path / "aug.yaml"
    p = subprocess.run(bench_cmd() + ["diagnose", str(original), "--save-model", str(aug), "--json", str(tmp_path / "d.json")],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    found = json.loads((tmp_path / "d.json").read_text())
    assert found["findings"][0]["effect"] == "warmup_transient"
    cfg = yaml.safe_load(aug.read_text())
    baseline_only = tmp_path / "base.yaml"
    baseline_only.write_text(yaml.safe_dump({**cfg, "gyro": {k: v for k, v in cfg["gyro"].items() if k != "effects"}}))
    reproduced = run("reproduced", aug, 12)
    plain = run("plain", baseline_only, 12)
    a, b, c = _dwell_means(original), _dwell_means(reproduced), _dwell_means(plain)
    assert len(a) == len(b) == len(c) == 27
    miss_aug = np.sqrt(np.mean((a - b) ** 2))
    miss_plain = np.sqrt(np.mean((a - c) ** 2))
    noise = np.sqrt(2) * 2.0 / np.sqrt(900)  # two independent 90-s dwell means at 2 mV white noise
    assert miss_aug < 2.0 * noise, (miss_aug, noise)
    assert miss_plain > 2.5 * miss_aug, (miss_plain, miss_aug)
    # and the reproduction, diagnosed in turn, shows the same effect with compatible parameters
    again = diagnose_path(reproduced)["json"]["findings"][0]
    first = found["findings"][0]["params"]["amplitude_mv"]
    assert again["effect"] == "warmup_transient"
    assert abs(again["params"]["amplitude_mv"]["value"] - first["value"]) < 4 * first["se"] + 0.5
