"""Issue 20, item 2: the SCPI instruments' own lock (SYSTem:LOCK) as a second line of defence behind
the host-local instrument lock: a controller on another PC (here: a session that bypasses the
flock) is refused by the instrument and changes nothing; the lock goes at the end of a run and
when a controller's connection drops."""

from __future__ import annotations

import pytest
import pyvisa
import yaml

from bench.config.benchconfig import bench_from_dict
from bench.config.instrumentchoice import instrument_choice
from bench.control.instruments import open_instruments, open_scpi_daq
from bench.core.errors import InputError
from drivers.scpi.visa import InstrumentLocked


@pytest.fixture
def visa():
    rm = pyvisa.ResourceManager("@py")
    opened = []

    def open_(resource: str):
        inst = rm.open_resource(resource, read_termination="\n", write_termination="\n", timeout=2000)
        opened.append(inst)
        return inst

    yield open_
    for inst in opened:
        inst.close()


def scpi_bench(sim, **section) -> dict:
    cfg = sim.bench_config(daq="scpi", dut_power="scpi")
    cfg["daq"]["scpi"].update(section)
    cfg["dut_power"].update(section)
    return bench_from_dict(cfg)


def released(sim) -> bool:
    """Both doubles unlocked, once their servers have read what the closed connections sent."""
    return sim.scanner.wait_unlocked(2.0) and sim.supply.wait_unlocked(2.0)


def other_pc(bench: dict):
    """A second controller as from another PC: the host-local flock is not taken (bypassed), so only
    the instruments themselves can refuse it."""
    return open_scpi_daq(bench, instrument_choice(bench), None, retries=0)


@pytest.mark.slow
def test_a_second_controller_is_refused_by_the_instruments_lock_and_changes_nothing(sim):
    bench = scpi_bench(sim)
    run = open_instruments(bench, sim.clock, lambda k, m: None)
    try:
        run.daq.power({1})
        run.daq.set_sample_rate(10)
        run.daq.start()
        before = {
            "scan": list(sim.scanner.scan_list),
            "scanning": sim.scanner.scanning,
            "outputs": {n: (o.on, o.volts, o.amps) for n, o in sim.supply.outputs.items()},
        }
        n_scanner, n_supply = len(sim.scanner.received), len(sim.supply.received)
        with pytest.raises(InstrumentLocked) as exc:
            other_pc(bench)
        text = str(exc.value)
        assert text.startswith("daq:") and sim.scanner.resource in text and "SIM-DAQ970A" in text
        assert "SYST:LOCK:OWN? says LAN127.0.0.1:" in text  # the owner, as the instrument names it
        # the refused controller sent identification, the request and the owner query: nothing else
        assert sim.scanner.received[n_scanner:] == ["*IDN?", "SYST:LOCK:REQ?", "SYST:LOCK:OWN?"]
        assert sim.supply.received[n_supply:] == []

        # one that ignores the refusal (a plain driver that never asks for the lock) changes nothing
        from drivers.scpi.scanner import ScanChannels, ScannerDriver
        from drivers.scpi.supply import SupplyDriver

        rogue_scan = ScannerDriver(sim.scanner.resource, [ScanChannels(1, 105, 106)], retries=0, timeout_s=0.3).open()
        rogue_psu = SupplyDriver(sim.supply.resource, {1: 1, 2: 2}, retries=0, timeout_s=0.3).open()
        try:
            rogue_scan.identify(), rogue_psu.identify()
            for attempt in (lambda: rogue_scan.start(), lambda: rogue_psu.power(()), lambda: rogue_psu.configure()):
                with pytest.raises(Exception, match="Command protected"):
                    attempt()
        finally:
            rogue_scan.close(), rogue_psu.close()
        after = {
            "scan": list(sim.scanner.scan_list),
            "scanning": sim.scanner.scanning,
            "outputs": {n: (o.on, o.volts, o.amps) for n, o in sim.supply.outputs.items()},
        }
        assert after == before and before["scanning"] and before["outputs"][1][0]
        assert sim.scanner.refused[0] == "ABOR" and sim.supply.refused[0].startswith("OUTP OFF")
        # the run's own sessions see none of the intruder's errors and carry on
        st = run.daq.status()
        assert st["streaming"] and st["powered"] == (1,)
        run.daq.stop()
        run.daq.power(())
    finally:
        run.close()
    assert released(sim)
    assert sim.supply.received[-1] == "SYST:LOCK:REL"  # given back last, after the outputs went off


