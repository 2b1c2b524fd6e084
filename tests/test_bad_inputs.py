"""The bad-input corpus (tests/bad_inputs/) through the command line, and property tests of the readers.

Every file is refused with exit code 2, an error naming the file (and line where there is one) and
what is allowed, and nothing is written: no run directory, no output file. Together with the
in-code procedure cases of test_procedures.py this is the corpus the reliability issue asks for.
"""

from __future__ import annotations

import contextlib
import gzip
import json
import math
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.config.procedure import compile_procedure
from bench.core.errors import InputError
from bench.core.schema import load_yaml
from bench.data.recording import read_csv
from tests.conftest import ROOT, bench_cmd, store_query
from tests.test_procedures import BAD_PROCEDURES

CORPUS = ROOT / "tests" / "bad_inputs"
SMOKE = ROOT / "procedures" / "smoke.yaml"

# where the error must point: file name plus the line for the cases that have one
LINES = {
    "proc_unsafe_temperature.yaml": 2,
    "proc_rate_beyond_table.yaml": 4,
    "proc_tab_indent.yaml": 3,
    "proc_rate_not_number.yaml": 5,
    "proc_negative_settle.yaml": 4,
    "proc_unknown_unit.yaml": 4,
    "proc_rate_zero_hz.yaml": 5,
    "proc_bad_interlock_action.yaml": 5,
    "proc_python_tag.yaml": 1,
    "proc_temperatures_string.yaml": 2,
    "bench_port_out_of_range.yaml": 1,
    "bench_unknown_key.yaml": 1,
    "bench_map_outside.yaml": 1,
    "bench_safe_setpoint_hot.yaml": 1,
    "bench_watchdog_too_short.yaml": 2,
    "bench_bad_parity.yaml": 1,
    "bench_yaml_tag.yaml": 2,
    "sim_unknown_effect.yaml": 3,
    "sim_negative_noise.yaml": 1,
    "sim_bad_matrix.yaml": 1,
    "rec_misordered.csv": 1,
    "rec_non_numeric.csv": 52,
    "rec_nan.csv": 52,
    "rec_inf.csv": 52,
    "rec_time_backwards.csv": 52,
    "rec_wrong_field_count.csv": 52,
    "rec_empty.csv": 1,
    "rec_header_only.csv": 2,
    "rec_missing_column.csv": 1,
    "rec_duplicate_column.csv": 1,
    "sum_bad_direction.csv": 3,
    "sum_non_numeric.csv": 3,
    "proc_base60_rate.yaml": 4,
    "proc_400_digit_number.yaml": 4,
    "proc_huge_range.yaml": 2,
    "proc_dwell_too_long.yaml": 4,
    "proc_campaign_too_long.yaml": 2,
    "proc_rate_unreachable.yaml": 2,
    "proc_dwell_too_many_samples.yaml": 5,
    "sim_tau_zero.yaml": 3,
    "sim_rail_zero.yaml": 3,
    "sim_negative_seed.yaml": 1,
    "rec_1e308.csv": 52,
    "rec_absurd_finite.csv": 52,
    "rec_nan_dut.csv": 52,
    "rec_dut_seventeen.csv": 52,
    "sum_absurd_value.csv": 3,
    "sum_infinity.csv": 3,
    "proc_duplicate_channel.yaml": 5,
    "proc_hex_rate.yaml": 4,
    "proc_underscore_number.yaml": 4,
    "proc_hex_temperature.yaml": 2,
    "bench_inverted_limits.yaml": 4,
    "rec_unknown_column.csv": 1,
}


def commands(path: Path, tmp: Path) -> list[tuple[list[str], list[Path]]]:
    """The commands that must refuse ``path``, each with the outputs it must not create."""
    name = path.name
    runs = tmp / "runs"
    out = tmp / "out.json"
    if name.startswith("proc_"):
        return [(["plan", str(path)], []), (["run", str(path), "--sim", "--runs", str(runs)], [runs])]
    if name.startswith("bench_"):
        return [
            (["check", str(path)], []),
            (["plan", str(SMOKE), "--bench", str(path)], []),
            (["run", str(SMOKE), "--bench", str(path), "--runs", str(runs)], [runs]),
        ]
    if name.startswith("sim_"):
        return [
            (["run", str(SMOKE), "--sim", "--sim-config", str(path), "--runs", str(runs)], [runs]),
            (["diagnose", str(CORPUS / "rec_nan.csv"), "--model", str(path), "--json", str(out)], [out]),
        ]
    report, header = tmp / "report", tmp / "sf.h"
    if name.startswith("rec_"):
        return [
            (["fit", str(path), "--json", str(out), "--header", str(header)], [out, header]),
            (["report", str(path), "-o", str(report)], [report]),
            (["diagnose", str(path), "--json", str(out), "--save-model", str(tmp / "m.yaml")], [out, tmp / "m.yaml"]),
        ]
    if name.startswith("sum_"):
        return [
            (["fit", str(path), "--json", str(out), "--header", str(header)], [out, header]),
            (["report", str(path), "-o", str(report)], [report]),
        ]
    raise AssertionError(f"no command for corpus file {name}")


CORPUS_FILES = sorted(p for p in CORPUS.iterdir() if p.is_file() and p.name != "README.md")


CORPUS_STORES = sorted(p for p in CORPUS.iterdir() if p.is_dir() and p.name.startswith("store_"))


def test_the_corpus_is_at_least_forty_inputs():
    assert len(CORPUS_FILES) + len(BAD_PROCEDURES) >= 40
    kinds = {p.name.split("_")[0] for p in CORPUS_FILES}
    assert kinds == {"proc", "bench", "sim", "rec", "sum"}
    assert {p.name for p in CORPUS_STORES} >= {
        "store_empty",
        "store_garbage",
        "store_truncated",
        "store_corrupt",
        "store_not_a_run",
    }


def call_cli(args: list[str], capsys) -> tuple[int, str]:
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
@pytest.mark.slow
def test_corpus_file_is_refused_with_the_place_exit_2_and_nothing_written(path, tmp_path, capsys):
    for args, outputs in commands(path, tmp_path):
        rc, err = call_cli(args, capsys)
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
    rc, err = call_cli(args, capsys)
    assert rc == 2, err
    assert "at most" in err and f.name in err


def test_a_gzip_bomb_is_refused_without_expanding_it(tmp_path, monkeypatch):
    """The decompressed size is bounded while reading (the limit is lowered here to keep the test small)."""
    import bench.data.recording as R

    monkeypatch.setattr(R, "MAX_BYTES", 1_000_000)
    f = tmp_path / "bomb.csv.gz"
    with gzip.open(f, "wb") as fh:
        fh.write(b"0" * 20_000_000)
    assert f.stat().st_size < 100_000
    with pytest.raises(InputError) as exc:
        read_csv(f)
    assert "once decompressed" in str(exc.value) and "bomb.csv.gz" in str(exc.value)


