"""Rate-table command maps: byte-exact replays of the driver's and the double's exchanges, for each
map, and the map loader's refusals (each naming the file, line and key).

The replays are written as the wire shows them, independent of the map: they pin what the driver
sends and how the double answers, so a map edit that changes a byte is seen here.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.core.clock import VirtualClock
from bench.core.errors import InputError, InstrumentError, ProtocolError
from bench.physics.model import TableParams
from drivers.ratetable.commandmap import builtin_maps, load_command_map
from drivers.ratetable.driver import RateTableDriver
from drivers.ratetable.sim import TableDouble, TableModel
from tests.test_drivers_protocol import ScriptedSerialPeer

# -- the driver against scripted peers: what goes on the wire -----------------------------------------

AEROSMITH_SESSION = [  # (what the driver sends, what the table answers)
    (b"VER\r\n", b"ACME 1-axis\r\n>"),
    (b"WDT0.0\r\n", b">"),
    (b"SRV1\r\n", b">"),
    (b"ACL20.0000\r\n", b">"),
    (b"JOG-12.5000\r\n", b">"),
    (b"PVE\r\n", b"-12.4990\r\n>"),
    (b"PPO\r\n", b"181.2500\r\n>"),
    (b"STA\r\n", b"5\r\n>"),
    (b"MCO0.0500\r\n", b"1\r\n>"),
    (b"STO\r\n", b">"),
    (b"SRV0\r\n", b">"),
    (b"CLR\r\n", b">"),
]


def _drive_session(drv: RateTableDriver) -> dict:
    out = {"identity": drv.identify()}
    drv.set_watchdog(0.0)
    drv.servo(True)
    drv.set_acceleration(20.0)
    drv.run(-12.5)
    out["rate"] = drv.rate()
    out["position"] = drv.position()
    out["status"] = drv.status()
    out["done"] = drv.motion_complete(0.05)
    drv.stop()
    drv.servo(False)
    drv.clear_fault()
    return out


def test_aerosmith_driver_session_is_byte_exact():
    peer = ScriptedSerialPeer([reply for _, reply in AEROSMITH_SESSION])
    drv = RateTableDriver(peer.path, timeout_s=0.5, retries=0, command_map="aerosmith").open()
    try:
        out = _drive_session(drv)
    finally:
        drv.close()
    assert peer.received == [sent for sent, _ in AEROSMITH_SESSION]
    assert out["identity"] == "ACME 1-axis" and out["rate"] == -12.499 and out["position"] == 181.25
    assert out["status"] == {
        "servo_on": True,
        "moving": False,
        "at_rate": True,
        "fault": False,
        "watchdog_tripped": False,
        "word": 5,
    }
    assert out["done"] is True


@pytest.mark.parametrize("name", ["aerosmith", "scpi_table"])
def test_nothing_but_identify_is_sent_before_identification(name):
    peer = ScriptedSerialPeer([b">"])
    drv = RateTableDriver(peer.path, timeout_s=0.2, retries=0, command_map=name).open()
    try:
        for action in (lambda: drv.servo(True), drv.stop, drv.rate, lambda: drv.set_watchdog(0.0), drv.status_word):
            with pytest.raises(InstrumentError, match="not been identified"):
                action()
        time.sleep(0.05)  # the peer's reader thread would have seen a line by now (a real device, not the clock)
        assert peer.received == []
    finally:
        drv.close()


@pytest.mark.parametrize("name", ["aerosmith", "scpi_table"])
def test_values_outside_the_map_are_refused_before_sending(name):
    peer = ScriptedSerialPeer([b"T\r\n>" if name == "aerosmith" else b"T\n"])
    drv = RateTableDriver(
        peer.path, timeout_s=0.5, retries=0, max_rate_dps=1e6, max_accel_dps2=1e6, command_map=name
    ).open()
    try:
        drv.identify()
        sent = list(peer.received)
        with pytest.raises(InputError) as e:
            drv.run(20000.0)
        assert "commands.rate_mode.dps" in str(e.value) and "[-10000, 10000]" in str(e.value)
        with pytest.raises(InputError, match=r"commands.watchdog.seconds"):
            drv.set_watchdog(-1.0)
        with pytest.raises(InputError, match=r"\(0, 10000\]"):
            drv.set_acceleration(20000.0)
        assert peer.received == sent
    finally:
        drv.close()


SCPI_SESSION = [  # settings are joined to the error query; the answer is the queue's head
    (b"*IDN?\n", b"ACME,RT-1,42,2.1\n"),
    (b"SYST:COMM:WDOG 0.0;:SYST:ERR?\n", b'0,"No error"\n'),
    (b"OUTP:STAT ON;:SYST:ERR?\n", b'+0,"No error"\n'),
    (b"SOUR:ACC 20.0000;:SYST:ERR?\n", b'0,"No error"\n'),
    (b"SOUR:RATE -12.5000;:SYST:ERR?\n", b'0,"No error"\n'),
    (b"MEAS:RATE?\n", b"-12.4990\n"),
    (b"MEAS:POS?\n", b"181.2500\n"),
    (b"STAT:OPER:COND?\n", b"5\n"),
    (b"SOUR:RATE:SETT? 0.0500\n", b"1\n"),
    (b"ABOR;:SYST:ERR?\n", b'0,"No error"\n'),
    (b"OUTP:STAT OFF;:SYST:ERR?\n", b'0,"No error"\n'),
    (b"OUTP:PROT:CLE;:SYST:ERR?\n", b'0,"No error"\n'),
]


def test_scpi_driver_session_is_byte_exact():
    peer = ScriptedSerialPeer([reply for _, reply in SCPI_SESSION])
    drv = RateTableDriver(peer.path, timeout_s=0.5, retries=0, command_map="scpi_table").open()
    try:
        out = _drive_session(drv)
    finally:
        drv.close()
    assert peer.received == [sent for sent, _ in SCPI_SESSION]
    assert out["identity"] == "ACME,RT-1,42,2.1" and out["rate"] == -12.499 and out["position"] == 181.25
    assert out["status"]["at_rate"] and out["status"]["servo_on"] and not out["status"]["moving"]
    assert out["done"] is True


def test_scpi_refusal_from_the_error_queue_is_raised_with_the_reason_named():
    peer = ScriptedSerialPeer([b"ACME,RT-1,42,2.1\n", b'-221,"Settings conflict;servo off"\n', b"24\n"])
    drv = RateTableDriver(peer.path, timeout_s=0.5, retries=3, command_map="scpi_table").open()
    try:
        drv.identify()
        with pytest.raises(ProtocolError) as e:
            drv.run(5.0)
    finally:
        drv.close()
    assert "-221 Settings conflict;servo off" in str(e.value) and "watchdog tripped (status word 24)" in str(e.value)
    assert peer.received[1:] == [b"SOUR:RATE 5.0000;:SYST:ERR?\n", b"STAT:OPER:COND?\n"]  # refused once, not retried


def test_scpi_setting_answered_by_something_else_is_retried_as_garbled():
    faults = []
    peer = ScriptedSerialPeer([b"ACME\n", b"12.0\n", b'0,"No error"\n'])
    drv = RateTableDriver(
        peer.path, timeout_s=0.5, retries=2, command_map="scpi_table", on_fault=lambda k, m: faults.append(m)
    ).open()
    try:
        drv.identify()
        drv.stop()
    finally:
        drv.close()
    assert len(faults) == 1 and "not an error-queue answer" in faults[0]
    assert peer.received[1:] == [b"ABOR;:SYST:ERR?\n"] * 2


# -- the double: what it answers, byte for byte --------------------------------------------------------


def _double(name: str, clock: VirtualClock) -> TableDouble:
    model = TableModel(TableParams(rate_noise_dps=0.0), clock, np.random.default_rng(1))
    return TableDouble(model, clock, command_map=name)


def _exchange(port: serial.Serial, line: bytes, end: bytes) -> bytes:
    port.write(line)
    return port.read_until(end)


AEROSMITH_DOUBLE = [  # (sent, answered): a refusal names the reason in the map's format
    (b"JOG5\r\n", b"?6 servo off\r\n>"),
    (b"SRV2\r\n", b"?3 SRV takes 0 or 1\r\n>"),
    (b"srv1\r\n", b">"),
    (b"JOGx\r\n", b"?3 bad number 'x'\r\n>"),
    (b"JOG400\r\n", b"?4 rate outside +-300.0\r\n>"),
    (b"XYZ\r\n", b"?2 unknown command 'XYZ'\r\n>"),
    (b"ACL10\r\n", b">"),
    (b"JOG5\r\n", b">"),
    (b"STA\r\n", b"3\r\n>"),
    (b"MCO\r\n", b"0\r\n>"),
    (b"WDT-1\r\n", b"?4 seconds -1 outside [0, 86400]\r\n>"),
    (b"STO\r\n", b">"),
]


def test_aerosmith_double_answers_byte_exact():
    clock = VirtualClock()
    double = _double("aerosmith", clock)
    port = serial.serial_for_url(double.path, timeout=1.0)
    try:
        assert _exchange(port, b"VER\r\n", b">") == double.ident.encode() + b"\r\n>"
        got = [(sent, _exchange(port, sent, b">")) for sent, _ in AEROSMITH_DOUBLE]
        assert got == AEROSMITH_DOUBLE
        clock.advance(10.0)
        assert _exchange(port, b"STA\r\n", b">") == b"5\r\n>" and _exchange(port, b"PVE\r\n", b">") == b"0.0000\r\n>"
    finally:
        port.close()
        double.close()
    assert [line for _, line in double.model.commands][:3] == ["VER", "JOG5", "SRV2"]


SCPI_DOUBLE = [  # (sent, answered); None: a setting without the error query answers nothing
    (b"SOUR:RATE 5;:SYST:ERR?\n", b'-221,"Settings conflict;servo off"\n'),
    (b"OUTP:STAT 2;:SYST:ERR?\n", None),  # a command error: the rest of the line is not executed
    (b"SYST:ERR?\n", b'-104,"Data type error;OUTP:STAT takes OFF or ON"\n'),
    (b"outp:stat on\n", None),
    (b"SYST:ERR?\n", b'0,"No error"\n'),
    (b"SOUR:RATE 400;:SYST:ERR?\n", b'-222,"Data out of range;rate outside +-300.0"\n'),
    (b"SOUR:ACC 10;:SOUR:RATE 5;:SYST:ERR?\n", b'0,"No error"\n'),
    (b"STAT:OPER:COND?;MEAS:POS?\n", b"3;0.0000\n"),
    (b"SOUR:RATE:SETT?\n", b"0\n"),
    (b"FOO:BAR 1;:SYST:ERR?\n", None),
    (b"SYST:ERR?\n", b"-113,\"Undefined header;unknown command 'FOO:BAR'\"\n"),
    (b"SYST:COMM:WDOG -1;:SYST:ERR?\n", b'-222,"Data out of range;seconds -1 outside [0, 86400]"\n'),
    (b"ABOR;:SYST:ERR?\n", b'0,"No error"\n'),
]


@pytest.mark.slow
def test_scpi_double_answers_byte_exact_and_keeps_its_error_queue():
    clock = VirtualClock()
    double = _double("scpi_table", clock)
    port = serial.serial_for_url(double.path, timeout=0.2)
    try:
        assert _exchange(port, b"*IDN?\n", b"\n") == double.ident.encode() + b"\n"
        got = [(sent, _exchange(port, sent, b"\n") or None) for sent, _ in SCPI_DOUBLE]
    finally:
        port.close()
        double.close()
    assert got == SCPI_DOUBLE
    assert double.ident.startswith("GYROBENCH,SIM-RATE-TABLE-SCPI,")


# -- the loader: maps are validated, errors name the place ------------------------------------------------


def test_builtin_maps_load_and_unknown_names_are_listed():
    assert "aerosmith" in builtin_maps()
    for name in builtin_maps():
        assert load_command_map(name).name == name
    with pytest.raises(InputError) as e:
        load_command_map("acutrol")
    assert "acutrol" in str(e.value) and "aerosmith" in str(e.value)


def _with(tmp_path, old: str, new: str):
    text = Path(load_command_map("aerosmith").source).read_text()
    assert old in text
    path = tmp_path / "bad.yaml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    "old,new,key",
    [
        ("header: JOG", "header: STA", "commands.status.header"),
        ("header: JOG", "header: JOG X", "commands.rate_mode.header"),
        ('format: ".4f", min: -10000', 'format: "%f", min: -10000', "commands.rate_mode.args[0].format"),
        ("{name: dps, type: float", "{name: rate, type: float", "commands.rate_mode.args"),
        ("    reply: integer", "    reply: text", "commands.status.reply"),
        ("moving: 2,", "moving: 3,", "status_bits.moving"),
        ("- {command: stop}", "- {command: rate}", "stop_sequence[0].command"),
        ("- {command: stop}", "- {command: servo, args: {enabled: 1}}", "stop_sequence[0].args.enabled"),
        ("  clear_fault:\n", "  reset:\n", "commands.reset"),
        ('prompt: ">"', "prompt: null", "framing.prompt"),
        ("style: inline", "style: stream", "errors.style"),
    ],
)
def test_a_bad_map_is_refused_naming_file_line_and_key(tmp_path, old, new, key):
    path = _with(tmp_path, old, new)
    with pytest.raises(InputError) as e:
        load_command_map(str(path))
    text = str(e.value)
    assert str(path) in text and f"key '{key}'" in text, text
    assert e.value.place.line is not None, text


def test_a_map_missing_a_command_names_it(tmp_path):
    path = _with(tmp_path, "  clear_fault:\n    header: CLR\n    doc: clear a fault (and a latched watchdog bit)\n", "")
    with pytest.raises(InputError) as e:
        load_command_map(str(path))
    assert "no clear_fault" in str(e.value) and "key 'commands'" in str(e.value)


# -- the same driver and double run a full smoke dry run with either map ---------------------------------


def _smoke(tmp_path, name: str):
    from bench.config.benchconfig import bench_from_dict
    from bench.config.procedure import load_procedure
    from bench.config.simconfig import load_sim_config
    from bench.control.engine import Engine
    from bench.control.instruments import open_instruments
    from bench.data.store import RunStore
    from bench.sim.simbench import SimulatedBench
    from tests.conftest import ROOT

    clock = VirtualClock()
    cfg = load_sim_config(None)
    cfg.table_map = name
    sim = SimulatedBench(cfg, clock)
    bench = bench_from_dict(sim.bench_config())
    store = RunStore.create(tmp_path / name)
    engines: list = []
    inst = open_instruments(bench, clock, lambda k, m: engines and engines[0].on_fault(k, m))
    engine = Engine(load_procedure(ROOT / "procedures" / "smoke.yaml"), bench, clock, store, inst)
    engines.append(engine)
    try:
        status = engine.run()
        state = sim.state()
    finally:
        inst.close()
        sim.close()
    return status, store.dwells(), state, [line for _, line in sim.table_model.commands], sim.table.map


@pytest.mark.slow
def test_either_map_runs_the_smoke_dry_run_sending_only_what_the_map_declares(tmp_path):
    runs = {name: _smoke(tmp_path, name) for name in ("aerosmith", "scpi_table")}
    for name, (status, _dwells, state, lines, cmap) in runs.items():
        assert status == "completed", name
        assert abs(state["table_rate_dps"]) < 1e-6 and not state["table_servo"]
        assert lines[0] == cmap.line("identify")  # identified before anything else was sent
        parts = [p for line in lines for p in (line.split(cmap.framing.compound) if cmap.framing.compound else [line])]
        undeclared = [p for p in parts if cmap.match(p.strip()) is None]
        assert undeclared == [], name
        roles = {cmap.match(p.strip())[0].name for p in parts}
        assert {"identify", "servo", "acceleration", "rate_mode", "stop", "rate", "status", "watchdog"} <= roles
        safe = lines[lines.index(cmap.setting_line("servo", False)) - 10 :]
        assert all(line in safe for line in (cmap.setting_line(r, *a.values()) for r, a in cmap.stop_sequence))
    (_, a, _, a_lines, _), (_, b, _, b_lines, _) = runs["aerosmith"], runs["scpi_table"]
    assert a_lines != b_lines  # two command styles on the wire …

    def strip(d):
        return d.temperature_sp_c, d.rate_cmd_dps, d.n_samples, d.lost_frames, d.table_rate_meas_dps

    assert [strip(d) for d in a] == [strip(d) for d in b]  # … and the same campaign recorded


@pytest.mark.slow
def test_a_dry_run_on_the_scpi_table_from_the_command_line(tmp_path, capsys):
    from tests.conftest import ROOT
    from tests.test_bad_inputs import call_cli

    sim_yaml = tmp_path / "sim.yaml"
    sim_yaml.write_text("table:\n  map: scpi_table\n")
    rc, out = call_cli(
        [
            "run",
            str(ROOT / "procedures" / "smoke.yaml"),
            "--sim",
            "--sim-config",
            str(sim_yaml),
            "--runs",
            str(tmp_path / "runs"),
            "--name",
            "s",
            "--quiet",
        ],
        capsys,
    )
    assert rc == 0 and "VERIFIED by read-back" in out, out
    from bench.data.store import RunStore

    meta = RunStore.open(tmp_path / "runs" / "s").meta("bench_config")
    assert meta["rate_table"]["map"] == "scpi_table"


# -- bench config and sim config select the map by name ----------------------------------------------------

BENCH = "chamber: {transport: tcp, port: 502}\nrate_table: {port: /dev/ttyUSB0%s}\ndaq: {port: /dev/ttyUSB1}\n"


@pytest.mark.parametrize(
    "extra,key,allowed",
    [
        (", map: acutrol", "rate_table.map", "aerosmith | scpi_table"),
        (", map: ../elsewhere/table.yaml", "rate_table.map", "aerosmith | scpi_table"),
        (", map: scpi_table, max_rate_dps: 20000", "rate_table.max_rate_dps", "[-10000, 10000] (map scpi_table"),
        (", watchdog: 48 h", "rate_table.watchdog", "[0, 86400] (map aerosmith"),
    ],
)
def test_bench_config_refuses_a_bad_table_map_naming_the_key_and_allowed(tmp_path, extra, key, allowed):
    from bench.config.benchconfig import load_bench

    path = tmp_path / "bench.yaml"
    path.write_text(BENCH % extra)
    with pytest.raises(InputError) as e:
        load_bench(path)
    text = str(e.value)
    assert f"{path}:2:" in text and f"key '{key}'" in text and allowed in text, text


def test_bench_config_selects_a_map_by_name_or_by_a_path_beside_it(tmp_path):
    from bench.config.benchconfig import load_bench

    path = tmp_path / "bench.yaml"
    path.write_text(BENCH % ", map: scpi_table")
    assert load_bench(path)["rate_table"]["map"] == "scpi_table"
    path.write_text(BENCH % "")
    assert load_bench(path)["rate_table"]["map"] == "aerosmith"
    own = tmp_path / "maps" / "ours.yaml"
    own.parent.mkdir()
    own.write_text(Path(load_command_map("scpi_table").source).read_text().replace("name: scpi_table", "name: ours"))
    path.write_text(BENCH % ", map: maps/ours.yaml")
    loaded = load_bench(path)["rate_table"]["map"]
    assert loaded == str(own) and load_command_map(loaded).name == "ours"
    own.write_text(own.read_text().replace('header: "ABOR"', 'header: "AB OR"'))
    with pytest.raises(InputError, match=r"ours.yaml:\d+:\d+: key 'commands.stop.header'"):
        load_bench(path)


# -- the protocol doc is the maps -----------------------------------------------------------------------


def test_protocol_doc_is_generated_from_the_maps():
    from drivers.ratetable.docgen import render
    from tests.conftest import ROOT

    doc = (ROOT / "docs" / "ratetable-protocol.md").read_text()
    assert doc == render(), (
        "docs/ratetable-protocol.md is stale: python -m drivers.ratetable.docgen > docs/ratetable-protocol.md"
    )
    for name in builtin_maps():
        cmap = load_command_map(name)
        assert f"## `{name}`" in doc
        for cmd in cmap.commands.values():
            assert f"`{cmd.header}" in doc


# -- faults, wrong maps, and an independent client ------------------------------------------------------


class _OneFault:
    """A fault plan that injects ``kind`` into the table's next request, once."""

    def __init__(self, kind: str):
        self.kind = kind

    def take(self, instrument: str, t: float):
        kind, self.kind = self.kind, None
        return kind


