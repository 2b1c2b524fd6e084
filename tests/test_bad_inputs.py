"""The bad-input corpus (tests/bad_inputs/) through the command line, and property tests of the readers.

Every file is refused with exit code 2, an error naming the file (and line where there is one) and
what is allowed, and nothing is written: no run directory, no output file. Together with the
in-code procedure cases of test_procedures.py this is the corpus the reliability issue asks for.
"""

from __future__ import annotations

import gzip
import re
import subprocess
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.errors import InputError
from bench.procedure import compile_procedure
from bench.recording import read_csv
from bench.schema import load_yaml
from tests.conftest import ROOT, bench_cmd
from tests.test_procedures import BAD_PROCEDURES

CORPUS = ROOT / "tests" / "bad_inputs"
SMOKE = ROOT / "procedures" / "smoke.yaml"

# where the error must point: file name plus the line for the cases that have one
LINES = {
    "proc_unsafe_temperature.yaml": 2, "proc_rate_beyond_table.yaml": 4, "proc_tab_indent.yaml": 3,
    "proc_rate_not_number.yaml": 5, "proc_negative_settle.yaml": 4, "proc_unknown_unit.yaml": 4,
    "proc_rate_zero_hz.yaml": 5, "proc_bad_interlock_action.yaml": 5, "proc_python_tag.yaml": 1,
    "proc_temperatures_string.yaml": 2,
    "bench_port_out_of_range.yaml": 1, "bench_unknown_key.yaml": 1, "bench_map_outside.yaml": 1,
    "bench_safe_setpoint_hot.yaml": 1, "bench_watchdog_too_short.yaml": 2, "bench_bad_parity.yaml": 1, "bench_yaml_tag.yaml": 2,
    "sim_unknown_effect.yaml": 3, "sim_negative_noise.yaml": 1, "sim_bad_matrix.yaml": 1,
    "rec_misordered.csv": 1, "rec_non_numeric.csv": 52, "rec_nan.csv": 52, "rec_inf.csv": 52,
    "rec_time_backwards.csv": 52, "rec_wrong_field_count.csv": 52, "rec_empty.csv": 1, "rec_header_only.csv": 2,
    "rec_missing_column.csv": 1, "rec_duplicate_column.csv": 1, "sum_bad_direction.csv": 3, "sum_non_numeric.csv": 3,
}


def commands(path: Path, tmp: Path) -> list[tuple[list[str], list[Path]]]:
    """The commands that must refuse ``path``, each with the outputs it must not create."""
    name = path.name
    runs = tmp / "runs"
    out = tmp / "out.json"
    if name.startswith("proc_"):
        return [(["plan", str(path)], []), (["run", str(path), "--sim", "--runs", str(runs)], [runs])]
    if name.startswith("bench_"):
        return [(["check", str(path)], []), (["plan", str(SMOKE), "--bench", str(path)], []),
                (["run", str(SMOKE), "--bench", str(path), "--runs", str(runs)], [runs])]
    if name.startswith("sim_"):
        return [(["run", str(SMOKE), "--sim", "--sim-config", str(path), "--runs", str(runs)], [runs]),
                (["diagnose", str(CORPUS / "rec_nan.csv"), "--model", str(path), "--json", str(out)], [out])]
    if name.startswith("rec_"):
        return [(["fit", str(path), "--json", str(out)], [out]),
                (["diagnose", str(path), "--json", str(out), "--save-model", str(tmp / "m.yaml")], [out, tmp / "m.yaml"])]
    if name.startswith("sum_"):
        return [(["fit", str(path), "--json", str(out)], [out])]
    raise AssertionError(f"no command for corpus file {name}")


CORPUS_FILES = sorted(p for p in CORPUS.iterdir() if p.is_file() and p.name != "README.md")


def test_the_corpus_is_at_least_forty_inputs():
    assert len(CORPUS_FILES) + len(BAD_PROCEDURES) >= 40
    kinds = {p.name.split("_")[0] for p in CORPUS_FILES}
    assert kinds == {"proc", "bench", "sim", "rec", "sum"}


def _cli(args: list[str], capsys) -> tuple[int, str]:
    """The command line in-process (the same main() as the `bench` script, without an interpreter start)."""
    from bench.cli import console, main

    width = console.width
    console.width = 400  # keep the error on one line for matching
    try:
        rc = main(args)
    finally:
        console.width = width
    out = capsys.readouterr()
    return rc, out.err + out.out