def test_a_plain_pyvisa_client_sees_the_lock_the_run_holds_until_it_ends(sim, visa):
    bench = scpi_bench(sim)
    run = open_instruments(bench, sim.clock, lambda k, m: None)
    try:
        for double in (sim.scanner, sim.supply):
            other = visa(double.resource)
            assert other.query("*IDN?").strip() == double.identity  # queries are still answered
            assert other.query("SYST:LOCK:REQ?").strip() == "+0"
            assert other.query("SYST:LOCK:OWN?").strip() != other.query("SYST:LOCK:NAME?").strip()
            other.write("*RST")
            assert (
                other.query("SYST:ERR?").strip() == '-203,"Command protected; Instrument locked by another I/O session"'
            )
            assert other.query("SYST:ERR?").strip() == '+0,"No error"'
            other.write("SYST:LOCK:REL")  # not its lock: no effect
            assert double.lock_owner is not None
        assert int(visa(sim.scanner.resource).query("STAT:OPER:COND?")) & 1024  # bit 10: locked
        run.daq.power({1})  # the run's own commands are unaffected
        assert sim.supply.outputs[1].on
        run.daq.power(())
    finally:
        run.close()
    assert released(sim)
    for double in (sim.scanner, sim.supply):
        other = visa(double.resource)
        assert other.query("SYST:LOCK:REQ?").strip() == "+1"
        other.write("SYST:LOCK:REL")


@pytest.mark.slow
def test_a_dead_controllers_lock_goes_with_its_connection_and_a_reconnect_takes_it_again(sim, visa):
    bench = scpi_bench(sim)
    run = open_instruments(bench, sim.clock, lambda k, m: None)
    scanner_session = run.daq.sampler.session
    owner = sim.scanner.lock_owner
    assert owner is not None and scanner_session.locked
    # a time-out: the session reconnects, is identified again and asks for the lock again first
    from drivers.faults import FaultEvent

    sim.faults.events.append(FaultEvent("daq_no_reply", sim.clock.now(), None, 1))
    scanner_session.timeout_s = 0.3
    assert scanner_session.ask("points") is not None
    assert sim.scanner.lock_owner is not None and sim.scanner.lock_owner is not owner
    assert sim.scanner.received[-3:] == ["*IDN?", "SYST:LOCK:REQ?", "DATA:POIN?"]
    # the controller dies: its sockets close without a release, and the instruments free the lock
    for part in (run.daq.sampler, run.daq.power_device):
        part.session.disconnect()
    assert sim.scanner.wait_unlocked(2.0) and sim.supply.wait_unlocked(2.0)
    run.close()  # the rest of the dead controller goes too (its ports, its flocks): nothing is left to release
    assert "SYST:LOCK:REL" not in sim.scanner.received + sim.supply.received
    # the next controller (a guardian, a resumed run) gets it at once
    again = open_instruments(bench, sim.clock, lambda k, m: None)
    try:
        assert again.daq.sampler.session.locked and again.daq.power_device.session.locked
    finally:
        again.close()


def test_a_lock_taken_by_another_in_the_reconnect_gap_is_refused(sim, visa):
    bench = scpi_bench(sim)
    run = open_instruments(bench, sim.clock, lambda k, m: None)
    try:
        session = run.daq.power_device.session
        # the connection drops under the session (a cable, a switch), which does not know it yet: only its
        # transport can be closed for that, and the lock goes with it
        session._inst.close()
        assert sim.supply.wait_unlocked(2.0)
        assert visa(sim.supply.resource).query("SYST:LOCK:REQ?").strip() == "+1"  # someone else takes it
        session.timeout_s = 0.3
        with pytest.raises(InstrumentLocked, match="locked by another session"):
            run.daq.power(())
        assert not session.locked
    finally:
        run.close()


