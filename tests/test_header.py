"""Firmware-ready output: scale_factor.h compiles with gcc -Wall -Werror -std=c99, its sf_rate_dps inverts the
fitted model within 1e-4 °/s (double) and 1e-2 °/s (float) over the calibrated range, its coefficients are the
fit's, and a fit that lacks the data gives exit 2 and no header."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from bench.analysis import models as M
from bench.analysis.pipeline import analyse
from tests.conftest import bench_cmd

PROC = """procedure: header-test
temperatures_c: [-20, 5, 30, 50]
soak: {duration: 40 min}
sweep:
  rates_dps: [-48, -30, -12, 0, 12, 30, 48]
  settle: 10 s
  dwell: 40 s
"""

CC = shutil.which("gcc") or shutil.which("cc")
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler on this machine (CI installs gcc)")

DRIVER = r"""
#include <stdio.h>
#include "scale_factor.h"
int main(void)
{
    double v, t;
    while (scanf("%lf %lf", &v, &t) == 2)
        printf("%.12f %.9f\n", sf_rate_dps(v, t), (double)sf_rate_dps_f((float)v, (float)t));
    return 0;
}
"""


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from bench.config.procedure import load_procedure
    from bench.config.simconfig import load_sim_config
    from bench.data.recording import write_csv
    from bench.sim.synth import synthesize

    d = tmp_path_factory.mktemp("header")
    (d / "p.yaml").write_text(PROC)
    write_csv(synthesize(load_procedure(d / "p.yaml"), load_sim_config(None), seed=11), d / "rec.csv.gz")
    return d / "rec.csv.gz"


def _run(*args):
    return subprocess.run(bench_cmd() + list(args), capture_output=True, text=True, timeout=120)


def test_the_header_model_is_the_fitted_model(recording):
    """The header's V(Ω, T) reproduces the combined fit at every dwell (its residuals), and the valid range is
    the calibrated one."""
    from reports.header import firmware_model

    r = analyse(recording)
    m = firmware_model(r)
    tab = M.DwellTable.from_stats(r.dwells)
    assert np.allclose(tab.v - m.voltage(tab.rate, tab.temp), r.combined.residuals, atol=1e-9, rtol=0)
    assert m.rate_range_dps == (-48.0, 48.0)
    assert m.t_range_c == (pytest.approx(tab.temp.min()), pytest.approx(tab.temp.max()))


@pytest.mark.slow
@needs_cc
def test_the_header_compiles_and_inverts_the_model_in_double_and_float(tmp_path, recording):
    from reports.header import firmware_model

    out = _run(
        "fit",
        str(recording),
        "--header",
        str(tmp_path / "scale_factor.h"),
        "--serial",
        "G100-0042 */ x",
        "--coefficients",
        str(tmp_path / "sf.json"),
    )
    assert out.returncode == 0, out.stderr
    header = (tmp_path / "scale_factor.h").read_text(encoding="ascii")
    for needed in (
        "static const double GYRO_SF_D[3][3]",
        "static const float GYRO_SF_D_F[3][3]",
        "GYRO_SF_T_MIN_C",
        "GYRO_SF_RATE_MAX_DPS",
        "GYRO_SF_CAL_DATE",
        "GYRO_SF_DUT_SERIAL",
        "Model form: V = B0",
    ):
        assert needed in header
    (tmp_path / "main.c").write_text(DRIVER)
    exe = tmp_path / "inv"
    cc = subprocess.run(
        [CC, "-Wall", "-Werror", "-std=c99", "-o", str(exe), str(tmp_path / "main.c"), "-lm"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert cc.returncode == 0, cc.stderr
    # a second unit that includes the header and uses nothing of it: still no warning (static inline, no unused data)
    (tmp_path / "other.c").write_text('#include "scale_factor.h"\nint other(void);\nint other(void) { return 0; }\n')
    cc = subprocess.run(
        [CC, "-Wall", "-Werror", "-std=c99", "-c", "-o", str(tmp_path / "other.o"), str(tmp_path / "other.c")],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert cc.returncode == 0, cc.stderr

    m = firmware_model(analyse(recording))
    tt, ww = np.meshgrid(np.linspace(*m.t_range_c, 9), np.linspace(*m.rate_range_dps, 41))
    v = m.voltage(ww.ravel(), tt.ravel())
    stdin = "".join(f"{a:.12f} {b:.9f}\n" for a, b in zip(v, tt.ravel(), strict=True))
    res = subprocess.run([str(exe)], input=stdin, capture_output=True, text=True, timeout=60)
    got = np.array([[float(x) for x in line.split()] for line in res.stdout.splitlines()])
    assert got.shape == (v.size, 2)
    err_double, err_float = np.abs(got[:, 0] - ww.ravel()), np.abs(got[:, 1] - ww.ravel())
    assert err_double.max() < 1e-4, err_double.max()
    assert err_float.max() < 1e-2, err_float.max()
    print(f"max inversion error: double {err_double.max():.2e} °/s, float {err_float.max():.2e} °/s")
    # the cubic terms matter: a linear inversion alone would miss by more than the double tolerance
    k0 = m.d[0] @ np.stack([np.ones(tt.size), tt.ravel(), tt.ravel() ** 2])
    linear = (v - m.bias @ np.stack([np.ones(tt.size), tt.ravel(), tt.ravel() ** 2])) / k0
    assert np.abs(linear - ww.ravel()).max() > 100 * 1e-4

    coeffs = json.loads((tmp_path / "sf.json").read_text())
    assert np.allclose(coeffs["d"]["values"], m.d, rtol=1e-15) and coeffs["d"]["units"][0][0] == "mV/(°/s)"
    assert coeffs["bias"]["units"] == ["mV", "mV/°C", "mV/°C²"] and coeffs["dut_serial"] == "G100-0042 */ x"
    assert coeffs["valid_range"]["rate_dps"] == {"min": -48.0, "max": 48.0}
    # the header's numbers are the JSON's
    row0 = re.search(r"GYRO_SF_D\[3\]\[3\] = \{\s*\{([^}]*)\}", header).group(1)
    assert np.allclose([float(x) for x in row0.split(",")], m.d[0], rtol=1e-16, atol=0)


@pytest.mark.slow
def test_a_fit_that_lacks_data_exits_2_and_writes_no_header(tmp_path, recording):
    rec = tmp_path / "two.csv"
    from bench.config.procedure import load_procedure
    from bench.config.simconfig import load_sim_config
    from bench.data.recording import write_csv
    from bench.sim.synth import synthesize

    (tmp_path / "p.yaml").write_text(PROC.replace("[-20, 5, 30, 50]", "[0, 40]").replace("40 min", "5 min"))
    write_csv(synthesize(load_procedure(tmp_path / "p.yaml"), load_sim_config(None), seed=2), rec)
    outs = [tmp_path / "sf.h", tmp_path / "fit.json", tmp_path / "c.json"]
    out = _run("fit", str(rec), "--header", str(outs[0]), "--json", str(outs[1]), "--coefficients", str(outs[2]))
    assert out.returncode == 2 and "--header" in out.stderr and "3 temperatures" in out.stderr, out.stderr
    assert not any(p.exists() for p in outs)
    out = _run("fit", str(rec), "--coefficients", str(outs[2]))
    assert out.returncode == 2 and not outs[2].exists()
    # the report still renders (nothing for firmware) and says why; an earlier report's header does not linger
    rep = tmp_path / "rep"
    assert _run("report", str(recording), "-o", str(rep)).returncode == 0 and (rep / "scale_factor.h").exists()
    out = _run("report", str(rec), "-o", str(rep))
    assert out.returncode == 0, out.stderr
    assert not (rep / "scale_factor.h").exists() and not (rep / "scale_factor.json").exists()
    assert "No firmware export" in (rep / "report.md").read_text()


@pytest.mark.slow
def test_a_serial_that_contradicts_the_run_is_refused_and_the_recorded_one_is_reported(tmp_path):
    from tests.conftest import ROOT

    proc = tmp_path / "sn.yaml"
    proc.write_text(
        (ROOT / "procedures" / "smoke.yaml")
        .read_text()
        .replace("channels: [1]", "channels: [{channel: 1, serial: SN-0042}]")
    )
    assert _run("run", str(proc), "--sim", "--runs", str(tmp_path), "--name", "r", "--quiet").returncode == 0
    out = _run("fit", str(tmp_path / "r"), "--serial", "SN-9999", "--json", str(tmp_path / "fit.json"))
    assert out.returncode == 2 and "--serial" in out.stderr and "SN-0042" in out.stderr, out.stderr
    assert not (tmp_path / "fit.json").exists()
    out = _run("report", str(tmp_path / "r"), "-o", str(tmp_path / "rep"), "--operator", "A. Tester")
    assert out.returncode == 0, out.stderr
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "| DUT | channel 1, serial SN-0042 |" in md and "| Operator | A. Tester |" in md
    assert json.loads((tmp_path / "rep" / "fit.json").read_text())["run"]["operator"] == "A. Tester"


def _dead_recording(tmp_path):
    from bench.config.procedure import load_procedure
    from bench.config.simconfig import sim_config_from_dict
    from bench.data.recording import write_csv
    from bench.sim.synth import synthesize

    (tmp_path / "p.yaml").write_text(PROC.replace("[-20, 5, 30, 50]", "[0, 20, 40]").replace("40 min", "5 min"))
    rec = tmp_path / "dead.csv"
    dead = {"gyro": {"d": [[0, 0, 0], [0, 0, 0], [0, 0, 0]], "noise_mv": 0}}
    write_csv(synthesize(load_procedure(tmp_path / "p.yaml"), sim_config_from_dict(dead), seed=3), rec)
    return rec


def test_a_dead_gyros_scale_factor_is_refused_for_firmware_but_a_live_ones_is_not(tmp_path, recording):
    from bench.core.errors import InputError
    from reports.header import c_header_text, coefficients_json_text, firmware_refusal

    dead = analyse(_dead_recording(tmp_path))
    for text in (c_header_text, coefficients_json_text):
        with pytest.raises(InputError, match="not distinguishable from zero"):
            text(dead)
    assert firmware_refusal(analyse(recording)) is None


@pytest.mark.slow
def test_a_dead_gyro_gets_no_header_and_the_report_says_why(tmp_path):
    """A zero scale factor (dead rate output) fits k0 ≈ 0 ± noise: `--header`/`--coefficients` exit 2 and write
    nothing (the header would compute w = dv / ~0); `bench report` writes no firmware files and says why."""
    rec = _dead_recording(tmp_path)
    outs = [tmp_path / "h.h", tmp_path / "f.json", tmp_path / "c.json"]
    out = _run("fit", str(rec), "--header", str(outs[0]), "--json", str(outs[1]))
    assert out.returncode == 2 and "k0 =" in out.stderr and "standard errors" in out.stderr, out.stderr
    out = _run("fit", str(rec), "--coefficients", str(outs[2]))
    assert out.returncode == 2, out.stderr
    assert not any(p.exists() for p in outs)
    rep = tmp_path / "rep"
    out = _run("report", str(rec), "-o", str(rep))
    assert out.returncode == 0, out.stderr
    assert not (rep / "scale_factor.h").exists() and not (rep / "scale_factor.json").exists()
    assert "not distinguishable from zero" in (rep / "report.md").read_text()