@pytest.mark.parametrize("path", CORPUS_FILES, ids=lambda p: p.name)
def test_corpus_file_is_refused_with_the_place_exit_2_and_nothing_written(path, tmp_path, capsys):
    for args, outputs in commands(path, tmp_path):
        rc, err = _cli(args, capsys)
        assert rc == 2, (args, err)
        assert path.name in err.replace("\n", ""), (args, err)
        assert "allowed" in err, err
        if path.name in LINES and args[0] in ("plan", "check", "fit") and args[1] == str(path):
            assert re.search(rf"{re.escape(path.name)}:{LINES[path.name]}\b", err.replace("\n", "")), err
        for o in outputs:
            assert not o.exists(), f"{args[0]} wrote {o} for a bad input"
        assert "Traceback" not in err


@pytest.mark.parametrize("kind", ["procedure", "recording"])
def test_huge_inputs_are_refused_before_they_are_read(tmp_path, kind, capsys):
    if kind == "procedure":
        f = tmp_path / "huge.yaml"
        f.write_text("procedure: x\n" + "# padding\n" * 200_000)
        args = ["plan", str(f)]
    else:
        f = tmp_path / "huge.csv"
        with open(f, "wb") as fh:  # a sparse file: its size is what is checked, not its bytes
            fh.truncate(3_000_000_000)
        args = ["fit", str(f)]
    rc, err = _cli(args, capsys)
    assert rc == 2, err
    assert "at most" in err and f.name in err


def test_a_gzip_bomb_is_refused_without_expanding_it(tmp_path, monkeypatch):
    """The decompressed size is bounded while reading (the limit is lowered here to keep the test small)."""
    import bench.recording as R

    monkeypatch.setattr(R, "MAX_BYTES", 1_000_000)
    f = tmp_path / "bomb.csv.gz"
    with gzip.open(f, "wb") as fh:
        fh.write(b"0" * 20_000_000)
    assert f.stat().st_size < 100_000
    with pytest.raises(InputError) as exc:
        read_csv(f)
    assert "once decompressed" in str(exc.value) and "bomb.csv.gz" in str(exc.value)


def test_run_names_that_are_paths_are_refused(tmp_path):
    for name in ("../escape", "a/b", ".hidden", "x..y"):
        r = subprocess.run(bench_cmd() + ["run", str(SMOKE), "--sim", "--runs", str(tmp_path / "runs"), "--name", name],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and "--name" in r.stderr, (name, r.stderr)
    assert not (tmp_path / "runs").exists() and not (tmp_path / "escape").exists()


def test_save_model_cannot_overwrite_its_input(tmp_path):
    f = tmp_path / "r.csv"
    f.write_text((CORPUS / "rec_nan.csv").read_text())
    r = subprocess.run(bench_cmd() + ["diagnose", str(f), "--save-model", str(f)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "overwrite" in r.stderr
    assert f.read_text() == (CORPUS / "rec_nan.csv").read_text()


# --- property tests: no input makes the readers crash with anything but an InputError ---------------

yaml_text = st.one_of(
    st.text(max_size=400),
    st.lists(st.sampled_from(["procedure: x\n", "temperatures_c: [25, 30]\n", "soak: {duration: 1 min}\n",
                              "sweep: {rates_dps: [1, -1], dwell: 1 min}\n", "  - 3\n", "sweep:\n", "  dwell: 5\n",
                              "stages: [{temperature_c: 20}]\n", "&a [*a]\n", "!!binary x\n", "{", "]\n", ": :\n",
                              "rates_dps: {range: {start: 0, stop: 9, step: 0.0001}}\n", "\t\n", "soak: {mode: adaptive}\n"]),
             max_size=8).map("".join),
)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(yaml_text)
def test_procedure_loader_never_crashes(text):
    try:
        compile_procedure(load_yaml(text, "h.yaml"))
    except InputError:
        pass


csv_cell = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=6),
                     st.integers(-10, 10).map(str))
csv_text = st.tuples(
    st.sampled_from(["time_s,chamber_setpoint_c,chamber_temp_c,rate_cmd_dps,gyro_mv,gyro_temp_c",
                     "time_s,chamber_setpoint_c,chamber_temp_c,rate_cmd_dps,gyro_mv,gyro_temp_c,dut,in_dwell",
                     "time_s,gyro_mv", "", "time_s,chamber_setpoint_c,chamber_temp_c,rate_cmd_dps,gyro_mv,gyro_temp_c,dut,dut"]),
    st.lists(st.lists(csv_cell, min_size=0, max_size=9).map(",".join), max_size=12),
).map(lambda hb: hb[0] + "\n" + "\n".join(hb[1]))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(csv_text, st.booleans())
def test_recording_reader_never_crashes(tmp_path, text, gz):
    f = tmp_path / ("h.csv.gz" if gz else "h.csv")
    data = text.encode("utf-8", "surrogatepass") if not gz else gzip.compress(text.encode("utf-8", "surrogatepass"))
    f.write_bytes(data)
    try:
        read_csv(f)
    except InputError:
        pass
