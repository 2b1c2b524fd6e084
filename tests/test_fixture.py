"""A production fixture: N DUTs with serial numbers through procedure, DAQ protocol v2, run store, export and fit."""

from __future__ import annotations

import itertools
import json
import re
import struct

import numpy as np
import pytest

from bench.config.procedure import compile_procedure
from bench.core.errors import InputError
from bench.core.schema import load_yaml
from drivers.daq import protocol as P
from tests.test_bad_inputs import call_cli

BODY = (
    "temperatures_c: [25]\nsoak: {duration: 1 min}\n"
    "sweep: {rates_dps: [-20, -10, 0, 10, 20], settle: 2 s, dwell: 10 s}\ntable: {acceleration_dps2: 50}\n"
)


def fixture_procedure(channels_yaml: str) -> str:
    return "procedure: lot\ndut:\n  channels:\n" + channels_yaml + BODY


def _slots(n: int, first: int = 1) -> str:
    return "".join(f"    - {{channel: {c}, serial: SN-{c:04d}}}\n" for c in range(first, first + n))


# -- the channel model --------------------------------------------------------------------------


def test_sixteen_named_channels_compile_in_channel_order_with_their_serials():
    text = fixture_procedure("".join(f"    - {{channel: {c}, serial: SN-{c:04d}}}\n" for c in range(16, 0, -1)))
    plan = compile_procedure(load_yaml(text, "lot.yaml"))
    assert plan.channels == tuple(range(1, 17))
    assert [d.serial for d in plan.duts] == [f"SN-{c:04d}" for c in range(1, 17)]
    power = [s for s in plan.steps if s.kind == "dut_power"]
    assert all(s.channels == tuple(range(1, 17)) for s in power)


@pytest.mark.parametrize(
    "channels, line, key, allowed",
    [
        (_slots(17), r"lot.yaml:3", "dut.channels", "at most 16"),
        ("    - {channel: 17, serial: A}\n", r"lot.yaml:4", "dut.channels[0].channel", r"\[1, 16\]"),
        (
            "    - {channel: 3, serial: A}\n    - {channel: 3, serial: B}\n",
            r"lot.yaml:5",
            "dut.channels[1]",
            "each channel at most once",
        ),
        (
            "    - {channel: 1, serial: A}\n    - {channel: 2, serial: A}\n",
            r"lot.yaml:5",
            "dut.channels[1].serial",
            "a different serial",
        ),
        ("    - {channel: 1, serial: 'A/../../etc'}\n", r"lot.yaml:4", "dut.channels[0].serial", "A–Z a–z 0–9"),
        ("    - {channel: 1, serial: ''}\n", r"lot.yaml:4", "dut.channels[0].serial", "1–32 characters"),
        ("    - 0\n", r"lot.yaml:4", "dut.channels[0]", r"\[1, 16\]"),
    ],
)
def test_bad_fixture_channels_are_refused_naming_line_key_and_range(channels, line, key, allowed):
    with pytest.raises(InputError) as exc:
        compile_procedure(load_yaml(fixture_procedure(channels), "lot.yaml"))
    msg = str(exc.value)
    assert re.search(line + r"\b", msg) and f"key '{key}'" in msg and re.search(allowed, msg), msg


def _bench_yaml(daq_extra: str) -> str:
    return "chamber: {transport: tcp, port: 502}\nrate_table: {port: 'loop://'}\ndaq:\n  port: 'loop://'\n" + daq_extra


@pytest.mark.parametrize(
    "daq_extra, line, key, allowed",
    [
        ("  channels: 17\n", r"bench.yaml:5", "daq.channels", r"\[1, 16\]"),
        ("  channels: 4\n  duts:\n    - {channel: 5, serial: X1}\n", r"bench.yaml:7", "daq.duts[0]", "channels 1–4"),
        (
            "  channels: 4\n  duts:\n    - {channel: 1, serial: X1}\n    - {channel: 2, serial: X1}\n",
            r"bench.yaml:8",
            "daq.duts[1].serial",
            "a different serial",
        ),
        ("  channels: 4\n  duts:\n    - {channel: 1, serial: 'x y'}\n", r"bench.yaml:7", "daq.duts[0].serial", "A–Z"),
    ],
)
def test_bad_bench_fixture_is_refused_naming_line_key_and_range(tmp_path, daq_extra, line, key, allowed):
    from bench.config.benchconfig import load_bench

    f = tmp_path / "bench.yaml"
    f.write_text(_bench_yaml(daq_extra))
    with pytest.raises(InputError) as exc:
        load_bench(f)
    msg = str(exc.value)
    assert re.search(line + r"\b", msg) and f"key '{key}'" in msg and re.search(allowed, msg), msg


