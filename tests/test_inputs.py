"""How every reader takes an input file (bench/core/inputs.py, docs/recording-csv.md "Reading").

A regular file only, bounded; UTF-8 with an optional byte-order mark, a bad byte named by line and
column; plain decimal numbers; the import's log inside the mapping's folder. Each bad input exits 2
naming the file (and line, key or option) and writes nothing."""

from __future__ import annotations

import contextlib
import os
import threading
import warnings
from pathlib import Path

import pytest

from bench.core.errors import InputError
from tests.test_bad_inputs import call_cli

HEADER = "time_s,chamber_setpoint_c,chamber_temp_c,rate_cmd_dps,gyro_mv,gyro_temp_c\n"
MAP = """
time: {column: t, format: s}
columns:
  gyro: {column: w, unit: °/s}
  gyro_temp: {column: temp, unit: °C}
  chamber_temp: {column: temp, unit: °C}
  chamber_setpoint: {column: temp, unit: °C}
  rate: {constant: 0, unit: °/s}
"""
LOG_MAP = (
    MAP.replace("chamber_temp: {column: temp, unit: °C}", "chamber_temp: {log: c, unit: °C}")
    + """
log:
  file: FILE
  time: {column: t, format: s}
  pairing: {by: time, offset_s: 0}
"""
)


def _recording(path: Path, rows: int = 5, cell: str | None = None) -> Path:
    """A small valid recording CSV; ``cell`` replaces gyro_mv of the second row (line 3, column 5)."""
    lines = [f"{i},25,25,0,{cell if (cell is not None and i == 1) else 2500 + i},25\n" for i in range(rows)]
    path.write_text(HEADER + "".join(lines), encoding="utf-8")
    return path


def _source(folder: Path) -> tuple[Path, Path]:
    """A foreign recording and its log, both valid, for `bench import`."""
    src = folder / "src.csv"
    src.write_text("t,w,temp\n" + "".join(f"{i},0.1,25\n" for i in range(5)))
    log = folder / "log.csv"
    log.write_text("t,c\n" + "".join(f"{i},24\n" for i in range(5)))
    return src, log


def _run_against_fifo(fifo: Path, args: list[str], capsys) -> tuple[int, str]:
    """``call_cli(args)`` in a thread; a reader that opens the FIFO blocks there, so after 20 s the FIFO is
    fed EOF until the command returns, and the test fails saying it blocked (instead of hanging)."""
    result: list = []
    t = threading.Thread(target=lambda: result.append(call_cli(args, capsys)), daemon=True)
    t.start()
    t.join(20)
    if t.is_alive():
        while t.is_alive():  # release every open of the read end: a writer that closes at once is EOF
            with contextlib.suppress(OSError):
                os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
            t.join(0.05)
        pytest.fail(f"{args[0]} opened the FIFO {fifo} and blocked on it")
    return result[0]


def _commands(bad: Path, tmp: Path) -> list[tuple[list[str], Path | None]]:
    """Every reader of a delimited file, given ``bad``: (command, the output it must not write)."""
    src, _log = _source(tmp)
    (tmp / "m.yaml").write_text(MAP)
    (tmp / "ml.yaml").write_text(LOG_MAP.replace("FILE", "log.csv"))
    return [
        (["fit", str(bad), "--json", str(tmp / "f.json")], tmp / "f.json"),
        (["report", str(bad), "-o", str(tmp / "rep")], tmp / "rep"),
        (["import", str(bad), "--map", str(tmp / "m.yaml"), "-o", str(tmp / "i.csv")], tmp / "i.csv"),
        (
            ["import", str(src), "--map", str(tmp / "ml.yaml"), "--log", str(bad), "-o", str(tmp / "j.csv")],
            tmp / "j.csv",
        ),
        (["plan", str(bad)], None),
    ]


# --- item 4: only regular files are read, and never more than the limit ------------------------------


def test_a_device_is_refused_by_every_reader_before_it_is_read(tmp_path, capsys):
    """/dev/null stands in for /dev/zero: a device, but one that ends if a reader does read it."""
    for args, out in _commands(Path("/dev/null"), tmp_path):
        rc, err = call_cli(args, capsys)
        flat = " ".join(err.split())
        assert rc == 2 and "/dev/null" in flat and "not a regular file" in flat and "a device" in flat, (args, err)
        assert out is None or not out.exists()


def test_a_fifo_is_refused_by_every_reader_without_blocking(tmp_path, capsys):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    for args, out in _commands(fifo, tmp_path):
        rc, err = _run_against_fifo(fifo, args, capsys)
        flat = " ".join(err.split())
        assert rc == 2 and "pipe" in flat and "FIFO" in flat, (args, err)
        assert out is None or not out.exists()


