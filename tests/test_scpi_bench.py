"""The bench on the SCPI scanner and supply: config choice, dry runs, safe state, errors naming the key."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from bench.config.benchconfig import bench_from_dict, load_bench
from bench.config.instrumentchoice import DaqKind, InstrumentChoice, PowerKind, instrument_choice
from bench.config.procedure import load_procedure
from bench.config.simconfig import load_sim_config
from bench.control.engine import Engine
from bench.control.instruments import open_instruments
from bench.core.clock import VirtualClock
from bench.core.errors import InputError
from bench.data.store import RunStore
from bench.sim.simbench import SimulatedBench
from tests.conftest import ROOT, bench_cmd

SMOKE = ROOT / "procedures" / "smoke.yaml"


def run_smoke(tmp_path: Path, name: str, daq: str, dut_power: str, seed: int = 3, before=None):
    """smoke.yaml in process on the simulated bench, through the instruments ``daq``/``dut_power`` choose."""
    plan = load_procedure(SMOKE)
    clock = VirtualClock()
    cfg = load_sim_config(None)
    cfg.seed = seed
    sim = SimulatedBench(cfg, clock)
    bench = bench_from_dict(sim.bench_config(daq=daq, dut_power=dut_power))
    store = RunStore.create(tmp_path / name)
    store.set_meta("bench_config", bench)
    engines = []
    inst = open_instruments(bench, clock, lambda k, m: engines and engines[0].on_fault(k, m))
    engine = Engine(plan, bench, clock, store, inst)
    engines.append(engine)
    if before:
        before(engine, sim)
    try:
        status = engine.run()
        state = sim.state()
        counts = {
            "scanner": sim.scanner.readings_taken,
            "box": sim.daq.frames_sent,
            "supply": list(sim.supply.received),
        }
    finally:
        inst.close()
        sim.close()
    return status, store, state, engine, counts


@pytest.mark.slow
def test_scpi_scanner_and_supply_record_the_box_runs_samples(tmp_path):
    """The same procedure, sim config and seed through the SCPI scanner and supply record the same
    samples, status words included, as through the DAQ box: the engine gets one sample stream."""
    _, box, _, _, c_box = run_smoke(tmp_path, "box", "box", "daq")
    status, scpi, state, engine, c_scpi = run_smoke(tmp_path, "scpi", "scpi", "scpi")
    assert status == "completed"
    assert c_scpi["box"] == 0 and c_scpi["scanner"] > 0 and c_box["scanner"] == 0  # each run used its own
    assert any(t.startswith("OUTP ON") for t in c_scpi["supply"])
    dwells = scpi.dwells()
    assert len(dwells) == 10 and all(d.lost_frames == 0 for d in dwells)
    for a, b in zip(box.dwells(), dwells, strict=True):
        sa, sb = box.samples(a.step), scpi.samples(b.step)
        assert np.array_equal(sa[0], sb[0]) and np.array_equal(sa[1], sb[1]) and np.array_equal(sa[2], sb[2])
    assert engine.safe_outcome.verified and not any(state["dut_powered"]) and not state["daq_streaming"]
    power = next(a for a in engine.safe_outcome.actions if a.name == "DUT power")
    assert power.readback.startswith("power off")


@pytest.mark.slow
def test_box_samples_with_the_supply_powering_the_duts(tmp_path):
    def watch(engine, sim):
        sim.clock.subscribe(lambda t0, t1: seen.add(sim.dut_model.channels[0].powered))

    seen: set = set()
    status, store, _state, engine, counts = run_smoke(tmp_path, "mixed", "box", "scpi", before=watch)
    assert status == "completed" and engine.safe_outcome.verified
    assert True in seen  # the DUT was powered during the run, by the supply
    assert any(t.startswith("OUTP ON") for t in counts["supply"]) and counts["box"] > 0
    assert all(d.n_samples == d.seq_to - d.seq_from + 1 for d in store.dwells())


@pytest.mark.slow
def test_supply_output_that_stays_on_is_not_verified_safe(tmp_path):
    """The safe state reads the DUT power back from the supply: an output whose relay sticks is reported."""

    def stick(engine, sim):
        sim.supply.stuck_on = {1}

    _status, _store, state, engine, _ = run_smoke(tmp_path, "stuck", "scpi", "scpi", before=stick)
    assert not engine.safe_outcome.verified
    power = next(a for a in engine.safe_outcome.actions if a.name == "DUT power")
    assert not power.verified and "ch1" in power.readback
    assert state["dut_powered"][0]  # it really is still on


# -- the bench config's choice, typed and validated ---------------------------------------------------

BASE = "chamber: {transport: tcp, port: 502}\nrate_table: {port: /dev/ttyUSB0}\n"


def load(tmp_path: Path, text: str) -> dict:
    p = tmp_path / "bench.yaml"
    p.write_text(BASE + text)
    return load_bench(p)


def test_choice_is_typed_with_defaults(tmp_path):
    bench = load(
        tmp_path,
        "daq:\n  kind: scpi\n  channels: 3\n  scpi: {resource: 'TCPIP::10.0.0.5::5025::SOCKET'}\n"
        "dut_power: {kind: scpi, resource: 'TCPIP::10.0.0.6::5025::SOCKET'}\n",
    )
    choice = instrument_choice(bench)
    assert isinstance(choice, InstrumentChoice) and choice.daq is DaqKind.SCPI and choice.power is PowerKind.SCPI
    assert [(w.dut, w.rate, w.temp) for w in choice.scanner.channels] == [(1, 101, 102), (2, 103, 104), (3, 105, 106)]
    assert choice.supply.outputs == {1: 1, 2: 2, 3: 3} and choice.supply.voltage_v == 5.0
    box = instrument_choice(load(tmp_path, "daq: {port: /dev/ttyUSB1}\n"))
    assert box.daq is DaqKind.BOX and box.power is PowerKind.DAQ and box.scanner is None and box.supply is None


@pytest.mark.parametrize(
    "text, key",
    [
        ("daq: {baudrate: 9600}\n", "daq.port"),
        ("daq: {kind: scpi}\ndut_power: {kind: scpi, resource: 'TCPIP::h::5025::SOCKET'}\n", "daq.scpi.resource"),
        ("daq: {kind: scpi, scpi: {resource: 'not a resource'}}\n", "daq.scpi.resource"),
        ("daq: {kind: scpi, scpi: {resource: 'TCPIP::h::5025::SOCKET'}}\n", "dut_power.kind"),
        (
            (
                "daq: {port: /dev/ttyUSB1, watchdog: 10 min}\n"
                "dut_power: {kind: scpi, resource: 'TCPIP::h::5025::SOCKET'}\n"
            ),
            "daq.watchdog",
        ),
        (
            "daq: {kind: scpi, scpi: {resource: 'TCPIP::h::1::SOCKET', channels: [{dut: 1, rate: 101, temp: 101}]}}\n"
            "dut_power: {kind: scpi, resource: 'TCPIP::h::2::SOCKET'}\n",
            "daq.scpi.channels[0].temp",
        ),
        (
            "daq: {kind: scpi, scpi: {resource: 'TCPIP::h::1::SOCKET', channels: [{dut: 1, rate: 150, temp: 102}]}}\n"
            "dut_power: {kind: scpi, resource: 'TCPIP::h::2::SOCKET'}\n",
            "daq.scpi.channels[0].rate",
        ),
        (
            "daq: {port: /dev/ttyUSB1}\ndut_power: {kind: scpi, resource: 'TCPIP::h::2::SOCKET', "
            "outputs: [{dut: 1, output: 1}, {dut: 2, output: 1}]}\n",
            "dut_power.outputs[1].output",
        ),
        ("daq: {port: /dev/ttyUSB1}\ndut_power: {kind: usb}\n", "dut_power.kind"),
    ],
)
def test_contradictory_choice_is_refused_naming_the_key(tmp_path, text, key):
    with pytest.raises(InputError) as exc:
        load(tmp_path, text)
    assert exc.value.key == key, str(exc.value)
    assert "bench.yaml" in str(exc.value)


@pytest.mark.slow
def test_procedure_channel_without_a_supply_output_is_refused_by_plan(tmp_path):
    bench = tmp_path / "bench.yaml"
    bench.write_text(
        BASE + "daq: {port: /dev/ttyUSB1}\n"
        "dut_power: {kind: scpi, resource: 'TCPIP::h::2::SOCKET', outputs: [{dut: 2, output: 1}]}\n"
    )
    out = subprocess.run(
        bench_cmd() + ["plan", str(SMOKE), "--bench", str(bench)], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 2
    assert "dut.channels" in out.stderr and "dut_power.outputs" in out.stderr


@pytest.mark.slow
def test_bench_sim_serves_scpi_for_check_run_and_a_plain_script(tmp_path):
    """`bench sim --daq scpi --dut-power scpi` prints both VISA addresses and writes a bench config
    naming them; bench check identifies them, the smoke procedure runs on the wall clock through
    them, and the plain pyvisa script reads the scanner."""
    import signal
    import sys

    bench_yaml = tmp_path / "bench.yaml"
    proc = subprocess.Popen(
        bench_cmd()
        + ["sim", "--speed", "200", "--daq", "scpi", "--dut-power", "scpi", "--write-bench", str(bench_yaml)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        info = json.loads(proc.stdout.readline())
        for key in ("scpi_scanner", "scpi_supply"):
            assert info[key].startswith("TCPIP::127.0.0.1::") and info[key].endswith("::SOCKET")
        written = load_bench(bench_yaml)
        assert written["daq"]["scpi"]["resource"] == info["scpi_scanner"]
        assert written["dut_power"]["resource"] == info["scpi_supply"]
        out = subprocess.run(bench_cmd() + ["check", str(bench_yaml)], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stdout + out.stderr
        assert "SIM-DAQ9" in out.stdout and "DUT power" in out.stdout
        out = subprocess.run(
            bench_cmd()
            + [
                "run",
                str(SMOKE),
                "--bench",
                str(bench_yaml),
                "--time-scale",
                "200",
                "--runs",
                str(tmp_path / "runs"),
                "--name",
                "hw",
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert out.returncode == 0, out.stderr
        result = json.loads(out.stdout.strip().splitlines()[-1])
        assert result["status"] == "completed" and result["dwells"] == 10
        store = RunStore.open(tmp_path / "runs" / "hw")
        assert store.meta("mode") == "hardware"
        assert all(d.n_samples > 0.9 * (d.seq_to - d.seq_from + 1) for d in store.dwells())
        store.close()
        script = subprocess.run(
            [sys.executable, str(ROOT / "tests" / "interop" / "scpi_scan.py"), info["scpi_scanner"], "--sweeps", "3"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert script.returncode == 0 and script.stdout.strip().endswith('+0,"No error"'), script.stderr
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(10)


def test_docs_example_config_validates_and_every_declared_command_is_documented(tmp_path):
    import re

    from drivers.scpi.commands import SCANNER, SUPPLY

    doc = (ROOT / "docs" / "scpi-instruments.md").read_text()
    block = re.findall(r"```yaml\n(.*?)```", doc, re.S)[0]
    (tmp_path / "bench.yaml").write_text(block)
    choice = instrument_choice(load_bench(tmp_path / "bench.yaml"))
    assert choice.daq is DaqKind.SCPI and choice.power is PowerKind.SCPI
    assert choice.scanner.resource == "TCPIP::192.168.1.20::5025::SOCKET" and choice.supply.outputs == {1: 1, 2: 2}
    for command in list(SCANNER) + list(SUPPLY):
        head = command.template.split("{")[0].strip()
        assert f"`{head}" in doc, f"docs/scpi-instruments.md does not list {head}"
    readme = (ROOT / "README.md").read_text()
    assert "tests/interop/scpi_scan.py" in readme and "--daq scpi --dut-power scpi" in readme


@pytest.mark.slow
@pytest.mark.parametrize("count, status", [(2, "completed"), (10**6, "unsafe")])
def test_a_supply_answering_non_ascii_bytes_is_retried_then_comm_loss_never_a_crash(tmp_path, count, status):
    """Item 3 of issue 20: a few garbled replies are retried (the run completes); a supply that only
    answers garbage trips the comm-loss interlock, and its DUT power cannot be read back: unsafe (exit 3)."""
    from drivers.faults import FaultEvent

    def garble(engine, sim):
        sim.faults.events.append(FaultEvent("psu_garbage", 600.0, None, count))

    result, store, _state, engine, _ = run_smoke(tmp_path, "garbled", "box", "scpi", before=garble)
    assert result == status, store.meta("status_message")
    faults = [e for e in store.events("fault") if "garbled" in e["message"]]
    assert faults, [e["message"] for e in store.events("fault")][:5]
    if status == "unsafe":
        assert store.meta("status_before_alarm") == "aborted"
        assert any("comm" in e["message"] for e in store.events("interlock"))
        power = next(a for a in engine.safe_outcome.actions if a.name == "DUT power")
        assert not power.verified
        assert not [e for e in store.events("error") if "internal error" in e["message"]]