def test_bench_config_serials_fill_the_procedure_and_a_conflict_or_a_missing_channel_is_refused(tmp_path):
    from bench.config.benchconfig import load_bench
    from bench.config.benchplan import check_against_bench

    f = tmp_path / "bench.yaml"
    f.write_text(
        _bench_yaml("  channels: 4\n  duts:\n    - {channel: 1, serial: X1}\n    - {channel: 2, serial: X2}\n")
    )
    bench = load_bench(f)
    plan = compile_procedure(
        load_yaml(fixture_procedure("    - 1\n    - {channel: 2}\n    - {channel: 3, serial: P3}\n"), "lot.yaml")
    )
    check_against_bench(plan, bench)
    assert [(d.channel, d.serial) for d in plan.duts] == [(1, "X1"), (2, "X2"), (3, "P3")]
    clash = compile_procedure(load_yaml(fixture_procedure("    - {channel: 2, serial: OTHER}\n"), "lot.yaml"))
    with pytest.raises(InputError, match=r"lot.yaml:4.*two serial numbers for one DUT.*X2"):
        check_against_bench(clash, bench)
    beyond = compile_procedure(load_yaml(fixture_procedure("    - 1\n    - 5\n"), "lot.yaml"))
    with pytest.raises(InputError, match=r"lot.yaml:5.*channel 5.*channels 1–4"):
        check_against_bench(beyond, bench)


# -- DAQ protocol v2 ----------------------------------------------------------------------------


def test_v2_sample_frame_bytes_for_three_channels():
    raw = np.array([[8504, 2000, 1, 2, 16383, 3]], dtype=np.uint16)
    frame = P.encode_samples_n(np.array([7]), raw, np.array([0b101]), np.array([0b100]))
    assert len(frame) == P.sample_frame_len(3) == 26
    assert frame[:4] == b"\xa5\x5a\x02\x03"  # sync, type 0x02, three channels
    assert struct.unpack("<I", frame[4:8]) == (7,)
    assert struct.unpack("<6H", frame[8:20]) == (8504, 2000, 1, 2, 16383, 3)
    assert struct.unpack("<HH", frame[20:24]) == (0b101, 0b100)
    assert struct.unpack("<H", frame[24:26])[0] == P.crc16(frame[2:24])


def test_parser_hands_out_v1_and_v2_frames_alike_through_garbage_and_corruption():
    v1 = P.encode_samples(
        np.array([0]),
        np.array([10]),
        np.array([11]),
        np.array([12]),
        np.array([13]),
        np.array([P.FLAG_CH1_POWER | P.FLAG_CH2_POWER | P.FLAG_CH2_CLIP]),
    )
    parsed = P.StreamParser().feed(v1)[0][0]
    assert parsed["raw"].tolist() == [[10, 11, 12, 13]] and parsed["power"][0] == 3 and parsed["clip"][0] == 2
    seq = np.arange(40)
    raw = np.stack([seq + j for j in range(32)], axis=1).astype(np.uint16)
    data = bytearray(P.encode_samples_n(seq, raw, seq * 0 + 0xFFFF, seq * 0))
    data[5 * P.sample_frame_len(16) + 30] ^= 0xFF  # a payload byte of frame 5
    stream = b"\xa5\x5a\x02\x99junk" + bytes(data)  # a false sync with an impossible channel count first
    whole = P.StreamParser()
    rows = np.concatenate(whole.feed(stream)[0])
    assert rows["seq"].tolist() == [s for s in range(40) if s != 5] and whole.stats.crc_errors == 1
    assert np.array_equal(rows["raw"], raw[rows["seq"]])
    split, got = P.StreamParser(), []
    for i in range(0, len(stream), 13):  # arbitrary read boundaries
        got += split.feed(stream[i : i + 13])[0]
    assert np.concatenate(got)["seq"].tolist() == rows["seq"].tolist()