@pytest.mark.parametrize("name", ["aerosmith", "scpi_table"])
@pytest.mark.parametrize("fault", ["serial_garbage", "serial_no_reply"])
@pytest.mark.slow
def test_a_garbled_or_lost_answer_is_retried_with_either_map(name, fault):
    clock = VirtualClock()
    double = _double(name, clock)
    seen = []
    drv = RateTableDriver(
        double.path, timeout_s=0.2, retries=2, command_map=name, on_fault=lambda k, m: seen.append(m)
    ).open()
    try:
        drv.identify()
        double.faults = _OneFault(fault)
        drv.servo(True)
        assert drv.status()["servo_on"]
    finally:
        drv.close()
        double.close()
    assert len(seen) == 1 and ("garbled" in seen[0] or "within" in seen[0]), seen


@pytest.mark.parametrize("configured,spoken", [("aerosmith", "scpi_table"), ("scpi_table", "aerosmith")])
def test_a_table_speaking_another_map_is_never_driven(configured, spoken):
    clock = VirtualClock()
    double = _double(spoken, clock)
    drv = RateTableDriver(double.path, timeout_s=0.2, retries=1, command_map=configured).open()
    try:
        with pytest.raises(InstrumentError):
            drv.identify()
            drv.servo(True)  # an answer that passed for an identity: the first setting still fails
    finally:
        drv.close()
        double.close()
    assert not double.model.servo


