"""Interoperability with Modbus implementations we did not write.

* mbpoll (Debian) reads and writes the simulated chamber over TCP;
* minimalmodbus reads it over RTU through a socat pty pair;
* our chamber driver reads a pyModbusTCP server loaded with an F4 register image.
Skips name the missing package; CI installs them (.ci/run).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from drivers.chamber.driver import ChamberDriver
from drivers.chamber.sim import ChamberDouble


def _need(tool: str):
    if shutil.which(tool) is None:
        pytest.skip(f"{tool} not installed (apt-get install {tool}); .ci/run installs it")


def test_mbpoll_reads_and_writes_simulated_chamber(sim):
    _need("mbpoll")
    port = str(sim.chamber.port)
    out = subprocess.run(
        ["mbpoll", "-m", "tcp", "-p", port, "-a", "1", "-0", "-r", "100", "-c", "1", "-1", "127.0.0.1"],
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert out.returncode == 0, out.stderr
    assert "[100]: \t230" in out.stdout or "[100]:\t230" in out.stdout.replace(" ", "")  # 23.0 °C, 1 decimal
    out = subprocess.run(
        ["mbpoll", "-m", "tcp", "-p", port, "-a", "1", "-0", "-r", "300", "-1", "127.0.0.1", "--", "350"],
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert out.returncode == 0, out.stderr
    assert sim.plant.setpoint_c == pytest.approx(35.0)
    out = subprocess.run(
        ["mbpoll", "-m", "tcp", "-p", port, "-a", "1", "-0", "-r", "100", "-1", "127.0.0.1", "--", "5"],
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert out.returncode != 0 or "Illegal data address" in out.stdout + out.stderr


def test_minimalmodbus_over_socat_pty_pair(sim):
    _need("socat")
    minimalmodbus = pytest.importorskip("minimalmodbus")
    d = Path(tempfile.mkdtemp())
    a, b = d / "server", d / "client"
    proc = subprocess.Popen(
        ["socat", f"pty,raw,echo=0,link={a}", f"pty,raw,echo=0,link={b}"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        for _ in range(100):
            if a.exists() and b.exists():
                break
            time.sleep(0.02)  # waiting for an external process to create its ptys, not pacing the test
        double = ChamberDouble(sim.chamber_model, "watlow_f4", transport="rtu", serial_port=os.path.realpath(a))
        try:
            inst = minimalmodbus.Instrument(str(b), 1)
            inst.serial.baudrate = 9600
            inst.serial.timeout = 1.0
            assert inst.read_register(606) == 1
            assert inst.read_register(100, 1, signed=True) == pytest.approx(23.0)
            inst.write_register(300, 40.0, 1, signed=True)
            assert sim.plant.setpoint_c == pytest.approx(40.0)
        finally:
            double.close()
    finally:
        proc.terminate()
        proc.wait(5)


def test_driver_reads_a_pymodbustcp_server_with_an_f4_image():
    mod = pytest.importorskip("pyModbusTCP.server")
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    server = mod.ModbusServer(host="127.0.0.1", port=port, no_block=True)
    server.start()
    try:
        db = server.data_bank
        image = {
            100: (-405) & 0xFFFF,
            101: 0,
            103: 0,
            107: 0,
            200: 0,
            300: (-400) & 0xFFFF,
            319: 0,
            602: (-700) & 0xFFFF,
            603: 1800,
            606: 1,
            901: 1,
        }
        for addr, word in image.items():
            db.set_holding_registers(addr, [word])
        drv = ChamberDriver("watlow_f4", port=port, timeout_s=2).open()
        try:
            assert drv.temperature() == pytest.approx(-40.5)
            assert drv.setpoint() == pytest.approx(-40.0)
            drv.set_setpoint(25.0)
            assert db.get_holding_registers(300, 1) == [250]
        finally:
            drv.close()
    finally:
        server.stop()