def test_status_reads_back_each_channel_and_power_beyond_a_smaller_box_is_refused(sim):
    from bench.config.simconfig import load_sim_config
    from bench.core.clock import VirtualClock
    from bench.core.errors import ProtocolError
    from bench.sim.simbench import SimulatedBench
    from drivers.daq.driver import DaqDriver

    drv = DaqDriver(sim.daq.path).open()
    try:
        drv.identify()
        assert drv.channels == len(sim.dut_model.channels) == 16
        drv.power([2, 9, 16])
        st = drv.status()
        assert st["powered"] == (2, 9, 16) and st["channels"] == 16
        assert [c.powered for c in sim.dut_model.channels] == [c in (2, 9, 16) for c in range(1, 17)]
        drv.power(())
        assert drv.status()["powered"] == ()
    finally:
        drv.close()
    cfg = load_sim_config(None)
    cfg.daq_channels = 4
    small = SimulatedBench(cfg, VirtualClock())
    drv = DaqDriver(small.daq.path).open()
    try:
        assert "channels=4" in drv.identify() and drv.channels == 4
        with pytest.raises(ProtocolError, match="bad argument"):
            drv.power([5])
        assert not any(c.powered for c in small.dut_model.channels)
    finally:
        drv.close()
        small.close()


# -- the simulated lot --------------------------------------------------------------------------


def test_lot_draws_are_reproducible_per_channel_and_spread_as_configured():
    from bench.config.simconfig import LotOutlier, LotSpread
    from bench.physics.model import GyroParams

    nominal, lot = GyroParams(), LotSpread(scale_factor_sd=0.004, bias_sd_mv=6.0, tempco_sd=0.1)
    assert np.array_equal(lot.draw(nominal, 1, 5).d, nominal.d) and lot.draw(nominal, 1, 5).v0_mv == nominal.v0_mv
    a, b = lot.draw(nominal, 9, 5), lot.draw(nominal, 9, 5)
    assert np.array_equal(a.d, b.d) and a.v0_mv == b.v0_mv  # the same DUT from the same seed
    assert not np.array_equal(lot.draw(nominal, 9, 6).d, a.d)  # another seed, another lot
    draws = [lot.draw(nominal, c, 5) for c in range(2, 602)]
    sf = np.array([g.d[0, 0] / nominal.d[0, 0] - 1 for g in draws])
    tc = np.array([g.d[0, 1] / nominal.d[0, 1] / (g.d[0, 0] / nominal.d[0, 0]) - 1 for g in draws])
    bias = np.array([g.v0_mv - nominal.v0_mv for g in draws])
    for x, sd in ((sf, 0.004), (tc, 0.1), (bias, 6.0)):
        assert abs(np.mean(x)) < 4 * sd / np.sqrt(len(x)) and 0.85 * sd < np.std(x) < 1.15 * sd
    odd = LotSpread(outlier=LotOutlier(channel=4, scale_factor=1.05, bias_mv=-30.0))
    plain, off = LotSpread().draw(nominal, 4, 5), odd.draw(nominal, 4, 5)
    assert np.allclose(off.d, plain.d * 1.05) and off.v0_mv == pytest.approx(plain.v0_mv - 30.0)


def test_a_dut_records_the_same_whichever_dut_channels_3_to_16_are_powered_besides():
    """Channels 3–16 have their own noise; channels 1–2 keep the two-channel box's shared stream
    (with the table's rate noise), so that one- and two-DUT runs reproduce earlier ones."""
    from bench.config.simconfig import load_sim_config
    from bench.sim.synth import synthesize

    cfg = load_sim_config(None)
    alone = synthesize(compile_procedure(load_yaml(fixture_procedure("    - 1\n    - 3\n"), "a.yaml")), cfg).for_dut(3)
    among = synthesize(
        compile_procedure(load_yaml(fixture_procedure("    - 1\n    - 3\n    - 9\n    - 16\n"), "b.yaml")), cfg
    ).for_dut(3)
    assert len(alone) > 500 and np.array_equal(alone["gyro_mv"], among["gyro_mv"])
    first = synthesize(compile_procedure(load_yaml(fixture_procedure("    - 1\n    - 3\n"), "c.yaml")), cfg).for_dut(1)
    assert not np.allclose(first["gyro_mv"], alone["gyro_mv"])  # each DUT its own parameters and noise
    one = synthesize(compile_procedure(load_yaml(fixture_procedure("    - 1\n"), "d.yaml")), cfg).for_dut(1)
    assert np.array_equal(one["gyro_mv"], first["gyro_mv"])  # channel 1 as before the fixture


# -- a lot through run, store, export and fit ---------------------------------------------------