def test_wrong_identity_on_the_scpi_table_is_refused_after_idn_alone():
    from bench.config.benchconfig import bench_from_dict
    from bench.config.simconfig import load_sim_config
    from bench.control.instruments import IdentityMismatch, open_instruments
    from bench.sim.simbench import SimulatedBench

    clock = VirtualClock()
    cfg = load_sim_config(None)
    cfg.table_map = "scpi_table"
    sim = SimulatedBench(cfg, clock)
    try:
        raw = sim.bench_config()
        raw["rate_table"]["identity"] = "^ACUTROL"
        with pytest.raises(IdentityMismatch) as e:
            open_instruments(bench_from_dict(raw), clock, lambda k, m: None)
        assert "SIM-RATE-TABLE-SCPI" in str(e.value)
        assert [line for _, line in sim.table_model.commands] == ["*IDN?"]
    finally:
        sim.close()


def test_a_plain_pyvisa_client_drives_the_scpi_table_double():
    """pyvisa with pyvisa-py over the pty, written from SCPI conventions alone: the double is a real
    SCPI-style instrument, not one that only our driver understands."""
    pyvisa = pytest.importorskip("pyvisa")
    clock = VirtualClock()
    double = _double("scpi_table", clock)
    rm = pyvisa.ResourceManager("@py")
    inst = rm.open_resource(f"ASRL{double.path}::INSTR", write_termination="\n", read_termination="\n", timeout=1000)
    try:
        maker, model, _serial_no, _firmware = inst.query("*IDN?").split(",")
        assert (maker, model) == ("GYROBENCH", "SIM-RATE-TABLE-SCPI")
        inst.write("SOUR:RATE 10")
        assert inst.query("SYST:ERR?") == '-221,"Settings conflict;servo off"'
        assert inst.query("SYST:ERR?") == '0,"No error"'
        inst.write(":OUTP:STAT ON;:SOUR:ACC 10;:SOUR:RATE 20")
        assert inst.query("SYST:ERR?") == '0,"No error"'
        clock.advance(1.0)
        assert inst.query_ascii_values("MEAS:RATE?")[0] == pytest.approx(10.0, abs=0.01)
        assert int(inst.query("STAT:OPER:COND?")) & 3 == 3  # servo on, moving
        inst.write("ABOR")
        assert inst.query("SYST:ERR?") == '0,"No error"'  # answered: the abort has been carried out
        clock.advance(3.0)
        assert inst.query("SOUR:RATE:SETT? 0.01") == "1"
    finally:
        inst.close()
        rm.close()
        double.close()