def test_no_reader_holds_more_than_its_limit(tmp_path, monkeypatch):
    from bench.core import inputs
    from bench.data.recording import read_csv

    f = _recording(tmp_path / "r.csv", rows=50)
    with pytest.raises(InputError, match="at most 100 bytes"):
        inputs.read_bounded(f, "recording", 100)
    read = []
    real = os.fdopen

    class Spy:  # the read asks for at most limit + 1 bytes, however large the file says it is
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

        def read(self, n=-1):
            read.append(n)
            return self.fh.read(n)

    monkeypatch.setattr(inputs.os, "fdopen", lambda fd, mode: Spy(real(fd, mode)))
    monkeypatch.setattr("bench.data.recording.MAX_BYTES", 10_000)
    read_csv(f)
    assert read == [10_001]


# --- item 10: one plain-decimal rule, byte-order marks, line and column of a bad byte ---------------------


@pytest.mark.parametrize("cell", ["2_5.00", "0.0_5", "\u0662\u0665", "0x19", "1_000"])
def test_a_cell_that_is_not_a_plain_decimal_is_refused_by_every_reader(cell, tmp_path, capsys):
    from bench.data.recording import read_csv

    with pytest.raises(InputError) as e:
        read_csv(_recording(tmp_path / "r.csv", cell=cell))
    assert "r.csv:3:5" in str(e.value) and "plain decimal" in str(e.value)

    table = tmp_path / "sum.csv"
    table.write_text(
        f"temperature_c,direction,scale_factor\n-20,forward,24.1\n0,forward,{cell}\n20,forward,24.2\n", encoding="utf-8"
    )
    rc, err = call_cli(["fit", str(table), "--json", str(tmp_path / "f.json")], capsys)
    assert rc == 2 and "sum.csv:3:3" in err and "plain decimal" in err, err
    assert not (tmp_path / "f.json").exists()

    src = tmp_path / "src.csv"
    src.write_text(f"t,w,temp\n0,0.1,25\n1,{cell},25\n", encoding="utf-8")
    (tmp_path / "m.yaml").write_text(MAP)
    rc, err = call_cli(["import", str(src), "--map", str(tmp_path / "m.yaml"), "-o", str(tmp_path / "o.csv")], capsys)
    assert rc == 2 and "src.csv:3:2" in err and "plain decimal" in err and "columns.gyro" in err, err
    assert not (tmp_path / "o.csv").exists()


def test_the_procedure_reader_holds_yaml_numbers_to_the_same_rule(tmp_path):
    from bench.config.procedure import load_procedure

    base = (
        "procedure: p\ntemperatures_c: [25]\nsoak: {duration: 1 min}\n"
        "sweep: {rates_dps: [0, RATE], settle: 1 s, dwell: 1 s}\n"
    )
    for bad in ("1_0", "0x10", "010"):
        (tmp_path / "p.yaml").write_text(base.replace("RATE", bad))
        with pytest.raises(InputError, match="plain decimal"):
            load_procedure(tmp_path / "p.yaml")
    for good in ("10", "10.5", "-1.5e+1", "0.5"):
        (tmp_path / "p.yaml").write_text(base.replace("RATE", good))
        load_procedure(tmp_path / "p.yaml")


def test_a_byte_order_mark_is_accepted_by_every_reader(tmp_path, capsys):
    from bench.data.recording import read_csv

    rec = tmp_path / "bom.csv"
    rec.write_bytes(b"\xef\xbb\xbf" + _recording(tmp_path / "plain.csv").read_bytes())
    assert len(read_csv(rec)) == 5
    table = tmp_path / "sum.csv"
    table.write_bytes(
        b"\xef\xbb\xbftemperature_c,direction,scale_factor\n-20,forward,24.1\n0,forward,24\n20,forward,24.2\n"
    )
    rc, out = call_cli(["fit", str(table)], capsys)
    assert (rc == 0 and "k(T)" in out) or "forward" in out, out


def test_a_byte_that_is_not_utf8_is_named_by_line_and_column(tmp_path, capsys):
    from bench.data.recording import read_csv

    f = tmp_path / "r.csv"
    f.write_bytes(HEADER.encode() + b"0,25,25,0,2500,25\n1,25,25,0,25\xff0,25\n")
    with pytest.raises(InputError) as e:
        read_csv(f)
    assert "r.csv:3:13" in str(e.value) and "0xff" in str(e.value) and "UTF-8" in str(e.value)
    rc, err = call_cli(["fit", str(f)], capsys)  # the header check reads only line 1: the reader names line 3
    assert rc == 2 and "r.csv:3:13" in err, err
    head = tmp_path / "h.csv"
    head.write_bytes(b"time_s,chamber\xe9\n")
    rc, err = call_cli(["fit", str(head)], capsys)
    assert rc == 2 and "h.csv:1:15" in err and "0xe9" in err, err