@pytest.mark.slow
def test_a_lot_run_records_every_dut_with_its_serial_through_store_export_and_fit(tmp_path, capsys):
    from bench.data.store import RunStore

    proc, sim = tmp_path / "lot.yaml", tmp_path / "sim.yaml"
    proc.write_text(
        fixture_procedure("    - {channel: 7, serial: SN-0007}\n    - {channel: 1, serial: SN-0001}\n    - 2\n")
    )
    sim.write_text("lot: {outlier: {channel: 7, scale_factor: 1.05}}\n")
    rc, err = call_cli(
        ["run", str(proc), "--sim", "--sim-config", str(sim), "--runs", str(tmp_path), "--name", "lot", "--quiet"],
        capsys,
    )
    assert rc == 0, err
    run = tmp_path / "lot"
    store = RunStore.open(run, readonly=True)
    try:
        assert store.meta("duts") == [
            {"channel": 1, "serial": "SN-0001"},
            {"channel": 2, "serial": None},
            {"channel": 7, "serial": "SN-0007"},
        ]
        rec = store.dwells()[0]
        seq, raw, status = store.samples(rec.step)
        assert raw.shape == (len(seq), 6)  # three DUTs × (rate, temperature): nothing stored for the 13 others
        assert np.all(status & 0xFFFF == 0b1000011)  # channels 1, 2 and 7 powered
    finally:
        store.close()
    csv = tmp_path / "lot.csv"
    rc, err = call_cli(["export", str(run), "--csv", str(csv)], capsys)
    assert rc == 0, err
    duts = np.loadtxt(csv, delimiter=",", skiprows=1, usecols=6)
    assert sorted(set(duts.tolist())) == [1.0, 2.0, 7.0] and np.sum(duts == 7) == np.sum(duts == 1)
    fits = {}
    for dut in ("SN-0007", "1", "2"):
        out = tmp_path / f"fit-{dut}.json"
        rc, err = call_cli(["fit", str(run), "--dut", dut, "--json", str(out)], capsys)
        assert rc == 0, err
        fits[dut] = json.loads(out.read_text())
    assert (fits["SN-0007"]["dut"], fits["SN-0007"]["dut_serial"]) == (7, "SN-0007")
    assert (fits["2"]["dut"], fits["2"]["dut_serial"]) == (2, None)
    a0 = {k: v["k_of_omega"]["fit"]["coefficients"][0]["value"] for k, v in fits.items()}
    assert 1.03 < a0["SN-0007"] / a0["1"] < 1.07  # the outlier's +5 %, within the lot's spread
    assert abs(a0["2"] / a0["1"] - 1) < 0.02
    rc, err = call_cli(["fit", str(run), "--dut", "SN-0003"], capsys)
    assert rc == 2 and "no such DUT" in err and "1 (SN-0001), 2, 7 (SN-0007)" in err, err
    rc, err = call_cli(["fit", str(run)], capsys)
    assert rc == 2 and "several DUTs" in err, err
    with pytest.raises(SystemExit) as exc:
        call_cli(["fit", str(run), "--dut", "bad/serial"], capsys)
    assert exc.value.code == 2 and "--dut" in capsys.readouterr().err


def test_docs_lot_sim_config_example_loads_with_its_outlier(tmp_path):
    from bench.config.simconfig import load_sim_config
    from tests.conftest import ROOT

    blocks = re.findall(r"```yaml\n(.*?)```", (ROOT / "docs" / "bench-config.md").read_text(), re.S)
    lot = [b for b in blocks if b.startswith("lot:")]
    assert lot, "docs/bench-config.md shows a sim config lot section"
    f = tmp_path / "lot.yaml"
    f.write_text(lot[0])
    cfg = load_sim_config(f)
    assert cfg.lot.outlier is not None and cfg.lot.outlier.channel == 7 and cfg.lot.outlier.scale_factor == 1.05


# -- the lot summary ----------------------------------------------------------------------------


def _summary(i: int, d00: float, d00_se: float = 0.01, d22: float = 0.0, d22_se: float = 1.0, verdict: str = "PASS"):
    from reports.lot import DutSummary

    return DutSummary(
        i,
        f"SN-{i:02d}",
        f"SN-{i:02d}",
        f"SN-{i:02d}/report.html",
        verdict,
        "combined",
        {
            "d00": {"value": d00, "std_error": d00_se, "unit": "mV/(°/s)"},
            "d22": {"value": d22, "std_error": d22_se, "unit": "mV/(°/s)³/°C²"},
        },
        {"bias_mv": {"value": 1.0 + 0.1 * i, "units": "mV", "outcome": verdict}},
    )