# -- what the driver writes, the double reads back ---------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(name=st.sampled_from(["aerosmith", "scpi_table"]), data=st.data())
@pytest.mark.slow
def test_every_value_within_the_map_reads_back_as_sent(name, data):
    cmap = load_command_map(name)
    role = data.draw(st.sampled_from([r for r, c in cmap.commands.items() if c.args]))
    values = []
    for a in cmap[role].args:
        if a.true_word:
            values.append(data.draw(st.booleans()))
        else:
            values.append(data.draw(st.floats(a.min, a.max, exclude_min=a.min_open, allow_nan=False)))
    line = cmap.setting_line(role, *values)
    parts = line.split(cmap.framing.compound) if cmap.framing.compound else [line]
    cmd, arg_text = cmap.match(parts[0].strip())
    assert cmd.name == role
    back = [a.decode(t) for a, t in zip(cmd.args, arg_text.split(","), strict=True)]
    for a, sent, got in zip(cmd.args, values, back, strict=True):
        if a.true_word:
            assert got is sent
        else:
            digits = int(a.format.strip(".f"))
            assert got == pytest.approx(sent, abs=0.5 * 10**-digits + 1e-9)
    assert all(cmap.match(p.strip()) is not None for p in parts[1:])


def test_the_driver_cannot_send_a_command_its_map_does_not_declare():
    peer = ScriptedSerialPeer([b"T\r\n>"])
    drv = RateTableDriver(peer.path, timeout_s=0.2, retries=0).open()
    try:
        drv.identify()
        with pytest.raises(InputError, match="not a command this map declares") as e:
            drv.command("home")
        assert "rate_mode" in str(e.value)
        with pytest.raises(InputError, match="wrong number of arguments"):
            drv.command("rate_mode")
        assert peer.received == [b"VER\r\n"]
    finally:
        drv.close()