def test_a_one_row_recording_is_a_clean_error_without_warnings(tmp_path, capsys):
    one = _recording(tmp_path / "one.csv", rows=1)
    for args in (["fit", str(one)], ["report", str(one), "-o", str(tmp_path / "rep")]):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a numpy RuntimeWarning would be raised here
            rc, err = call_cli(args, capsys)
        assert rc == 2 and "one.csv" in err and "Warning" not in err and "Traceback" not in err, (args, err)


def test_a_summary_header_that_matches_none_lists_the_summary_headers(tmp_path, capsys):
    table = tmp_path / "sum.csv"
    table.write_text("temperature_c,direction,scale_factr\n-20,forward,24.1\n")
    rc, err = call_cli(["fit", str(table)], capsys)
    flat = " ".join(err.split())
    assert rc == 2 and "sum.csv:1" in flat and "temperature_c,direction,scale_factor" in flat, err
    assert "time_s" not in flat and "gyro_mv" not in flat


# --- item 11: the import's log, and its line numbers -----------------------------------------------------


@pytest.mark.parametrize("name", ["/etc/passwd", "../outside.csv", "link.csv"])
def test_a_mapping_may_not_name_a_log_outside_its_folder(name, tmp_path, capsys):
    folder = tmp_path / "maps"
    folder.mkdir()
    src, _log = _source(tmp_path)
    (tmp_path / "outside.csv").write_text("t,c\nsecret first line,1\n")
    (folder / "link.csv").symlink_to(tmp_path / "outside.csv")
    mapping = folder / "m.yaml"
    mapping.write_text(LOG_MAP.replace("FILE", name))
    rc, err = call_cli(["import", str(src), "--map", str(mapping), "-o", str(tmp_path / "o.csv")], capsys)
    flat = " ".join(err.split())
    assert rc == 2 and "m.yaml:" in flat and "log.file" in flat and "outside the mapping's folder" in flat, err
    assert "root:" not in flat and "secret" not in flat  # nothing of that file is echoed
    assert not (tmp_path / "o.csv").exists()


def test_a_log_inside_the_mapping_folder_or_given_on_the_command_line_is_read(tmp_path, capsys):
    from bench.data.recording import read_csv

    src, log = _source(tmp_path)
    folder = tmp_path / "maps"
    (folder / "logs").mkdir(parents=True)
    (folder / "logs" / "log.csv").write_text(log.read_text())
    (folder / "m.yaml").write_text(LOG_MAP.replace("FILE", "logs/log.csv"))
    rc, err = call_cli(["import", str(src), "--map", str(folder / "m.yaml"), "-o", str(tmp_path / "a.csv")], capsys)
    assert rc == 0, err
    (folder / "far.yaml").write_text(LOG_MAP.replace("FILE", "../../elsewhere.csv"))
    rc, err = call_cli(
        ["import", str(src), "--map", str(folder / "far.yaml"), "--log", str(log), "-o", str(tmp_path / "b.csv")],
        capsys,
    )
    assert rc == 0, err  # --log names the file: it may be anywhere
    assert (read_csv(tmp_path / "a.csv").columns["chamber_temp_c"] == 24).all()
    (folder / "beside.yaml").write_text(LOG_MAP.replace("FILE", "log.csv"))  # log.csv is beside SRC, not the mapping
    rc, err = call_cli(
        ["import", str(src), "--map", str(folder / "beside.yaml"), "-o", str(tmp_path / "c.csv")], capsys
    )
    flat = " ".join(err.split())
    assert rc == 2 and "log.file" in flat and f"give --log {log}" in flat, err


@pytest.mark.parametrize("end", ["\r\n", "\r\r\n"], ids=["crlf", "cr_crlf"])
def test_line_numbers_of_a_crlf_file_are_the_editors(end, tmp_path, capsys):
    src = tmp_path / "s.csv"
    src.write_bytes(end.join(["t,w,temp", "0,0.1,25", "1,0.1,25", "2,oops,25", ""]).encode())
    (tmp_path / "m.yaml").write_text(MAP)
    rc, err = call_cli(["import", str(src), "--map", str(tmp_path / "m.yaml"), "-o", str(tmp_path / "o.csv")], capsys)
    assert rc == 2 and "s.csv:4:2" in err, err
    src.write_bytes(end.join(["t,w,temp", "0,0.1,25", "1,0.1,25", "2,0.1,500", ""]).encode())
    rc, err = call_cli(["import", str(src), "--map", str(tmp_path / "m.yaml"), "-o", str(tmp_path / "o.csv")], capsys)
    assert rc == 2 and "s.csv:4:" in err and "500" in err, err
    rec = tmp_path / "r.csv"
    rec.write_bytes(_recording(tmp_path / "lf.csv", cell="x").read_bytes().replace(b"\n", end.encode()))
    rc, err = call_cli(["fit", str(rec)], capsys)
    assert rc == 2 and "r.csv:3:5" in err, err