def test_outliers_are_the_duts_far_outside_the_lot_and_a_normal_lot_is_rarely_flagged():
    from reports.lot import LOT_ALPHA, MIN_LOT, outliers

    rng = np.random.default_rng(3)
    false_alarms, trials = 0, 150
    for _ in range(trials):  # lots of 16 normal DUTs, two coefficients each: any flag is a false alarm
        lot = [
            _summary(i + 1, 24.0 * (1 + 0.003 * rng.standard_normal()), d22=rng.standard_normal()) for i in range(16)
        ]
        false_alarms += any(outliers(lot).values())
    assert false_alarms / trials < 2 * LOT_ALPHA
    for _ in range(30):  # one DUT 5 % off a lot spread of 0.3 %: always found, and only it
        d00 = 24.0 * (1 + 0.003 * rng.standard_normal(16))
        d00[6] *= 1.05
        flags = outliers([_summary(i + 1, d00[i], d22=rng.standard_normal()) for i in range(16)])
        assert list(flags["SN-07"]) == ["d00"] and flags["SN-07"]["d00"]["R"] > flags["SN-07"]["d00"]["critical"]
        assert sum(bool(v) for v in flags.values()) <= 2  # at most a rare false flag besides
    d00 = np.array([24.0, 24.01, 23.99, 24.02, 30.0])
    assert any(outliers([_summary(i + 1, d00[i]) for i in range(MIN_LOT)]).values())
    assert not any(outliers([_summary(i + 1, d00[i]) for i in range(1, MIN_LOT)]).values())  # too few DUTs to judge


