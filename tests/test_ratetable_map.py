"""Rate-table command maps: byte-exact replays of the driver's and the double's exchanges, for each
map, and the map loader's refusals (each naming the file, line and key).

The replays are written as the wire shows them, independent of the map: they pin what the driver
sends and how the double answers, so a map edit that changes a byte is seen here.
"""

from __future__ import annotations

import textwrap
import time

import pytest
import serial

from bench.clock import VirtualClock
from bench.errors import InputError, InstrumentError, ProtocolError
from bench.physics import TableParams
from drivers.ratetable.commandmap import builtin_maps, load_command_map
from drivers.ratetable.driver import RateTableDriver
from drivers.ratetable.sim import TableDouble, TableModel
from test_drivers_protocol import ScriptedSerialPeer

import numpy as np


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
    assert out["status"] == {"servo_on": True, "moving": False, "at_rate": True, "fault": False,
                             "watchdog_tripped": False, "word": 5}
    assert out["done"] is True


@pytest.mark.parametrize("name", ["aerosmith"])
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


@pytest.mark.parametrize("name", ["aerosmith"])
def test_values_outside_the_map_are_refused_before_sending(name):
    peer = ScriptedSerialPeer([b"T\r\n>" if name == "aerosmith" else b"T\n"])
    drv = RateTableDriver(peer.path, timeout_s=0.5, retries=0, max_rate_dps=1e6, max_accel_dps2=1e6,
                          command_map=name).open()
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


# -- the loader: maps are validated, errors name the place ------------------------------------------------

def test_builtin_maps_load_and_unknown_names_are_listed():
    assert "aerosmith" in builtin_maps()
    for name in builtin_maps():
        assert load_command_map(name).name == name
    with pytest.raises(InputError) as e:
        load_command_map("acutrol")
    assert "acutrol" in str(e.value) and "aerosmith" in str(e.value)


def _with(tmp_path, old: str, new: str):
    text = (load_command_map("aerosmith").source and open(load_command_map("aerosmith").source).read())
    assert old in text
    path = tmp_path / "bad.yaml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize("old,new,key", [
    ("header: JOG", "header: STA", "commands.status.header"),
    ("header: JOG", "header: JOG X", "commands.rate_mode.header"),
    ("format: \".4f\", min: -10000", "format: \"%f\", min: -10000", "commands.rate_mode.args[0].format"),
    ("{name: dps, type: float", "{name: rate, type: float", "commands.rate_mode.args"),
    ("    reply: integer", "    reply: text", "commands.status.reply"),
    ("moving: 2,", "moving: 3,", "status_bits.moving"),
    ("- {command: stop}", "- {command: rate}", "stop_sequence[0].command"),
    ("- {command: stop}", "- {command: servo, args: {enabled: 1}}", "stop_sequence[0].args.enabled"),
    ("  clear_fault:\n", "  reset:\n", "commands.reset"),
    ("prompt: \">\"", "prompt: null", "framing.prompt"),
    ("style: inline", "style: stream", "errors.style"),
])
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
