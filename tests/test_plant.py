"""The high-fidelity DUT plant (bench/physics/plant/): each part alone does what its physics says.

The plant is driven exactly as in a dry run: a chamber ``ThermalPlant`` on its grid, the table's
dynamics, and the DAQ's ``DutModel`` (with its 14-bit ADC) sampled in blocks.
"""

from __future__ import annotations

import math
import subprocess

import allantools
import numpy as np
import pytest
from conftest import ROOT, bench_cmd
from scipy.optimize import curve_fit

from bench.config.simconfig import load_sim_config, sim_config_from_dict
from bench.core.errors import InputError
from bench.physics.model import PAPER_LIKE_D, AdcSpec, TableDynamics, ThermalPlant, scale_factor
from bench.physics.plant import PARTS, truth_of
from drivers.daq.sim import dut_model_from_config

ADC = AdcSpec()
EFFECT_NAMES = {
    "bias_temperature",
    "warmup_transient",
    "thermal_lag",
    "temperature_rate_bias",
    "sf_asymmetry",
    "saturation",
    "bias_instability",
    "time_drift",
    "thermal_hysteresis",
    "rate_high_order",
    "temperature_high_order",
    "table_periodic",
    "step_change",
}


class World:
    """A chamber, a table and the DAQ's two DUTs, stepped like the simulated bench."""

    def __init__(self, plant: dict | None, seed: int = 1, noise_mv: float = 0.3, d=None):
        gyro = {"noise_mv": noise_mv, "plant": plant}
        if d is not None:
            gyro["d"] = d
        self.cfg = sim_config_from_dict(
            {"seed": seed, "gyro": gyro, "table": {"rate_noise_dps": 0.0}, "daq": {"temp_noise_c": 0.0}}
        )
        self.thermal = ThermalPlant(self.cfg.thermal)
        self.table = TableDynamics(self.cfg.table)
        self.model = dut_model_from_config(self.cfg, self.thermal, self.table, np.random.default_rng(seed))
        self.t = 0.0

    def wait(self, seconds: float) -> None:
        end = self.t + seconds
        while self.t < end:
            self.t = min(self.t + 1800.0, end)
            self.thermal.advance_to(self.t)

    def record(self, seconds: float, rate_hz: float = 10.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Times, channel-1 output (mV, through the ADC) and its temperature reading (°C)."""
        times = self.t + np.arange(int(seconds * rate_hz)) / rate_hz
        mv, temp = [], []
        for start in range(0, len(times), 20000):
            raw, _power, _clip = self.model.sample(times[start : start + 20000], 1.0 / rate_hz)
            mv.append(ADC.to_mv(raw[:, 0]))
            temp.append(self.model.sensor.to_c(ADC.to_mv(raw[:, 1])))
        self.t = float(times[-1]) + 1.0 / rate_hz
        return times, np.concatenate(mv), np.concatenate(temp)

    def spin(self, rate: float) -> None:
        self.table.command(self.t, rate, 100.0)
        self.wait(abs(rate) / 100.0 + 1.0)


def _powered(plant: dict | None, **kw) -> World:
    w = World(plant, **kw)
    w.wait(600)
    w.model.set_power(w.t, True, False)
    return w


def test_plant_is_off_by_default_and_configured_parts_are_on():
    assert not load_sim_config(None).plant.enabled
    assert all(ch.plant is None for ch in World(None).model.channels)
    cfg = sim_config_from_dict({"gyro": {"plant": {"warmup": {"electrical_mv": 3.0}}}})
    assert cfg.plant.enabled and set(cfg.plant.parts) == {"warmup"}
    assert cfg.plant.parts["warmup"]["drive_tau_s"] == PARTS["warmup"].defaults()["drive_tau_s"]
    # the stored form (run-store manifest, resume) gives the same plant back
    again = sim_config_from_dict(cfg.to_dict())
    assert again.plant == cfg.plant


def test_every_part_has_physics_units_and_a_truth_in_the_vocabulary():
    for part in PARTS.values():
        assert part.physics.endswith(".") and part.why
        assert part.truth and part.truth <= EFFECT_NAMES, part.name
        assert all(p.unit and p.min <= p.default <= p.max for p in part.params), part.name
    assert truth_of(["warmup", "mount_slip"]) == {"warmup_transient", "step_change"}


def test_config_errors_name_the_key_and_the_range(tmp_path):
    f = tmp_path / "sim.yaml"
    f.write_text("gyro:\n  plant:\n    sense_lag: {tau_s: 1.0e9}\n")
    with pytest.raises(InputError) as exc:
        load_sim_config(f)
    text = str(exc.value)
    assert "gyro.plant.sense_lag.tau_s" in text and "1e+05" in text.replace("100000.0", "1e+05")
    assert "sim.yaml:3:" in text
    f.write_text("gyro:\n  plant:\n    warmup: {electrical_ms: 1}\n")
    with pytest.raises(InputError) as exc:
        load_sim_config(f)
    assert "electrical_ms" in str(exc.value) and "electrical_tau_s" in str(exc.value)
    f.write_text("gyro:\n  plant:\n    output_stage: {knee_mv: 2000, soft_limit_mv: 1500}\n")
    with pytest.raises(InputError) as exc:
        load_sim_config(f)
    assert "gyro.plant.output_stage.knee_mv" in str(exc.value) and "soft_limit_mv" in str(exc.value)


@pytest.mark.parametrize("part", sorted(PARTS))
@pytest.mark.slow
def test_each_part_alone_changes_the_recording(part):
    """Same seed, same schedule: only the part differs, and the recording differs."""
    params = {
        "flicker": {"sigma_mv": 1.0},
        "random_walk": {"mv_per_sqrt_h": 20.0},
        "output_stage": {"knee_mv": 300.0, "soft_limit_mv": 900.0},
        "mount_slip": {"at_h": 1.0, "bias_mv": 5.0},
        "bias_arrhenius": {"amplitude_mv": 2.0},
        "hysteresis": {"bias_mv": 2.0},
        "aging": {"bias_mv": 2.0, "tau_s": 600.0},
        "sf_asymmetry": {"asymmetry": 0.01},
        "table_wobble": {"once_mv": 2.0},
    }
    out = []
    for plant in ({"enabled": True}, {part: params.get(part, PARTS[part].defaults())}):
        w = _powered(plant, seed=4)  # powered at 10 min: the warm-up is recorded
        w.thermal.setpoint_c = 45.0
        w.spin(30.0)
        a = w.record(2 * 3600)[1]
        w.thermal.setpoint_c = 15.0  # a reversal: both branches, and cooling gradients
        out.append(np.concatenate([a, w.record(2 * 3600)[1]]))
    diff = np.abs((out[1] - out[0]).reshape(-1, 10).mean(1))
    assert diff.max() > 0.5, f"{part} changed the output by at most {diff.max():.3f} mV"


def test_sense_element_lags_the_sensor_after_a_temperature_step():
    lag = _powered({"sense_lag": {"tau_s": 900.0}})
    tied = _powered({"enabled": True})
    for w in (lag, tied):
        w.wait(3 * 3600)
        w.thermal.setpoint_c = 40.0
        w.spin(40.0)
    t, v_lag, temp = lag.record(1200)
    _, v_tied, temp_tied = tied.record(1200)
    net = lag.model.channels[0].plant.network.at(t)
    die, sense = net[:, 1], net[:, 2]
    np.testing.assert_allclose(temp, temp_tied, atol=0.3)  # the sensor node; the sense mass loads it a little
    assert (die - sense).max() > 2.0  # the sense element is minutes behind while the die heats
    # the recording shows k(Ω, T_sense)·Ω, where the tied DUT shows k(Ω, T_die)·Ω
    die_tied = tied.model.channels[0].plant.network.at(t)[:, 1]
    expected = (
        scale_factor(PAPER_LIKE_D, np.full(len(t), 40.0), sense)
        - scale_factor(PAPER_LIKE_D, np.full(len(t), 40.0), die_tied)
    ) * 40.0
    late = slice(3000, 3000 + 9000)  # after the table has settled

    def blocks(x):
        return x[late].reshape(-1, 100).mean(1)

    np.testing.assert_allclose(blocks(v_lag - v_tied), blocks(expected), atol=0.1)
    lag.wait(4 * 3600)
    net = lag.model.channels[0].plant.network.at(np.array([lag.t]))
    assert abs(net[0, 1] - net[0, 2]) < 0.01  # in steady state no gradient is left


def test_self_heating_enters_at_power_on():
    w = World({"network": {"self_heating_c": 2.0}})
    w.wait(4 * 3600)
    before = w.model.channels[0].plant.network.at(np.array([w.t]))[0, 1]
    w.model.set_power(w.t, True, False)
    w.wait(4 * 3600)
    after = w.model.channels[0].plant.network.at(np.array([w.t]))[0, 1]
    assert after - before == pytest.approx(2.0, abs=0.02)


def test_warmup_needs_two_exponentials():
    w = _powered(
        {"warmup": {"electrical_mv": 6.0, "electrical_tau_s": 40.0, "drive_mv": 4.0, "drive_tau_s": 600.0}},
        noise_mv=0.5,
    )
    w.wait(3 * 3600)  # the die settles: the transient is the warm-up's alone
    w.model.set_power(w.t, False, False)
    w.wait(3 * 3600)
    w.model.set_power(w.t, True, False)
    t, v, _ = w.record(3600)
    tp = t - t[0]

    def one(x, a, tau, c):
        return a * np.exp(-x / tau) + c

    def two(x, a1, t1, a2, t2, c):
        return a1 * np.exp(-x / t1) + a2 * np.exp(-x / t2) + c

    p1, _ = curve_fit(one, tp, v, p0=(8, 200, 2500), maxfev=20000)
    p2, _ = curve_fit(two, tp, v, p0=(5, 20, 5, 1000, 2500), maxfev=20000)
    rss1 = np.sum((v - one(tp, *p1)) ** 2)
    rss2 = np.sum((v - two(tp, *p2)) ** 2)
    f_stat = (rss1 - rss2) / 2 / (rss2 / (len(v) - 5))
    assert f_stat > 100  # a single exponential leaves a systematic residual far above the noise
    taus = sorted([p2[1], p2[3]])
    assert taus[0] == pytest.approx(40.0, rel=0.25) and taus[1] == pytest.approx(600.0, rel=0.25)


def test_output_stage_compresses_softly_then_clips_at_the_rails():
    plant = {"output_stage": {"knee_mv": 400.0, "soft_limit_mv": 1000.0, "rail_low_mv": 1700.0, "rail_high_mv": 3300.0}}
    out = {}
    for rate in (10.0, 30.0, 40.0, -45.0):
        w = _powered(plant, noise_mv=0.0)
        w.wait(3 * 3600)
        w.spin(rate)
        _, v, temp = w.record(30)
        out[rate] = v.mean()
        linear = 2500 + float(scale_factor(PAPER_LIKE_D, np.array([rate]), np.array([temp.mean()]))[0] * rate)
        out[f"linear {rate}"] = linear
    k = PAPER_LIKE_D[0, 0]
    assert out[10.0] == pytest.approx(out["linear 10.0"], abs=0.1)  # inside the knee: untouched
    assert 2500 + 400 < out[30.0] < out["linear 30.0"] - 20  # compressed, still rising
    assert out[40.0] == pytest.approx(3300.0, abs=0.5)  # hard upper rail
    assert out[-45.0] == pytest.approx(1700.0, abs=0.5)  # hard lower rail
    assert k * 40 + 2500 > 3300


def _allan_slope(x: np.ndarray, rate: float, taus: np.ndarray) -> tuple[np.ndarray, float]:
    t_out, adev, _, _ = allantools.oadev(x, rate=rate, data_type="freq", taus=taus)
    return adev, float(np.polyfit(np.log10(t_out), np.log10(adev), 1)[0])


def test_flicker_is_one_over_f_over_three_decades():
    w = _powered({"flicker": {"sigma_mv": 0.5, "tau_min_s": 0.3, "tau_max_s": 3e4}}, noise_mv=0.0)
    # sample the plant's own process (before the ADC's 0.3 mV steps) at 10 Hz for 12 hours
    bank = w.model.channels[0].plant.flicker
    x = np.concatenate([bank.sample(w.t + s + np.arange(36000) / 10.0) for s in range(0, 12 * 3600, 3600)])
    taus = np.geomspace(1.0, 1000.0, 13)
    adev, slope = _allan_slope(x, 10.0, taus)
    assert abs(slope) < 0.12  # flicker: a flat Allan deviation (PSD ∝ 1/f)
    assert np.median(adev) == pytest.approx(0.5, rel=0.3)
    white = np.random.default_rng(0).normal(0, 1, len(x))
    assert _allan_slope(white, 10.0, taus)[1] == pytest.approx(-0.5, abs=0.08)  # the test can tell


def test_random_walk_has_allan_slope_plus_half():
    w = _powered({"random_walk": {"mv_per_sqrt_h": 30.0}}, noise_mv=0.0)
    walk = w.model.channels[0].plant.walk
    x = np.concatenate([walk.sample(w.t + s + np.arange(36000) / 10.0) for s in range(0, 8 * 3600, 3600)])
    _, slope = _allan_slope(x, 10.0, np.geomspace(10.0, 1000.0, 9))
    assert slope == pytest.approx(0.5, abs=0.1)


def test_aging_is_logarithmic_in_campaign_time():
    w = _powered({"aging": {"bias_mv": 2.0, "tau_s": 3600.0}})
    means = []
    for _ in range(4):
        _, v, _ = w.record(600)
        means.append((w.t - 300.0, v.mean()))
        w.wait(3 * 3600)
    t = np.array([m[0] for m in means])
    v = np.array([m[1] for m in means])
    law = 2.0 * np.log1p(t / 3600.0)
    assert np.ptp(v - law) < 0.1 and np.ptp(v) > 2.0  # follows the log law, not a line
    assert not np.allclose(np.diff(v) / np.diff(t), np.diff(v)[0] / np.diff(t)[0], rtol=0.2)


def test_table_wobble_is_periodic_in_table_angle():
    w = _powered({"table_wobble": {"once_mv": 2.0, "twice_mv": 1.0}}, noise_mv=0.3)
    w.wait(3 * 3600)
    w.spin(6.0)  # one revolution per minute
    _t, v, _ = w.record(1200)
    spec = np.abs(np.fft.rfft(v - v.mean()))
    f = np.fft.rfftfreq(len(v), 0.1)
    once, twice = np.argmin(np.abs(f - 6.0 / 360)), np.argmin(np.abs(f - 12.0 / 360))
    assert spec[once] > 20 * np.median(spec) and spec[twice] > 10 * np.median(spec)
    assert spec[once] / spec[twice] == pytest.approx(2.0, rel=0.15)


def test_mount_slip_steps_at_its_campaign_time():
    w = _powered({"mount_slip": {"at_h": 2.0, "bias_mv": 3.0}})
    w.wait(2 * 3600 - 600 - w.t)
    t, v, _ = w.record(1200)
    before, after = v[t < 2 * 3600 - 5].mean(), v[t > 2 * 3600 + 5].mean()
    assert after - before == pytest.approx(3.0, abs=0.1)
    step = np.argmax(np.abs(np.diff(np.convolve(v, np.ones(50) / 50, "valid"))))
    assert abs(t[step + 25] - 2 * 3600) < 10


@pytest.mark.slow
def test_hysteresis_offset_grows_with_the_size_of_the_step():
    """Heat to 20 °C, or overshoot and cool back to it by 1, 3 or 20 °C: offsets that grow and saturate."""
    plant = {"hysteresis": {"bias_mv": 2.0, "width_c": 3.0}}
    offsets = {}
    for step in (0.0, 1.0, 3.0, 20.0):
        w = _powered(plant)
        for setpoint in (0.0, 20.0 + step, 20.0):  # a cold start, then heat, then cool by ``step``
            w.thermal.setpoint_c = setpoint
            w.wait(5 * 3600)
        offsets[step] = w.record(300)[1].mean()
    sizes = [offsets[s] - offsets[0.0] for s in (1.0, 3.0, 20.0)]
    # play operators of widths 1.5, 3 and 6 °C: −2·bias·mean(min(Δ/w, 2)/2·…) → −0.78, −2.33, −4.0 mV
    np.testing.assert_allclose(sizes, [-0.78, -2.33, -4.0], atol=0.1)


def test_gradient_stress_shows_only_while_the_dut_heats():
    w = _powered({"gradient_stress": {"mv_per_c": 5.0}})
    ref = _powered({"enabled": True})
    out = []
    for x in (w, ref):
        x.wait(4 * 3600)
        steady = x.record(300)[1].mean()
        x.thermal.setpoint_c = 45.0
        x.wait(300)
        out.append((steady, x.record(300)[1].mean()))
        x.wait(5 * 3600)
        out[-1] += (x.record(300)[1].mean(),)
    ramp_shift = out[0][1] - out[1][1]
    settled_shift = out[0][2] - out[1][2]
    assert abs(ramp_shift - (out[0][0] - out[1][0])) > 1.0  # the chamber ramp stresses the package
    assert abs(settled_shift - (out[0][0] - out[1][0])) < 0.05  # and it relaxes once the gradient is gone


@pytest.mark.slow
def test_rate_and_temperature_laws_go_beyond_the_paper_model():
    """The gap law leaves Ω⁴, Ω⁶… in k beyond the quadratic; the mode-split law leaves T³… beyond T²."""
    rates = np.array([r for r in np.arange(-48.0, 49.0, 6.0) if r])
    w = _powered({"pickoff_gap": {"gap_rate_dps": 150.0}}, noise_mv=0.2)
    w.wait(4 * 3600)
    k_meas, temps = [], []
    for r in rates:
        w.spin(r)
        _, v, temp = w.record(60)
        k_meas.append((v.mean() - 2500.0) / r)
        temps.append(temp.mean())
    k_meas = np.array(k_meas)
    want = scale_factor(PAPER_LIKE_D, rates, np.array(temps)) / (1 - (rates / 150.0) ** 2)
    resid = k_meas - np.polyval(np.polyfit(rates, k_meas, 2), rates)
    resid_want = want - np.polyval(np.polyfit(rates, want, 2), rates)
    assert np.abs(resid_want).max() > 0.03  # mV/(°/s): what the quadratic k cannot follow
    np.testing.assert_allclose(resid, resid_want, atol=0.005)

    k_t, temps = [], []
    for setpoint in np.arange(-20.0, 51.0, 10.0):
        w = _powered({"sf_mode_split": {"split_hz": 100.0, "split_tc_hz_per_c": 1.0}}, noise_mv=0.2)
        w.thermal.setpoint_c = setpoint
        w.wait(4 * 3600)
        w.spin(30.0)
        _, v, temp = w.record(60)
        k_t.append((v.mean() - 2500.0) / 30.0)
        temps.append(temp.mean())
    temps, k_t = np.array(temps), np.array(k_t)
    want = scale_factor(PAPER_LIKE_D, np.full(len(temps), 30.0), temps) * 100.0 / (100.0 + (temps - 25.0))
    resid = k_t - np.polyval(np.polyfit(temps, k_t, 2), temps)
    resid_want = want - np.polyval(np.polyfit(temps, want, 2), temps)
    assert np.abs(resid_want).max() > 0.1
    np.testing.assert_allclose(resid, resid_want, atol=0.01)


def test_asymmetry_and_arrhenius_bias():
    w_pos, w_neg = _powered({"sf_asymmetry": {"asymmetry": 0.01}}), _powered({"sf_asymmetry": {"asymmetry": 0.01}})
    for w, r in ((w_pos, 30.0), (w_neg, -30.0)):
        w.wait(3 * 3600)
        w.spin(r)
    kp = (w_pos.record(60)[1].mean() - 2500) / 30.0
    kn = (w_neg.record(60)[1].mean() - 2500) / -30.0
    paper = (
        scale_factor(PAPER_LIKE_D, np.array([30.0]), np.array([26.5]))
        - scale_factor(PAPER_LIKE_D, np.array([-30.0]), np.array([26.5]))
    )[0] / 24.0
    assert (kp - kn) / kp - paper == pytest.approx(0.01 * math.tanh(15.0), rel=0.05)
    bias = {}
    for temp in (-20.0, 25.0, 50.0):
        w = _powered(
            {"bias_arrhenius": {"amplitude_mv": 2.0, "activation_ev": 0.3}, "network": {"self_heating_c": 0.0}}
        )
        w.thermal.setpoint_c = temp
        w.wait(5 * 3600)
        bias[temp] = w.record(60)[1].mean() - 2500
    e = 0.3 / 8.617333262e-5
    for temp in (-20.0, 50.0):
        want = 2.0 * (math.exp(e * (1 / 298.15 - 1 / (temp + 273.15))) - 1)
        assert bias[temp] - bias[25.0] == pytest.approx(want, abs=0.1)


@pytest.mark.slow
def test_dry_run_through_the_drivers_equals_synthesis(tmp_path):
    """`bench run --sim --sim-config` uses the plant, and gives what synthesize gives, within noise."""
    from bench.config.procedure import load_procedure
    from bench.data.recording import read_csv as load_recording
    from bench.sim.synth import synthesize

    sim = tmp_path / "plant.yaml"
    sim.write_text(
        "seed: 5\ngyro:\n  plant:\n    warmup: {electrical_mv: 30.0, electrical_tau_s: 60, drive_mv: 0}\n"
        "    sense_lag: {tau_s: 300}\n    output_stage: {knee_mv: 500, soft_limit_mv: 900}\n"
    )
    runs = tmp_path / "runs"
    out = subprocess.run(
        bench_cmd()
        + [
            "run",
            str(ROOT / "procedures/smoke.yaml"),
            "--sim",
            "--sim-config",
            str(sim),
            "--runs",
            str(runs),
            "--name",
            "p",
            "--json",
        ],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    csv = tmp_path / "rec.csv"
    out = subprocess.run(bench_cmd() + ["export", str(runs / "p"), "--csv", str(csv)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    real = load_recording(csv)
    synth = synthesize(load_procedure(ROOT / "procedures/smoke.yaml"), load_sim_config(sim))
    plain = synthesize(load_procedure(ROOT / "procedures/smoke.yaml"), load_sim_config(None))

    def dwell_means(rec):
        keep = rec["in_dwell"] > 0.5
        steps = rec["step"][keep]
        return {int(s): rec["gyro_mv"][keep][steps == s].mean() for s in np.unique(steps)}

    a, b, c = dwell_means(real), dwell_means(synth), dwell_means(plain)
    assert a.keys() == b.keys()
    diff = np.array([a[k] - b[k] for k in a])
    plant_effect = np.array([b[k] - c[k] for k in b])
    assert np.abs(plant_effect).max() > 20.0  # the plant shapes these dwells (compression, warm-up)
    assert np.abs(diff).max() < 2.0, diff  # drivers and synthesis agree within noise and timing jitter


def test_docs_describe_every_part_and_their_example_validates(tmp_path):
    import re

    text = (ROOT / "docs" / "effects.md").read_text()
    section = text[text.index("## The high-fidelity plant") :]
    for part in PARTS.values():
        assert f"`{part.name}`" in section
        for p in part.params:
            assert f"`{p.name}` {p.unit}, {p.default:g} ({p.min:g} … {p.max:g})" in section, (part.name, p.name)
    example = re.findall(r"```yaml\n(.*?)```", section, re.S)[0]
    f = tmp_path / "plant.yaml"
    f.write_text(example)
    assert set(load_sim_config(f).plant.parts) == {"sense_lag", "warmup"}


def test_plant_noise_does_not_depend_on_how_samples_are_requested():
    """The DAQ asks in blocks that depend on its polling; the plant's noise must not."""
    plant = {"flicker": {"sigma_mv": 0.5}, "random_walk": {"mv_per_sqrt_h": 5.0}}
    times = 600.0 + np.arange(6000) / 10.0
    outs = []
    for cuts in ([6000], [1, 999, 2500, 6000], [3000, 3001, 6000]):
        w = _powered(plant, seed=9)
        ch = w.model.channels[0].plant
        parts, start = [], 0
        for end in cuts:
            parts.append(ch.flicker.sample(times[start:end]) + ch.walk.sample(times[start:end]))
            start = end
        outs.append(np.concatenate(parts))
    np.testing.assert_allclose(outs[1], outs[0], atol=1e-9)
    np.testing.assert_allclose(outs[2], outs[0], atol=1e-9)


@pytest.mark.slow
def test_thermal_network_does_not_depend_on_how_often_it_is_polled():
    plant = {"sense_lag": {"tau_s": 600.0}, "hysteresis": {"bias_mv": 1.0}}
    coarse, fine = _powered(plant), _powered(plant)
    for w, chunk in ((coarse, 1800.0), (fine, 7.3)):
        w.thermal.setpoint_c = 40.0
        end = w.t + 3 * 3600
        while w.t < end:
            w.t = min(w.t + chunk, end)
            w.thermal.advance_to(w.t)
    times = np.linspace(700.0, coarse.t - 10, 500)
    np.testing.assert_allclose(
        coarse.model.channels[0].plant.network.at(times), fine.model.channels[0].plant.network.at(times), atol=1e-9
    )