@pytest.mark.slow
def test_lot_report_lists_duts_in_channel_order_with_verdicts_distributions_and_flags(tmp_path):
    from reports.lot import write_lot_report

    lot = [_summary(i, 24.0 + 0.01 * (i % 3), verdict="FAIL" if i == 4 else "PASS") for i in range(1, 9)]
    lot[4].coefficients["d00"]["value"] = 30.0
    paths = write_lot_report(lot, tmp_path, "runs/lot")
    names = sorted(p.relative_to(tmp_path).as_posix() for p in paths)
    assert names == ["figures/lot_coefficients.png", "figures/lot_measurements.png", "lot.html", "lot.json", "lot.md"]
    data = json.loads((tmp_path / "lot.json").read_text())
    assert [d["channel"] for d in data["dut_list"]] == list(range(1, 9))
    assert data["verdicts"] == {"FAIL": 1, "PASS": 7}
    assert [d["serial"] for d in data["dut_list"] if d["outlier"]] == ["SN-05"]
    assert data["coefficient_statistics"]["d00"]["n"] == 8
    md = (tmp_path / "lot.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| 5 |"))
    assert "OUTLIER" in row and "d00" in row and "| SN-05 | PASS |" in row
    assert "| 4 | SN-04 | FAIL |" in md and "(SN-04/report.html)" in md
    assert (tmp_path / "figures" / "lot_coefficients.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


LOT_PROCEDURE = (
    "procedure: lot\ndut:\n  channels:\n" + _slots(8) + "temperatures_c: [0, 25, 50]\nsoak: {duration: 1 min}\n"
    "sweep: {rates_dps: [-30, -20, -10, 0, 10, 20, 30], settle: 2 s, dwell: 8 s}\n"
    "table: {acceleration_dps2: 50}\n"
)


@pytest.mark.slow
def test_bench_report_of_a_lot_writes_each_dut_and_the_summary_deterministically(tmp_path, capsys):
    proc, sim = tmp_path / "lot.yaml", tmp_path / "sim.yaml"
    proc.write_text(LOT_PROCEDURE)
    sim.write_text("lot: {outlier: {channel: 4, scale_factor: 1.05}}\n")
    rc, err = call_cli(
        ["run", str(proc), "--sim", "--sim-config", str(sim), "--runs", str(tmp_path), "--name", "lot", "--quiet"],
        capsys,
    )
    assert rc == 0, err
    out = tmp_path / "rep"
    rc, err = call_cli(["report", str(tmp_path / "lot"), "-o", str(out)], capsys)
    assert rc == 0, err
    for c in range(1, 9):
        fit = json.loads((out / f"SN-{c:04d}" / "fit.json").read_text())
        assert (fit["dut"], fit["dut_serial"]) == (c, f"SN-{c:04d}")
        assert (out / f"SN-{c:04d}" / "report.html").exists() and (out / f"SN-{c:04d}" / "scale_factor.h").exists()
    lot = json.loads((out / "lot.json").read_text())
    assert [d["serial"] for d in lot["dut_list"]] == [f"SN-{c:04d}" for c in range(1, 9)]
    assert [d["serial"] for d in lot["dut_list"] if d["outlier"]] == ["SN-0004"]
    assert "d00" in lot["dut_list"][3]["outlier_coefficients"]
    assert not [p for p in out.iterdir() if p.name.startswith(".staging")]
    first = {p.relative_to(out): p.read_bytes() for p in out.rglob("*.json") if p.name != ".gyrobench-outputs.json"}
    rc, err = call_cli(["report", str(tmp_path / "lot"), "-o", str(out)], capsys)  # again, over its own output
    assert rc == 0, err
    again = {p.relative_to(out): p.read_bytes() for p in out.rglob("*.json") if p.name != ".gyrobench-outputs.json"}
    assert again == first  # the same files, byte for byte, however the processes finished


@pytest.mark.slow
def test_a_lot_report_refused_for_one_reason_writes_nothing(tmp_path, capsys):
    from bench.data.store import RunStore

    proc = tmp_path / "lot.yaml"
    proc.write_text(LOT_PROCEDURE)
    rc, err = call_cli(["run", str(proc), "--sim", "--runs", str(tmp_path), "--name", "lot", "--quiet"], capsys)
    assert rc == 0, err
    store = RunStore.open(tmp_path / "lot")
    store.set_meta("status", "aborted")  # as if stopped after its last dwell: every DUT's report is refused
    store.close()
    rc, err = call_cli(["report", str(tmp_path / "lot"), "-o", str(tmp_path / "rep")], capsys)
    assert rc == 2 and "--allow-incomplete" in err, err
    assert not (tmp_path / "rep").exists()


@pytest.mark.slow
def test_a_lot_report_with_diagnose_diagnoses_every_dut_in_its_own_folder(tmp_path, capsys):
    proc = tmp_path / "lot.yaml"
    proc.write_text(LOT_PROCEDURE.replace(_slots(8), _slots(5)))
    rc, err = call_cli(["run", str(proc), "--sim", "--runs", str(tmp_path), "--name", "lot", "--quiet"], capsys)
    assert rc == 0, err
    out = tmp_path / "rep"
    rc, err = call_cli(["report", str(tmp_path / "lot"), "-o", str(out), "--diagnose"], capsys)
    assert rc == 0, err
    for c in range(1, 6):
        diag = json.loads((out / f"SN-{c:04d}" / "diagnosis.json").read_text())
        assert diag["dut"] == c  # each DUT's own recording, not the first one's
        assert "Mismatch diagnosis" in (out / f"SN-{c:04d}" / "report.html").read_text()
    rc, err = call_cli(
        ["diagnose", str(tmp_path / "lot"), "--dut", "SN-0003", "--json", str(tmp_path / "d3.json")], capsys
    )
    assert rc == 0, err
    assert json.loads((tmp_path / "d3.json").read_text())["dut"] == 3


@pytest.mark.slow
def test_fit_and_diagnose_treat_a_multi_dut_input_the_same(tmp_path, capsys):
    """Both refuse without --dut with the same words, both take --dut all (one JSON list, channel order),
    and both refuse one DUT's output (--header, --save-model) with --dut all before writing anything."""
    from bench.config.simconfig import load_sim_config
    from bench.data.recording import write_csv
    from bench.sim.synth import synthesize

    csv = tmp_path / "lot.csv"
    plan = compile_procedure(load_yaml(fixture_procedure("    - 1\n    - 2\n"), "lot.yaml"))
    write_csv(synthesize(plan, load_sim_config(None)), csv)
    refusals = {}
    for command in ("fit", "diagnose"):
        rc, err = call_cli([command, str(csv)], capsys)
        refusals[command] = err
        assert rc == 2 and "several DUTs" in err and "DUT channels 1, 2 in the input" in err, err
    assert refusals["fit"].replace("one to fit", "one to diagnose") == refusals["diagnose"], refusals
    assert "--dut all" in refusals["fit"]
    out = tmp_path / "fit.json"  # (diagnose --dut all: tests/test_diagnosis_terms.py, on a design it can diagnose)
    rc, err = call_cli(["fit", str(csv), "--dut", "all", "--json", str(out)], capsys)
    assert rc == 0 and "DUT 1:" in err and "DUT 2:" in err, err
    assert [j["dut"] for j in json.loads(out.read_text())] == [1, 2]
    static = tmp_path / "static.csv"  # a static recording of two DUTs: what it determines, for each
    text = fixture_procedure("    - 1\n    - 2\n").replace("rates_dps: [-20, -10, 0, 10, 20]", "rates_dps: [0]")
    write_csv(synthesize(compile_procedure(load_yaml(text, "static.yaml")), load_sim_config(None)), static)
    rc, err = call_cli(["fit", str(static)], capsys)
    assert rc == 2 and "several DUTs" in err and "--dut all" in err, err
    rc, err = call_cli(["fit", str(static), "--dut", "all", "--json", str(out)], capsys)
    assert rc == 0 and [j["dut"] for j in json.loads(out.read_text())] == [1, 2], err
    for command, option in (("fit", "--header"), ("diagnose", "--save-model")):
        target = tmp_path / f"one-{command}"
        rc, err = call_cli([command, str(csv), "--dut", "all", option, str(target)], capsys)
        assert rc == 2 and f"{option} with --dut all" in err and not target.exists(), err


def _judged_lot(n: int = 16) -> list:
    """A lot whose bias_mv has the limit ≤ 1.2 mV: SN-04 fails it (1.4 mV, 0.2 mV beyond), SN-07 lacks it."""
    lot = [_summary(i, 24.0 + 0.01 * (i % 3), d22=1e-5 * i, d22_se=1e-6) for i in range(1, n + 1)]
    for d in lot:
        d.measurements["bias_mv"].update(value=1.0, uncertainty=0.01, limits={"min": None, "max": 1.2}, outcome="PASS")
    lot[3].measurements["bias_mv"].update(value=1.4, outcome="FAIL")
    lot[3].verdict = "FAIL"
    lot[6].measurements["bias_mv"].update(value=None, outcome="NOT MEASURED", note="no dwell at 0 °/s")
    lot[6].verdict = "NOT MEASURED"
    return lot


def _cells(page: str, cls: str) -> list[list[str]]:
    """The text of each body row of the page's table of class ``cls``."""
    import html as html_mod

    table = re.search(rf"<table class='{cls}'>(.*?)</table>", page, re.S).group(1)
    rows = re.findall(r"<tr[^>]*>(.*?)</tr>", table, re.S)[1:]
    return [
        [html_mod.unescape(re.sub(r"<[^>]+>", "", c)) for c in re.findall(r"<td>(.*?)</td>", r, re.S)] for r in rows
    ]


def test_lot_summary_opens_with_the_yield_and_each_failed_measurement_its_limit_and_excess(tmp_path):
    from reports.lot import write_lot_report

    write_lot_report(_judged_lot(), tmp_path, "runs/lot")
    page = (tmp_path / "lot.html").read_text()
    assert page.index("Yield 14 of 16 judged DUTs pass (87.5 %)") < page.index("<table")
    assert "Failures by measurement: bias_mv: 2 DUTs" in page
    fails = _cells(page, "fail")
    assert fails == [
        ["bias_mv", "SN-04", "1.400 ± 0.010 mV", "≤ 1.2 mV", "0.2000 mV (16.7 % over)"],
        ["bias_mv", "SN-07", "not measured", "≤ 1.2 mV", "no dwell at 0 °/s"],
    ]
    assert _cells(page, "bymeasurement") == [
        ["bias_mv", "≤ 1.2 mV", "1 of 16 fail, 1 not measured", "SN-04", "1.400 ± 0.010 mV", "0.2000 mV (16.7 % over)"]
    ]
    duts = {r[1]: r for r in _cells(page, "duts")}
    assert duts["SN-04"][2:4] == ["FAIL", "bias_mv"] and duts["SN-01"][2:4] == ["PASS", ""]
    data = json.loads((tmp_path / "lot.json").read_text())
    assert data["yield"] == {"passed": 14, "judged": 16}
    assert data["failures"][0]["beyond"] == pytest.approx(0.2) and data["failures"][0]["dut"] == "SN-04"
    assert "| bias_mv | SN-04 | 1.400 ± 0.010 mV |" in (tmp_path / "lot.md").read_text()


def test_lot_summary_without_limits_says_no_yield():
    from reports.lot import lot_json, verdict_text

    assert verdict_text(lot_json([_summary(i, 24.0, verdict="NO LIMIT") for i in range(1, 4)], "x")).startswith(
        "No yield: no DUT was judged"
    )


def test_lot_summary_coefficients_carry_units_and_the_uncertainty_rounding_rule(tmp_path):
    from bench.core.numbers import pm
    from reports.lot import write_lot_report

    lot = _judged_lot(8)
    lot[0].coefficients["d00"].update(value=-0.000118345, std_error=3.1e-6)
    write_lot_report(lot, tmp_path, "runs/lot")
    page = (tmp_path / "lot.html").read_text()
    head = re.search(r"<table class='duts'><tr>(.*?)</tr>", page, re.S).group(1)
    assert "<th>d00 (mV/(°/s))</th>" in head and "<th>d22 (mV/(°/s)³/°C²)</th>" in head
    rows = _cells(page, "duts")
    assert rows[0][5] == pm(-0.000118345, 3.1e-6) == "-0.0001183 ± 0.0000031"
    assert rows[1][5] == "24.020 ± 0.010" and rows[1][6] == pm(2e-5, 1e-6)
    assert "-0.000118345" not in page


def test_each_distribution_has_a_count_axis_its_dots_apart_readable_ticks_the_scale_in_its_label_and_its_limits():
    import matplotlib.pyplot as plt

    from bench.config.spec import Limit
    from reports.lotfigures import draw_distribution

    x = 1e-6 * np.array([1.0, 2.0, 2.5, 3.0, 3.5, 4.0, 9.0, 2.2])
    fig = plt.figure(figsize=(3.4, 2.5))
    draw_distribution(fig, fig.add_gridspec(1, 1)[0], x, x > 8e-6, "d01", "mV/(°/s)²", Limit(None, 5e-6))
    hist, strip = fig.axes
    fig.canvas.draw()
    assert hist.get_ylim()[0] == 0 and hist.get_ylabel() == "DUTs"
    assert all(float(t).is_integer() for t in hist.get_yticks())
    dots = np.concatenate([c.get_offsets()[:, 1] for c in strip.collections])
    assert len(dots) == len(x) and dots.min() > 0  # each DUT in a strip of its own, none at a negative count
    assert strip.get_xlabel() == "d01 (10⁻⁶ mV/(°/s)²)"
    assert not strip.xaxis.get_offset_text().get_text() and not hist.xaxis.get_offset_text().get_text()
    labels = [t for t in strip.get_xticklabels() if t.get_text() and t.get_visible()]
    boxes = sorted((t.get_window_extent() for t in labels), key=lambda b: b.x0)
    assert 2 <= len(boxes) <= 6 and all(a.x1 < b.x0 for a, b in itertools.pairwise(boxes))
    lines = [ln.get_xdata()[0] for ln in hist.get_lines()]
    assert lines == [pytest.approx(5.0)] and hist.get_title() == "limit ≤ 5e-06 mV/(°/s)²"
    plt.close(fig)
    fig = plt.figure(figsize=(3.4, 2.5))  # a limit far from the lot: the lot keeps the axis, an arrow points to it
    draw_distribution(fig, fig.add_gridspec(1, 1)[0], x, x > 8e-6, "d01", "mV/(°/s)²", Limit(-1e-3, 1e-3))
    hist, strip = fig.axes
    assert not hist.get_lines() and hist.get_xlim()[0] > 0
    assert sorted(t.get_text() for t in hist.texts) == ["limit 0.001000 ▶", "◀ limit -0.001000"]
    assert strip.get_xlabel() == "d01 (10⁻⁶ mV/(°/s)²)"  # the scale of the lot, not of the far limits
    plt.close(fig)


@pytest.mark.slow
def test_lot_summary_fits_a_1280_px_window_and_a_390_px_phone(tmp_path):
    from reports.lot import write_lot_report
    from tests.test_report import _browser

    write_lot_report(_judged_lot(), tmp_path, "runs/lot")
    d = _browser()
    try:
        for width, height in ((1280, 800), (390, 844)):
            d.set_window_size(width, height)
            d.get((tmp_path / "lot.html").as_uri())
            inner = d.execute_script("return window.innerWidth")
            assert d.execute_script("return document.documentElement.scrollWidth") <= inner, width
            rights = d.execute_script(
                "return Array.from(document.querySelectorAll('img.hist')).map(i => i.getBoundingClientRect().right)"
            )
            assert len(rights) == 3 and max(rights) <= inner, (width, rights)
            assert d.execute_script("return document.querySelector('img.hist').naturalWidth") > 0
            d.save_screenshot(str(tmp_path / f"lot-{width}.png"))
    finally:
        d.quit()