@pytest.mark.slow
def test_run_names_that_are_paths_are_refused(tmp_path):
    for name in ("../escape", "a/b", ".hidden", "x..y"):
        r = subprocess.run(
            bench_cmd() + ["run", str(SMOKE), "--sim", "--runs", str(tmp_path / "runs"), "--name", name],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 2 and "--name" in r.stderr, (name, r.stderr)
    assert not (tmp_path / "runs").exists() and not (tmp_path / "escape").exists()


@pytest.mark.slow
def test_save_model_cannot_overwrite_its_input(tmp_path):
    f = tmp_path / "r.csv"
    f.write_text((CORPUS / "rec_nan.csv").read_text())
    r = subprocess.run(
        bench_cmd() + ["diagnose", str(f), "--save-model", str(f)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2 and "overwrite" in r.stderr
    assert f.read_text() == (CORPUS / "rec_nan.csv").read_text()


# --- property tests: no input makes the readers crash with anything but an InputError ---------------

yaml_text = st.one_of(
    st.text(max_size=400),
    st.lists(
        st.sampled_from(
            [
                "procedure: x\n",
                "temperatures_c: [25, 30]\n",
                "soak: {duration: 1 min}\n",
                "sweep: {rates_dps: [1, -1], dwell: 1 min}\n",
                "  - 3\n",
                "sweep:\n",
                "  dwell: 5\n",
                "stages: [{temperature_c: 20}]\n",
                "&a [*a]\n",
                "!!binary x\n",
                "{",
                "]\n",
                ": :\n",
                "rates_dps: {range: {start: 0, stop: 9, step: 0.0001}}\n",
                "\t\n",
                "soak: {mode: adaptive}\n",
            ]
        ),
        max_size=8,
    ).map("".join),
)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(yaml_text)
def test_procedure_loader_never_crashes(text):
    with contextlib.suppress(InputError):
        compile_procedure(load_yaml(text, "h.yaml"))


csv_cell = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=6), st.integers(-10, 10).map(str)
)
csv_text = st.tuples(
    st.sampled_from(
        [
            "time_s,chamber_setpoint_c,chamber_temp_c,rate_cmd_dps,gyro_mv,gyro_temp_c",
            "time_s,chamber_setpoint_c,chamber_temp_c,rate_cmd_dps,gyro_mv,gyro_temp_c,dut,in_dwell",
            "time_s,gyro_mv",
            "",
            "time_s,chamber_setpoint_c,chamber_temp_c,rate_cmd_dps,gyro_mv,gyro_temp_c,dut,dut",
        ]
    ),
    st.lists(st.lists(csv_cell, min_size=0, max_size=9).map(",".join), max_size=12),
).map(lambda hb: hb[0] + "\n" + "\n".join(hb[1]))


@settings(
    max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(csv_text, st.booleans())
@pytest.mark.slow
def test_recording_reader_never_crashes(tmp_path, text, gz):
    f = tmp_path / ("h.csv.gz" if gz else "h.csv")
    data = text.encode("utf-8", "surrogatepass") if not gz else gzip.compress(text.encode("utf-8", "surrogatepass"))
    f.write_bytes(data)
    with contextlib.suppress(InputError):
        read_csv(f)


# --- numeric command-line options: every number has a range, named with the option (exit 2) ----------

NUMERIC_CASES = (
    [(["run", str(SMOKE), "--sim"], "--time-scale", v) for v in ("0", "-1", "nan", "1e-9", "inf", "1e9", "abc")]
    + [(["run", str(SMOKE), "--sim"], "--fault-rate", v) for v in ("-5", "nan", "1e9", "inf")]
    + [(["run", str(SMOKE), "--sim"], "--seed", v) for v in ("-1", "4294967296", "1.5", "nan")]
    + [(["resume", "RUN"], "--downtime", v) for v in ("-1e12", "nan", "inf", "1e12")]
    + [
        (["resume", "RUN"], "--time-scale", "0"),
        (["sim"], "--speed", "0"),
        (["sim"], "--speed", "nan"),
        (["sim"], "--seed", "-1"),
        (["diagnose", "x.csv"], "--dut", "17"),
        (["diagnose", "x.csv"], "--dut", "0"),
    ]
)


@pytest.mark.parametrize("base,option,value", NUMERIC_CASES, ids=lambda x: str(x) if isinstance(x, str) else None)
def test_numeric_option_out_of_range_exits_2_naming_option_and_range(base, option, value, tmp_path, capsys):
    args = base + (["--runs", str(tmp_path / "runs")] if base[0] == "run" else []) + [f"{option}={value}"]
    with pytest.raises(SystemExit) as exc:
        call_cli(args, capsys)
    err = capsys.readouterr().err.replace("\n", " ")
    assert exc.value.code == 2, err
    assert option in err and "allowed" in err and re.search(r"in \[[-0-9.e+]+, [-0-9.e+]+\]", err), err
    assert not (tmp_path / "runs").exists()


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers().map(str), st.text(max_size=8)))
def test_number_option_type_accepts_only_finite_values_in_range(text):
    import argparse

    from bench.cli import number

    for integer in (False, True):
        parse = number("--x", 1.0, 100.0, integer=integer)
        try:
            v = parse(text)
        except argparse.ArgumentTypeError as exc:
            assert "allowed" in str(exc)
            continue
        assert math.isfinite(v) and 1.0 <= v <= 100.0 and (not integer or isinstance(v, int))


# --- damaged and foreign run stores: every command refuses them, naming the file, and changes nothing ---


def _store_commands(run: Path, tmp: Path) -> list[tuple[list[str], list[Path]]]:
    out = tmp / "o"
    return [
        (["status", str(run)], []),
        (["status", str(run), "--json"], []),
        (["resume", str(run)], []),
        (["report", str(run), "-o", str(out / "rep")], [out / "rep"]),
        (["export", str(run), "--csv", str(out / "r.csv")], [out / "r.csv"]),
        (["fit", str(run), "--json", str(out / "f.json")], [out / "f.json"]),
        (["fit", str(run / "run.sqlite")], []),
        (["diagnose", str(run), "--json", str(out / "d.json")], [out / "d.json"]),
    ]