def test_lock_false_or_a_model_without_a_lock_sends_nothing_of_it(sim):
    bench = scpi_bench(sim, lock=False)
    assert instrument_choice(bench).scanner.lock is False and instrument_choice(bench).supply.lock is False
    run = open_instruments(bench, sim.clock, lambda k, m: None)
    run.daq.power(())
    run.close()
    sim.scanner.identity = sim.scanner.identity.replace("DAQ970A", "34970A")  # a model that has none
    bench = scpi_bench(sim)
    run = open_instruments(bench, sim.clock, lambda k, m: None)
    try:
        assert not run.daq.sampler.session.locked and run.daq.power_device.session.locked
    finally:
        run.close()
    assert released(sim)
    assert not any(t.startswith("SYST:LOCK") for t in sim.scanner.received)
    assert [t for t in sim.supply.received if t.startswith("SYST:LOCK")] == ["SYST:LOCK:REQ?", "SYST:LOCK:REL"]


@pytest.mark.parametrize(
    "where, value, key",
    [("scanner", "yes", "daq.scpi.lock"), ("supply", 1, "dut_power.lock"), ("supply", None, "dut_power.lokc")],
)
@pytest.mark.slow
def test_the_lock_switch_is_validated_like_every_key(sim, where, value, key):
    cfg = sim.bench_config(daq="scpi", dut_power="scpi")
    section = cfg["daq"]["scpi"] if where == "scanner" else cfg["dut_power"]
    section[key.rsplit(".", 1)[1]] = value if value is not None else False
    with pytest.raises(InputError) as exc:
        bench_from_dict(cfg)
    assert f"key '{key}'" in str(exc.value) and ("true or false" in str(exc.value) or "unknown key" in str(exc.value))


def test_bench_check_exits_2_naming_the_instrument_address_and_owner(sim, visa, tmp_path, capsys):
    from bench.cli import main

    (tmp_path / "bench.yaml").write_text(yaml.safe_dump(sim.bench_config(daq="scpi", dut_power="scpi")))
    holder = visa(sim.supply.resource)  # another PC's controller holds the supply
    assert holder.query("SYST:LOCK:REQ?").strip() == "+1"
    owner = holder.query("SYST:LOCK:NAME?").strip().strip('"')
    n = len(sim.supply.received)
    assert main(["check", str(tmp_path / "bench.yaml")]) == 2
    err = capsys.readouterr().err
    assert "dut_power" in err and sim.supply.resource in err and owner in err, err
    assert sim.supply.received[n:] == ["*IDN?", "SYST:LOCK:REQ?", "SYST:LOCK:OWN?"]
    assert sim.scanner.wait_unlocked(2.0)  # the scanner it had locked was given back


def test_the_safe_state_is_written_first_and_the_lock_given_back_last(sim):
    """The guardian's path (and the engine's): open, lock, the safe state's writes and read-back, then
    the release at close: no window in which the bench is unlocked but not yet safe."""
    from bench.config.procedure import load_procedure
    from bench.control.safestate import apply_safe_state
    from tests.conftest import ROOT

    bench = scpi_bench(sim)
    inst = open_instruments(bench, sim.clock, lambda k, m: None, partial=True)
    inst.daq.power({1, 2})
    plan = load_procedure(ROOT / "procedures" / "smoke.yaml")
    try:
        outcome = apply_safe_state(inst, bench, plan.settings, sim.clock.sleep, sim.clock.now, attempts=2)
    finally:
        inst.close()
    assert released(sim)
    assert outcome.verified and not any(o.on for o in sim.supply.outputs.values())
    sent = sim.supply.received
    assert sent[-1] == "SYST:LOCK:REL" and sent.count("SYST:LOCK:REL") == 1
    assert max(i for i, t in enumerate(sent) if t.startswith("OUTP OFF")) < len(sent) - 1
    assert sim.scanner.received[-1] == "SYST:LOCK:REL"