def _snapshot(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


def _every_store_command_refuses(run: Path, tmp_path: Path, capsys, *must_say: str) -> None:
    """Every command that reads a store exits 2 naming the rule, says ``must_say``, writes nothing, leaves the store."""
    before = _snapshot(run)
    for args, outputs in _store_commands(run, tmp_path):
        rc, err = call_cli(args, capsys)
        flat = err.replace("\n", "")
        assert rc == 2, (args, err)
        assert "Traceback" not in flat and "allowed" in flat, (args, err)
        assert all(text in flat for text in must_say), (args, err)
        assert _snapshot(run) == before, f"{args[0]} changed the store"
        for o in outputs:
            assert not o.exists(), f"{args[0]} wrote {o}"


@pytest.mark.parametrize("corpus_store", CORPUS_STORES, ids=lambda p: p.name)
def test_damaged_store_is_refused_by_every_command_and_left_as_it_was(corpus_store, tmp_path, capsys):
    run = tmp_path / corpus_store.name
    shutil.copytree(corpus_store, run)
    (tmp_path / "o").mkdir()
    _every_store_command_refuses(run, tmp_path, capsys, "run.sqlite")


# a store that passes SQLite's checks but holds values `bench run` never writes: (SQL, what the error must name)
INCONSISTENT_STORES = {
    "raw_blob_short": ("UPDATE samples SET raw = x'00112233'", ("samples (dwell step", "chunk 0")),
    "channel_mask_zero": ("UPDATE dwells SET channel_mask = 0", ("dwells.channel_mask", "dwell step")),
    "sample_rate_zero": ("UPDATE dwells SET sample_rate_hz = 0", ("dwells.sample_rate_hz", "dwell step")),
    "rate_cmd_infinite": ("UPDATE dwells SET rate_cmd_dps = 1e308 * 10", ("dwells.rate_cmd_dps", "inf")),
    "temperature_infinite": ("UPDATE dwells SET temperature_sp_c = -1e308 * 10", ("dwells.temperature_sp_c", "-inf")),
    "future_schema": ("UPDATE meta SET value = '99' WHERE key = 'schema_version'", ("meta.schema_version", "99")),
    "unknown_layout": ("UPDATE meta SET value = '7' WHERE key = 'sample_layout'", ("meta.sample_layout", "7")),
    "procedure_damaged": (
        "UPDATE meta SET value = '\"procedure: [x\"' WHERE key = 'procedure_text'",
        ("meta.procedure_text",),
    ),
    "samples_of_a_dwell_deleted": (
        "DELETE FROM samples WHERE dwell_id = (SELECT max(id) FROM dwells)",
        ("samples.n (dwell step", "dwells.n_samples"),
    ),
    "channel_mask_channel_19": ("UPDATE dwells SET channel_mask = 262144", ("dwells.channel_mask", "262144")),
    "n_samples_negative": ("UPDATE dwells SET n_samples = -3", ("dwells.n_samples", "-3")),
    "n_samples_more_than_frames": ("UPDATE dwells SET n_samples = n_samples + 1", ("dwells.n_samples", "seq_from")),
    "seq_backwards": ("UPDATE dwells SET seq_from = seq_to + 1", ("dwells.seq_to", "seq_from")),
    "flags_a_blob": ("UPDATE dwells SET flags = x'01'", ("dwells.flags", "dwell step")),
    "t_end_before_command": ("UPDATE dwells SET t_end = t_command - 1", ("dwells.t_end", "t_command")),
    "status_a_number": ("UPDATE meta SET value = '42' WHERE key = 'status'", ("meta.status", "completed")),
    "status_unknown": ("UPDATE meta SET value = '\"weird\"' WHERE key = 'status'", ("meta.status", "weird")),
    "created_wall_overflow": ("UPDATE meta SET value = '1e400' WHERE key = 'created_wall'", ("meta.created_wall",)),
    "faults_not_json": ("UPDATE meta SET value = '[1' WHERE key = 'faults_injected'", ("meta.faults_injected",)),
    "duts_other_channel": (
        "UPDATE meta SET value = '[{\"channel\": 7, \"serial\": null}]' WHERE key = 'duts'",
        ("meta.duts", "channel 7", "channel 1"),
    ),
}


@pytest.mark.parametrize("case", sorted(INCONSISTENT_STORES))
@pytest.mark.slow
def test_a_store_with_inconsistent_rows_is_refused_by_every_command_naming_the_column(
    case, tiny_store, tmp_path, capsys
):
    import sqlite3

    sql, must_say = INCONSISTENT_STORES[case]
    run = tmp_path / "run"
    shutil.copytree(tiny_store, run)
    with sqlite3.connect(run / "run.sqlite") as db:
        assert db.execute(sql).rowcount > 0
    db.close()
    (tmp_path / "o").mkdir()
    _every_store_command_refuses(run, tmp_path, capsys, "run.sqlite", *must_say)
    if case == "procedure_damaged":  # the store is blamed, not the intact procedure file it was run from
        rc, err = call_cli(["fit", str(run)], capsys)
        assert rc == 2 and "tiny.yaml" not in err.replace("\n", "")


def test_a_store_is_checkpointed_so_a_lost_wal_loses_no_committed_dwell(tmp_path, monkeypatch):
    """Copy only run.sqlite while the writer still has it open (a crash, then a copy without -wal).

    Dwells are checkpointed once CHECKPOINT_WALL_S of wall time have passed; the wall clock is
    stepped here by hand: 3 dwells 5 s apart (a hardware run), then 2 within the same second.
    """
    import numpy as np

    import bench.data.store as S
    from bench.data.store import DwellRecord, RunStore

    now = [1000.0]
    monkeypatch.setattr(S, "_wall", lambda: now[0])
    store = RunStore.create(tmp_path / "run")
    store.set_meta("procedure_text", "x")
    for step in range(5):
        rec = DwellRecord(
            step, 0, 1, 25.0, 10.0, 1, 0.0, 1.0, 2.0, 3.0, 0.0, 10.0, 0, 9, 10, 0, 0, 0.0, 25.0, 25.0, 10.0
        )
        store.add_dwell(rec, np.arange(10), np.zeros((10, 4), np.uint16), np.zeros(10, np.uint8))
        now[0] += 5.0 if step < 2 else 0.1
    copy = tmp_path / "copy"
    copy.mkdir()
    for name in ("run.sqlite", "run.sqlite.committed"):  # the -wal file is lost
        shutil.copy(tmp_path / "run" / name, copy / name)
    store.close()
    reopened = RunStore.open(copy, readonly=True)
    try:
        steps = [d.step for d in reopened.dwells()]
        assert steps[:3] == [0, 1, 2]  # checkpointed: in run.sqlite itself
        assert reopened.lost_dwells == 5 - len(steps) > 0  # the last two lived only in the WAL: detected
        with pytest.raises(InputError) as exc:
            reopened.require_complete()
        assert "run.sqlite-wal" in str(exc.value) and "bench resume" in str(exc.value)
    finally:
        reopened.close()
    resumed = RunStore.open(copy)  # what `bench resume` does: log the loss once, then measure them again
    try:
        assert resumed.events("store_damage") and resumed.meta("dwells_lost_with_wal") == 5 - len(steps)
    finally:
        resumed.close()
    assert RunStore.open(copy, readonly=True).lost_dwells == 0


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(
    st.integers(0, 40959), st.lists(st.tuples(st.integers(0, 40959), st.binary(min_size=1, max_size=64)), max_size=4)
)
@pytest.mark.slow
def test_a_randomly_damaged_store_is_read_or_refused_never_a_crash(tiny_store, tmp_path_factory, capsys, cut, patches):
    run = tmp_path_factory.mktemp("damaged")
    data = bytearray((tiny_store / "run.sqlite").read_bytes())
    for at, junk in patches:
        data[at : at + len(junk)] = junk
    (run / "run.sqlite").write_bytes(bytes(data[: max(cut, 1)] if cut < len(data) // 2 else data))
    before = _snapshot(run)
    for args in (["status", str(run), "--json"], ["fit", str(run)]):
        rc, err = call_cli(args, capsys)
        assert rc in (0, 2), (args, err)
        assert _snapshot(run) == before


@pytest.fixture(scope="module")
def tiny_store(tmp_path_factory) -> Path:
    """A real, complete run store of a two-dwell procedure (40 KB)."""
    from bench.cli import main

    d = tmp_path_factory.mktemp("tiny")
    proc = d / "tiny.yaml"
    proc.write_text(
        "procedure: tiny\ntemperatures_c: [25]\nsoak: {duration: 1 min}\n"
        "sweep: {rates_dps: [0, 10], settle: 1 s, dwell: 2 s}\n"
    )
    assert main(["run", str(proc), "--sim", "--runs", str(d / "runs"), "--name", "t", "--quiet"]) == 0
    return d / "runs" / "t"


# --- nothing lost, nothing overwritten: --replace and every output option -------------------------------


def test_replace_refuses_a_directory_that_is_not_a_run_store(tmp_path, capsys):
    runs = tmp_path / "runs"
    docs = runs / "Documents"
    docs.mkdir(parents=True)
    (docs / "thesis.txt").write_text("years of work")
    (runs / "afile").write_text("not a directory")
    for name in ("Documents", "afile"):
        rc, err = call_cli(["run", str(SMOKE), "--sim", "--runs", str(runs), "--name", name, "--replace"], capsys)
        assert rc == 2 and "--replace" in err and name in err and "allowed" in err, err
    assert (docs / "thesis.txt").read_text() == "years of work" and (runs / "afile").read_text() == "not a directory"


def test_replace_refuses_a_run_store_holding_a_users_file_and_replaces_a_plain_one(tmp_path, tiny_store, capsys):
    runs = tmp_path / "runs"
    shutil.copytree(tiny_store, runs / "mine")
    (runs / "mine" / "notes.txt").write_text("my notes")
    rc, err = call_cli(
        ["run", str(SMOKE), "--sim", "--runs", str(runs), "--name", "mine", "--replace", "--quiet"], capsys
    )
    assert rc == 2 and "notes.txt" in err, err
    assert (runs / "mine" / "notes.txt").exists() and (runs / "mine" / "run.sqlite").exists()
    (runs / "mine" / "notes.txt").unlink()
    rc, err = call_cli(
        ["run", str(SMOKE), "--sim", "--runs", str(runs), "--name", "mine", "--replace", "--quiet"], capsys
    )
    assert rc == 0, err
    from bench.data.store import RunStore

    store = RunStore.open(runs / "mine", readonly=True)
    try:
        assert store.meta("procedure_file") == str(SMOKE)
    finally:
        store.close()


def test_no_output_option_writes_over_its_input_or_into_a_run_store(tmp_path, tiny_store, capsys):
    run = tmp_path / "run"
    shutil.copytree(tiny_store, run)
    before = _snapshot(run)
    rec = tmp_path / "rec.csv"
    assert call_cli(["export", str(run), "--csv", str(rec)], capsys)[0] == 0
    rec_bytes = rec.read_bytes()
    cases = [
        ["export", str(run), "--csv", str(run / "run.sqlite")],
        ["export", str(run), "--csv", str(run / "x.csv")],
        ["export", str(run), "--csv", str(run / "run.sqlite"), "--overwrite"],
        ["fit", str(rec), "--json", str(rec)],
        ["fit", str(rec), "--json", str(rec), "--overwrite"],
        ["fit", str(rec), "--header", str(rec)],
        ["fit", str(run), "--json", str(run / "fit.json")],
        ["report", str(run), "-o", str(run)],
        ["report", str(rec), "-o", str(run / "rep")],
        ["diagnose", str(rec), "--json", str(rec)],
        ["diagnose", str(rec), "--save-model", str(rec), "--overwrite"],
        ["run", str(SMOKE), "--sim", "--runs", str(run), "--name", "nested", "--quiet"],
        ["export", str(run), "--csv", "/dev/null", "--overwrite"],
    ]
    for args in cases:
        rc, err = call_cli(args, capsys)
        assert rc == 2 and "allowed" in err, (args, err)
        assert _snapshot(run) == before and rec.read_bytes() == rec_bytes, args


def test_an_output_replaces_only_a_file_this_tool_wrote_unless_overwrite_says_so(tmp_path, tiny_store, capsys):
    rec = tmp_path / "rec.csv"
    assert call_cli(["export", str(tiny_store), "--csv", str(rec)], capsys)[0] == 0
    theirs = tmp_path / "theirs.json"
    theirs.write_text('{"mine": true}')
    rc, err = call_cli(["fit", str(rec), "--json", str(theirs)], capsys)
    assert rc == 2 and "--overwrite" in err and theirs.read_text() == '{"mine": true}', err
    ours = tmp_path / "fit.json"
    assert call_cli(["fit", str(rec), "--json", str(ours)], capsys)[0] == 0
    assert call_cli(["fit", str(rec), "--json", str(ours)], capsys)[0] == 0  # its own earlier output: replaced
    ours.write_text(ours.read_text() + " ")  # edited by someone since: no longer replaced silently
    assert call_cli(["fit", str(rec), "--json", str(ours)], capsys)[0] == 2
    assert call_cli(["fit", str(rec), "--json", str(theirs), "--overwrite"], capsys)[0] == 0
    assert json.loads(theirs.read_text())["generator"].startswith("gyrobench")


def test_fit_writes_nothing_when_any_of_its_outputs_is_refused(tmp_path, tiny_store, capsys):
    rec = tmp_path / "rec.csv"
    assert call_cli(["export", str(tiny_store), "--csv", str(rec)], capsys)[0] == 0
    header = tmp_path / "sf.h"
    header.write_text("/* someone's header */")
    rc, _err = call_cli(["fit", str(rec), "--json", str(tmp_path / "new.json"), "--header", str(header)], capsys)
    assert rc == 2 and not (tmp_path / "new.json").exists() and header.read_text() == "/* someone's header */"


# --- runs that never started, and runs killed: never left "running" ------------------------------------


def test_a_run_refused_before_it_starts_says_not_started(tmp_path, capsys):
    from bench.config.simconfig import load_sim_config
    from bench.core.clock import VirtualClock
    from bench.data.store import RunStore
    from bench.sim.simbench import SimulatedBench

    sim = SimulatedBench(load_sim_config(None), VirtualClock())
    cfg = sim.bench_config()
    sim.close()  # the instruments are gone: unreachable
    bench = tmp_path / "bench.yaml"
    bench.write_text(yaml.safe_dump(cfg))
    rc, err = call_cli(
        [
            "run",
            str(SMOKE),
            "--bench",
            str(bench),
            "--runs",
            str(tmp_path / "runs"),
            "--name",
            "r",
            "--no-guard",
            "--quiet",
        ],
        capsys,
    )
    assert rc == 2, err
    run = tmp_path / "runs" / "r"
    if (run / "run.sqlite").exists():
        store = RunStore.open(run, readonly=True)
        try:
            assert store.meta("status") == "not_started", store.meta("status")
            assert "never started" in store.meta("status_message")
        finally:
            store.close()
    rc, out = call_cli(["status", str(run), "--json"], capsys) if run.exists() else (2, "")
    assert "running" not in out


def test_a_running_store_that_nobody_holds_reads_as_interrupted(tmp_path, tiny_store, capsys):
    import sqlite3

    run = tmp_path / "run"
    shutil.copytree(tiny_store, run)
    con = sqlite3.connect(run / "run.sqlite")  # what a controller killed with -9 leaves behind
    con.execute("UPDATE meta SET value = ? WHERE key = 'status'", (json.dumps("running"),))
    con.commit()
    con.close()
    rc, out = call_cli(["status", str(run), "--json"], capsys)
    info = json.loads(out[out.index("{") :])
    assert rc == 0 and info["status"] == "interrupted" and "bench resume" in info["message"], out


# --- full and read-only disks -----------------------------------------------------------------------


@pytest.fixture
def small_tmpfs(tmp_path):
    """A 320 KB tmpfs (root only); skipped, with the reason, where mounting is impossible."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=320k", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(
            f"cannot mount a tmpfs here ({r.stderr.strip() or 'mount failed'}); covered by the RLIMIT_FSIZE test"
        )
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _status_of(run: Path) -> str | None:
    rows = store_query(run, "SELECT value FROM meta WHERE key = 'status'")
    return json.loads(rows[0][0]) if rows else None


def test_a_full_disk_is_a_clear_error_and_the_run_never_reads_as_running(small_tmpfs, capsys):
    rc, err = call_cli(
        ["run", str(SMOKE), "--sim", "--runs", str(small_tmpfs / "runs"), "--name", "r", "--quiet"], capsys
    )
    assert rc == 2 and ("full" in err or "space" in err) and "allowed" in err, err
    rc, out = call_cli(["status", str(small_tmpfs / "runs" / "r"), "--json"], capsys)
    assert rc == 0 and json.loads(out[out.index("{") :])["status"] == "interrupted", out


def test_outputs_on_a_full_disk_leave_no_partial_file(small_tmpfs, tiny_store, capsys):
    filler = small_tmpfs / "filler"
    with open(filler, "wb") as fh, contextlib.suppress(OSError):
        fh.write(b"\0" * 400_000)
    rc, err = call_cli(["export", str(tiny_store), "--csv", str(small_tmpfs / "r.csv")], capsys)
    assert rc == 2 and "r.csv" in err and "allowed" in err, err
    assert not (small_tmpfs / "r.csv").exists()
    assert [p.name for p in small_tmpfs.iterdir()] == ["filler"]  # no temporary file left either


def test_a_read_only_mount_is_refused_with_the_path(small_tmpfs, tiny_store, capsys):
    shutil.copytree(tiny_store, small_tmpfs / "run")
    r = subprocess.run(["mount", "-o", "remount,ro", str(small_tmpfs)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot remount read-only ({r.stderr.strip()})")
    rc, out = call_cli(["status", str(small_tmpfs / "run"), "--json"], capsys)
    assert rc == 0 and json.loads(out[out.index("{") :])["status"] == "completed", out  # reading needs no write
    for args in (
        ["run", str(SMOKE), "--sim", "--runs", str(small_tmpfs / "runs"), "--quiet"],
        ["export", str(small_tmpfs / "run"), "--csv", str(small_tmpfs / "r.csv")],
        ["resume", str(small_tmpfs / "run")],
    ):
        rc, err = call_cli(args, capsys)
        assert rc in (0, 2) and "Traceback" not in err, (args, err)
        if args[0] != "resume":  # a completed run has nothing to resume
            assert rc == 2 and "allowed" in err, (args, err)


@pytest.mark.slow
def test_a_file_size_limit_is_a_clear_error_without_mounting(tmp_path):
    """RLIMIT_FSIZE stands in for a full disk where no tmpfs can be mounted."""
    import resource
    import signal as sig

    def limit():
        sig.signal(sig.SIGXFSZ, sig.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

    r = subprocess.run(
        bench_cmd() + ["run", str(SMOKE), "--sim", "--runs", str(tmp_path / "runs"), "--name", "r", "--quiet"],
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=limit,
    )
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
    s = subprocess.run(
        bench_cmd() + ["status", str(tmp_path / "runs" / "r"), "--json"], capture_output=True, text=True, timeout=60
    )
    assert "Traceback" not in s.stderr, s.stderr
    assert json.loads(s.stdout)["status"] != "running", s.stdout  # the stored 'running' is shown, but not as the status


# --- property tests by class: huge and degenerate procedures, summary tables, extreme recordings ---------

range_spec = st.fixed_dictionaries(
    {
        "start": st.floats(-1e6, 1e6),
        "stop": st.floats(-1e6, 1e6),
        "step": st.one_of(st.floats(-1e3, 1e3), st.sampled_from([1e-9, 1e-3, 0.01, 0.5])),
    }
)
duration = st.one_of(
    st.sampled_from(["1 s", "5 min", "168 h", "169 h", "99999999999 h", "0 s", "1e400 s"]),
    st.tuples(st.integers(0, 10**12), st.sampled_from(["s", "min", "h"])).map(lambda t: f"{t[0]} {t[1]}"),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(range_spec, range_spec, duration, duration, duration)
@pytest.mark.slow
def test_any_size_of_procedure_is_compiled_within_the_bounds_or_refused(temps, rates, soak, dwell, stand):
    from bench.config.procedure import MAX_STEPS
    from bench.core.schema import MAX_CAMPAIGN_S

    text = yaml.safe_dump(
        {
            "procedure": "h",
            "temperatures_c": {"range": temps},
            "soak": {"duration": soak},
            "sweep": {"rates_dps": {"range": rates}, "dwell": dwell},
            "after_sweep": {"stand": stand},
        }
    )
    try:
        plan = compile_procedure(load_yaml(text, "h.yaml"))
    except InputError as exc:
        assert "h.yaml" in str(exc) and "allowed" in str(exc)
        return
    assert len(plan.steps) <= MAX_STEPS
    asked = sum(s.dwell_s + s.settle_s for s in plan.dwells) + sum(
        s.duration_s or 0 for s in plan.steps if s.kind in ("soak", "stand")
    )
    assert asked <= MAX_CAMPAIGN_S


summary_value = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 1e300, -1e300, 5e-324, 25.0])
)


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(
    st.sampled_from(
        ["rate_dps,scale_factor", "temperature_c,direction,scale_factor", "temperature_c,rate_dps,scale_factor"]
    ),
    st.lists(
        st.tuples(
            st.sampled_from([-20.0, 25.0, 25.0, 50.0]),
            summary_value,
            summary_value,
            st.sampled_from(["forward", "opposite"]),
        ),
        min_size=0,
        max_size=14,
    ),
)
@pytest.mark.slow
def test_a_summary_table_is_fitted_to_finite_coefficients_or_refused(tmp_path, header, rows):
    from bench.analysis.pipeline import analyse

    f = tmp_path / "s.csv"
    cols = header.split(",")
    lines = []
    for t, a, b, d in rows:
        vals = {"temperature_c": t, "rate_dps": a, "scale_factor": b, "direction": d}
        lines.append(",".join(repr(vals[c]) if c != "direction" else d for c in cols))
    f.write_text(header + "\n" + "\n".join(lines) + "\n")
    try:
        result = analyse(f)
    except InputError as exc:
        assert "s.csv" in str(exc) and "allowed" in str(exc)
        return
    text = result.json_text()  # strict JSON: would raise on NaN/Infinity
    assert "NaN" not in text and "Infinity" not in text


@settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(
    st.lists(
        st.tuples(
            st.integers(0, 69),
            st.sampled_from(["gyro_mv", "gyro_temp_c", "time_s", "dut", "chamber_temp_c"]),
            st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([1e308, -1e308, 1e12, 2.0])),
        ),
        min_size=1,
        max_size=3,
    )
)
@pytest.mark.slow
def test_a_recording_with_extreme_values_is_fitted_finitely_or_refused(tiny_recording, tmp_path, edits):
    from bench.analysis.pipeline import analyse

    header, *rows = tiny_recording.read_text().strip().split("\n")
    names = header.split(",")
    rows = [r.split(",") for r in rows]
    for row, col, value in edits:
        if col in names:
            rows[row % len(rows)][names.index(col)] = repr(value)
    f = tmp_path / "r.csv"
    f.write_text(header + "\n" + "\n".join(",".join(r) for r in rows) + "\n")
    try:
        result = analyse(f)
    except InputError as exc:
        assert "r.csv" in str(exc) and "allowed" in str(exc)
        return
    json.loads(result.json_text())


@pytest.fixture(scope="module")
def tiny_recording(tiny_store, tmp_path_factory) -> Path:
    from bench.cli import main

    f = tmp_path_factory.mktemp("rec") / "tiny.csv"
    assert main(["export", str(tiny_store), "--csv", str(f)]) == 0
    return f


@pytest.mark.slow
def test_a_dry_run_killed_with_sigkill_reads_as_interrupted(tmp_path):
    import os
    import signal as sig
    import time

    run = tmp_path / "runs" / "k"
    proc = subprocess.Popen(
        bench_cmd()
        + [
            "run",
            str(ROOT / "procedures" / "paper-2014.yaml"),
            "--sim",
            "--runs",
            str(tmp_path / "runs"),
            "--name",
            "k",
            "--quiet",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and (store_query(run, "SELECT count(*) FROM dwells") or [(0,)])[0][0] < 1:
            time.sleep(0.05)  # polls the subprocess (wall time), not the bench clock
        rows = store_query(run, "SELECT count(*) FROM dwells")
        assert rows and rows[0][0] > 0, "no dwell within 120 s"
        os.kill(proc.pid, sig.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert _status_of(run) == "running"  # what the store says: the end was never written
    s = subprocess.run(bench_cmd() + ["status", str(run), "--json"], capture_output=True, text=True, timeout=60)
    assert json.loads(s.stdout)["status"] == "interrupted", s.stdout


@pytest.mark.slow
def test_two_sigterms_close_together_abort_through_the_safe_state(tmp_path):
    import os
    import signal as sig
    import time

    run = tmp_path / "runs" / "t"
    proc = subprocess.Popen(
        bench_cmd()
        + [
            "run",
            str(ROOT / "procedures" / "paper-2014.yaml"),
            "--sim",
            "--runs",
            str(tmp_path / "runs"),
            "--name",
            "t",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "BENCH_FORCE_LIVE": "1"},
    )  # the live rich display, as at a terminal
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and (store_query(run, "SELECT count(*) FROM dwells") or [(0,)])[0][0] < 1:
            time.sleep(0.05)
        os.kill(proc.pid, sig.SIGTERM)
        os.kill(proc.pid, sig.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 4 and "Traceback" not in err and "ImportError" not in err, err
    assert _status_of(run) == "aborted"


def test_resume_of_a_completed_run_says_so_and_changes_nothing(tmp_path, tiny_store, capsys):
    run = tmp_path / "run"
    shutil.copytree(tiny_store, run)
    before = (run / "run.sqlite").read_bytes()
    rc, err = call_cli(["resume", str(run)], capsys)
    assert rc == 0 and "already completed" in err, err
    assert (run / "run.sqlite").read_bytes() == before


effect_param = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -1.0, 1e-300, 1e300]))


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(
    st.dictionaries(
        st.sampled_from(sorted(__import__("bench.physics.effects", fromlist=["EFFECTS"]).EFFECTS)),
        st.dictionaries(
            st.sampled_from(
                ["tau_s", "rail_mv", "sharpness", "amplitude_mv", "sigma_mv", "asymmetry", "c3", "e4", "b1_mv_per_c"]
            ),
            effect_param,
            max_size=3,
        ),
        max_size=3,
    )
)
@pytest.mark.slow
def test_a_sim_config_is_refused_or_simulates_finite_outputs(tmp_path, effects):
    import numpy as np

    from bench.config.simconfig import load_sim_config
    from bench.physics.gyro import gyro_mean_mv, gyro_noise_mv
    from bench.physics.model import GyroContext

    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump({"gyro": {"effects": effects}}))
    try:
        cfg = load_sim_config(f)
    except InputError as exc:
        assert "s.yaml" in str(exc) and "allowed" in str(exc)
        return
    n = 50
    ctx = GyroContext(
        np.linspace(0, 3600, n),
        np.linspace(-300, 300, n),
        np.linspace(-40, 85, n),
        np.linspace(0, 600, n),
        dtemp_dt_c_per_s=np.full(n, 0.05),
        heating_branch=np.where(np.arange(n) % 2, 1.0, -1.0),
    )
    with np.errstate(all="raise"):
        v = gyro_mean_mv(cfg.gyro, ctx) + gyro_noise_mv(cfg.gyro, np.random.default_rng(1), n, 0.1)
    assert np.isfinite(v).all()


@pytest.mark.parametrize("scale", [1.0, 4e4], ids=["ordinary", "near-the-largest-allowed"])
def test_the_c_header_of_any_accepted_fit_compiles(tmp_path, scale, capsys):
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler on this machine")
    table = tmp_path / "t.csv"
    table.write_text(
        "temperature_c,rate_dps,scale_factor\n"
        + "".join(
            f"{t},{r},{scale * (24 + 0.01 * t - 1e-4 * r + 1e-6 * r * r)}\n"
            for t in (-20, 0, 25, 50)
            for r in (-48, -24, -6, 6, 24, 48)
        )
    )
    header = tmp_path / "sf.h"
    rc, err = call_cli(["fit", str(table), "--header", str(header)], capsys)
    assert rc == 0, err
    (tmp_path / "use.c").write_text('#include "sf.h"\nint main(void) { return GYRO_SF_D[0][0] > 0 ? 0 : 1; }\n')
    r = subprocess.run(
        [cc, "-Wall", "-Werror", "-o", str(tmp_path / "use"), str(tmp_path / "use.c")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert subprocess.run([str(tmp_path / "use")], timeout=10).returncode == 0


HOSTILE_NAMES = ["x*", "a\nb", "back\\", "tri??", 'q"uote', "dégradé €", "o/*pen"]


@pytest.mark.parametrize(
    "name",
    HOSTILE_NAMES,
    ids=["close-comment", "newline", "backslash", "trigraph", "quote", "non-ascii", "open-comment"],
)
def test_the_c_header_compiles_whatever_the_source_path(tmp_path, name, capsys):
    """A path goes into the header's comment escaped: it can neither close the comment nor splice a line."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler on this machine")
    d = tmp_path / name
    d.mkdir(parents=True)
    table = d / "r.csv"
    table.write_text(
        "temperature_c,rate_dps,scale_factor\n"
        + "".join(
            f"{t},{r},{24 + 0.01 * t - 1e-4 * r + 1e-6 * r * r}\n"
            for t in (-20, 0, 25, 50)
            for r in (-48, -24, -6, 6, 24, 48)
        )
    )
    header = tmp_path / "inj.h"
    rc, err = call_cli(["fit", str(table), "--header", str(header)], capsys)
    assert rc == 0, err
    text = header.read_text(encoding="ascii")  # pure ASCII whatever the path
    assert "DUT: not identified (summary table)" in text  # a table names no DUT: none is invented
    assert text.count("*/") == text.count("/*") and len([ln for ln in text.splitlines() if "Source:" in ln]) == 1
    from reports.header import c_text

    (tmp_path / "use.c").write_text(
        f'#include "inj.h"\nstatic const char *src = {c_text(str(table))};\n'
        "int main(void) { return src[0] && GYRO_SF_D[0][0] > 0 ? 0 : 1; }\n"
    )
    r = subprocess.run(
        [cc, "-Wall", "-Werror", "-std=c99", "-fsyntax-only", str(tmp_path / "use.c")],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr + text


def test_two_outputs_on_one_path_are_refused_naming_both_options(tmp_path, capsys):
    table = tmp_path / "t.csv"
    table.write_text("temperature_c,direction,scale_factor\n-20,forward,24.1\n25,forward,24.0\n70,forward,23.8\n")
    same = tmp_path / "same.out"
    rc, err = call_cli(["fit", str(table), "--json", str(same), "--header", str(tmp_path / "." / "same.out")], capsys)
    assert rc == 2 and "--json" in err and "--header" in err, err
    assert not same.exists()


def _half_created(run: Path) -> None:
    """The store `bench run` leaves when stopped while creating it: only its version stamps."""
    from bench.data.store import RunStore

    RunStore.create(run).close()


def _bad_committed(run: Path, tiny: Path) -> None:
    shutil.copytree(tiny, run)
    (run / "run.sqlite.committed").write_text("not json {")


@pytest.mark.parametrize("damage", ["half_created", "bad_committed"])
def test_a_half_created_store_or_a_bad_commit_marker_is_refused_by_every_command(damage, tiny_store, tmp_path, capsys):
    run = tmp_path / "run"
    _half_created(run) if damage == "half_created" else _bad_committed(run, tiny_store)
    (tmp_path / "o").mkdir()
    said = (
        ("not a complete run store", "no procedure")
        if damage == "half_created"
        else ("run.sqlite.committed", "damaged run store")
    )
    _every_store_command_refuses(run, tmp_path, capsys, *said)


@pytest.mark.parametrize(
    "header,rows,column",
    [
        (
            "temperature_c,direction,scale_factor",
            ["-20,forward,24.1", "-20.0000001,forward,24.0", "-20.0000002,forward,23.9"],
            "temperature_c",
        ),
        ("rate_dps,scale_factor", ["10,24.1", "10.00001,24.0", "10.00002,23.9", "50,23.8"], "rate_dps"),
        (
            "temperature_c,rate_dps,scale_factor",
            [f"{-20 + 1e-7 * i},{r},{24 + 0.01 * i}" for i in range(4) for r in (-40, -10, 10, 40)],
            "temperature_c",
        ),
    ],
    ids=["k_of_t", "k_of_omega", "combined"],
)
def test_nearly_identical_temperatures_or_rates_are_refused(tmp_path, header, rows, column, capsys):
    """Values closer than the physical resolution (0.5 °C, 0.1 °/s) are one value.

    The fit is refused, nothing written.
    """
    table = tmp_path / "t.csv"
    table.write_text(header + "\n" + "\n".join(rows) + "\n")
    rc, err = call_cli(["fit", str(table), "--json", str(tmp_path / "f.json")], capsys)
    assert rc == 2 and column in err and "apart" in err, err
    assert not (tmp_path / "f.json").exists()


def test_an_ill_conditioned_design_is_refused_by_the_fit():
    import numpy as np

    from bench.analysis.lsq import FitError, fit

    x = np.array([0.0, 1.0, 2.0, 3.0])
    X = np.column_stack([x, x + 1e-13 * np.array([1.0, -1.0, 1.0, -1.0])])
    with pytest.raises(FitError, match="condition number"):
        fit(X, x, None)


# --- run names that are URI syntax or not UTF-8: read-only commands read them, and create nothing -------


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else b"") for p in sorted(root.rglob("*"))}


@pytest.mark.parametrize("name", ["ok?x", "ok#x", "ok%3Fx", "ok?mode=rwc"])
def test_read_only_commands_create_no_file_whatever_the_run_name(name, tiny_store, tmp_path, capsys):
    """A '?' or '#' in the path was SQLite URI syntax: `bench status 'runs/ok?x'` created an empty runs/ok."""
    runs = tmp_path / "runs"
    runs.mkdir()
    shutil.copytree(tiny_store, runs / name)
    before = _tree(tmp_path)
    for args in (
        ["status", str(runs / name)],
        ["status", str(runs / name), "--json"],
        ["fit", str(runs / name)],
        ["runs", str(runs)],
    ):
        rc, out = call_cli(args, capsys)
        assert rc == 0 and "Traceback" not in out, (args, out)
        assert _tree(tmp_path) == before, f"{args[0]} created or changed a file"
    rc, out = call_cli(["status", str(runs / name), "--json"], capsys)
    assert json.loads(out[out.index("{") :])["status"] == "completed"


def test_a_run_directory_whose_name_is_not_utf8_is_read_and_its_outputs_are_utf8(tiny_store, tmp_path, capsys):
    import os

    name = os.fsdecode(b"r\xff")
    run = tmp_path / "runs" / name
    shutil.copytree(tiny_store, run)
    out = tmp_path / "out"
    out.mkdir()
    commands = [
        ["status", str(run)],
        ["status", str(run), "--json"],
        ["fit", str(run), "--json", str(out / "f.json")],
        ["report", str(run), "-o", str(out / "rep")],
        ["export", str(run), "--csv", str(out / "r.csv"), "--parquet", str(out / "r.parquet")],
    ]
    for args in commands:
        rc, text = call_cli(args, capsys)
        assert rc == 0 and "Traceback" not in text and "UnicodeEncodeError" not in text, (args, text)
    for f in (
        [out / "f.json", out / "r.csv"] + sorted((out / "rep").glob("*.md")) + sorted((out / "rep").glob("*.html"))
    ):
        f.read_bytes().decode("utf-8")  # every text output is UTF-8
    assert "r\\xff" in (out / "rep" / "report.md").read_text()  # the odd byte shown, not dropped


# --- a store whose creation stopped (a full disk) before its status was written: not_started everywhere ----

CREATION_ORDER = (
    "procedure_text",
    "procedure_file",
    "procedure_sha256",
    "bench_config",
    "mode",
    "duts",
    "sim_config",
    "seed",
)  # what `bench run` writes after the version stamps, before 'running'


def _stopped_creation(run: Path, tiny: Path, keys: int) -> None:
    """The store a full disk leaves after the first ``keys`` meta writes of `bench run` (no status)."""
    from bench.data.store import RunStore

    src = RunStore.open(tiny, readonly=True)
    meta = src.all_meta()
    src.close()
    store = RunStore.create(run)
    for k in CREATION_ORDER[:keys]:
        store.set_meta(k, meta[k])
    store.close()


@pytest.mark.parametrize("keys", [3, 6, 8], ids=["after_procedure", "after_duts", "before_status"])
def test_a_store_whose_creation_stopped_reads_as_not_started_in_every_command(keys, tiny_store, tmp_path, capsys):
    """A 160 KB tmpfs filled during `bench run` left a store with its procedure but no status: `status`
    crashed (TypeError), `resume` too (AttributeError), `lot add` added nothing with exit 0, `runs` a blank."""
    from bench.control.runsummary import summarize

    runs = tmp_path / "runs"
    run = runs / "r"
    _stopped_creation(run, tiny_store, keys)
    out = tmp_path / "o"
    out.mkdir()
    before = _snapshot(run)
    rc, text = call_cli(["status", str(run), "--json"], capsys)
    info = json.loads(text[text.index("{") :])
    assert rc == 0 and info["status"] == "not_started" and info["stored_status"] is None, text
    assert "bench run" in info["message"]
    rc, text = call_cli(["status", str(run)], capsys)
    assert rc == 0 and "not_started" in text and "Traceback" not in text, text
    rc, text = call_cli(["runs", str(runs)], capsys)
    assert rc == 0 and "not_started" in text, text
    assert summarize(run).status == "not_started"  # the dashboard's summary
    refusing = [
        ["lot", "add", str(out / "lot.duckdb"), str(run)],
        ["fit", str(run), "--json", str(out / "f.json")],
        ["report", str(run), "-o", str(out / "rep")],
        ["export", str(run), "--csv", str(out / "r.csv")],
        ["diagnose", str(run), "--json", str(out / "d.json")],
    ]
    if keys < 8:  # with everything but its status it resumes, as any not_started run does
        refusing += [["resume", str(run)], ["resume", str(run), "--bench", str(tmp_path / "bench.yaml")]]
    for args in refusing:
        rc, text = call_cli(args, capsys)
        flat = " ".join(text.split())
        assert rc == 2 and "not_started" in flat and "allowed" in flat and "Traceback" not in flat, (args, text)
        assert _snapshot(run) == before, f"{args[0]} changed the store"
    assert list(out.iterdir()) == []  # no lot database, no output


@pytest.mark.parametrize("option", ["plan", "--sim-config"])
def test_a_csv_given_for_a_yaml_file_is_quoted_short_in_the_error(option, tmp_path, capsys):
    """A text file that is no YAML mapping is one long scalar: the error quotes its start and length, not all of it."""
    csv = tmp_path / "log.csv"
    csv.write_text("t,rate\n" + "".join(f"{i},{i * 0.5}\n" for i in range(5000)))
    runs = tmp_path / "runs"
    args = ["plan", str(csv)] if option == "plan" else ["run", str(SMOKE), "--sim", "--sim-config", str(csv)]
    rc, err = call_cli([*args, "--runs", str(runs)] if option != "plan" else args, capsys)
    assert rc == 2 and str(csv) in err and "found the string 't,rate" in err, err
    assert "characters); allowed:" in err and len(err) < 1000, err[:2000]
    assert not runs.exists()


def test_a_run_refused_for_an_unreachable_instrument_leaves_no_store_and_names_the_key(tmp_path, capsys):
    """Nothing was sent, so nothing is kept (the name stays free); the error names the bench config and key."""
    from bench.config.simconfig import load_sim_config
    from bench.core.clock import VirtualClock
    from bench.sim.simbench import SimulatedBench

    sim = SimulatedBench(load_sim_config(None), VirtualClock())
    cfg = sim.bench_config()
    sim.close()
    cfg.pop("simulator", None)
    cfg["chamber"].update(transport="tcp", host="127.0.0.1", port=1)  # nothing listens on port 1
    for name in ("rate_table", "daq"):  # the closed simulator's pty paths may be another test's by now
        cfg[name]["port"] = str(tmp_path / f"no-{name}")
    bench = tmp_path / "bench.yaml"
    bench.write_text(yaml.safe_dump(cfg))
    runs = tmp_path / "runs"
    args = ["run", str(SMOKE), "--bench", str(bench), "--runs", str(runs), "--name", "deadbench", "--no-guard"]
    for _ in range(2):  # the same name again: no --replace needed
        rc, err = call_cli([*args, "--quiet"], capsys)
        assert rc == 2 and f"{bench}: key 'chamber.port'" in err and "cannot connect" in err, err
        assert not (runs / "deadbench").exists()


def test_a_serial_that_is_another_duts_folder_name_is_refused_naming_its_key(tmp_path, capsys):
    """A report and an export put each DUT in a folder named by its serial, or ``ch03`` without one: one each."""
    proc = tmp_path / "clash.yaml"
    proc.write_text(
        "procedure: clash\ntemperatures_c: [25]\nsoak: {duration: 1 min}\n"
        "dut: {channels: [{channel: 1, serial: ch03}, {channel: 2, serial: B-2}, 3]}\n"
        "sweep: {rates_dps: [0, 10], settle: 1 s, dwell: 2 s}\n"
    )
    runs = tmp_path / "runs"
    rc, err = call_cli(["run", str(proc), "--sim", "--runs", str(runs), "--quiet"], capsys)
    assert rc == 2 and f"{proc}:4:" in err and "dut.channels[0].serial" in err and "ch03" in err, err
    assert not runs.exists()
    proc.write_text(proc.read_text().replace("serial: ch03", "serial: ch04"))  # no DUT on channel 4: no clash
    assert call_cli(["plan", str(proc)], capsys)[0] == 0


def test_the_output_ledger_is_no_output_and_a_damaged_one_is_an_error_naming_it(tiny_store, tmp_path, capsys):
    from bench.data.outputs import MANIFEST

    ledger = tmp_path / MANIFEST
    rc, err = call_cli(["export", str(tiny_store), "--csv", str(ledger), "--overwrite"], capsys)
    assert rc == 2 and MANIFEST in err and "--csv" in err, err
    assert not ledger.exists()
    csv = tmp_path / "r.csv"
    assert call_cli(["export", str(tiny_store), "--csv", str(csv)], capsys)[0] == 0 and ledger.is_file()
    ledger.write_text("{not json")
    before = csv.read_bytes()
    rc, err = call_cli(["export", str(tiny_store), "--csv", str(csv)], capsys)
    assert rc == 2 and str(ledger) in err and "damaged output ledger" in err, err
    assert ledger.read_text() == "{not json" and csv.read_bytes() == before


def test_the_report_of_a_run_whose_dut_folders_clash_is_refused_before_anything_is_written(tmp_path, capsys):
    """A run recorded before serials were checked against folder names (serial ch03 beside channel 3)."""
    from bench.data.store import RunStore

    proc = tmp_path / "two.yaml"
    proc.write_text(
        "procedure: two\ntemperatures_c: [25]\nsoak: {duration: 1 min}\n"
        "dut: {channels: [{channel: 1, serial: A-1}, 3]}\nsweep: {rates_dps: [0, 10], settle: 1 s, dwell: 2 s}\n"
    )
    runs = tmp_path / "runs"
    assert call_cli(["run", str(proc), "--sim", "--runs", str(runs), "--name", "old", "--quiet"], capsys)[0] == 0
    store = RunStore.open(runs / "old")
    store.set_meta("duts", [{"channel": 1, "serial": "ch03"}, {"channel": 3, "serial": None}])
    store.set_meta("procedure_text", store.meta("procedure_text").replace("serial: A-1", "serial: ch03"))
    store.close()
    out = tmp_path / "out"
    rc, err = call_cli(["report", str(runs / "old"), "-o", str(out)], capsys)
    assert rc == 2 and "folder names clash" in err and "ch03" in err and "--dut" in err, err
    assert ".staging" not in err and not out.exists(), err


def test_a_failed_move_of_a_multi_dut_report_names_the_output_not_the_staging_folder(tmp_path, capsys, monkeypatch):
    import os

    proc = tmp_path / "two.yaml"
    proc.write_text(
        "procedure: two\ntemperatures_c: [25]\nsoak: {duration: 1 min}\n"
        "dut: {channels: [1, 3]}\nsweep: {rates_dps: [0, 10], settle: 1 s, dwell: 2 s}\n"
    )
    runs = tmp_path / "runs"
    assert call_cli(["run", str(proc), "--sim", "--runs", str(runs), "--name", "two", "--quiet"], capsys)[0] == 0

    def refuse(src, dst):
        raise PermissionError(13, "Permission denied", str(src))

    monkeypatch.setattr(os, "replace", refuse)
    out = tmp_path / "out"
    rc, err = call_cli(["report", str(runs / "two"), "-o", str(out)], capsys)
    assert rc == 2 and ".staging" not in err and f"{out}/ch01/" in err, err
    assert not out.exists()
