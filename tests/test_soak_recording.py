"""A powered soak (soak.power_dut) is recorded: the DUT's zero-rate output from its true power-on.

The store keeps it (schema 2: ``soaks``, ``soak_samples``), the export marks it (``soak`` 1), the
synthesis gives the same samples as a dry run, the diagnosis sees the true power-on and the fit
reports the soak without fitting it. Procedures without powered soaks store what they stored before,
and old stores (schema 1) and CSVs (no ``soak`` column) read as before.
"""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from bench.analysis.dwells import dwells_from_recording, dwells_from_store, soaks_from_recording, soaks_from_store
from bench.config.benchconfig import bench_from_dict
from bench.config.procedure import compile_procedure
from bench.config.simconfig import load_sim_config
from bench.control.engine import Engine
from bench.control.instruments import open_instruments
from bench.core.clock import VirtualClock
from bench.core.schema import load_yaml
from bench.data.recording import read_csv, recording_from_store, write_csv
from bench.data.store import RunStore
from bench.diagnosis.data import prepare
from bench.sim.simbench import SimulatedBench
from bench.sim.synth import synthesize
from tests.test_pacing import TINY, run_in_process

SOAK_S = 720.0  # two pieces: 600 s and 120 s
POWERED = TINY.replace(
    "soak: {mode: fixed, duration: 1 min}", "soak: {mode: fixed, duration: 12 min, power_dut: true}"
).replace("temperatures_c: [23]", "temperatures_c: [23, 30]")


def _dry_run(tmp_path: Path, text: str, name: str = "run", seed: int = 3) -> Path:
    plan = compile_procedure(load_yaml(text, f"{name}.yaml"))
    clock = VirtualClock()
    cfg = load_sim_config(None)
    cfg.seed = seed
    sim = SimulatedBench(cfg, clock)
    bench = bench_from_dict(sim.bench_config())
    store = RunStore.create(tmp_path / name)
    store.set_meta("bench_config", bench)
    store.set_meta("procedure_text", text)
    store.set_meta("status", "completed")
    inst = open_instruments(bench, clock, lambda k, m: None)
    try:
        assert Engine(plan, bench, clock, store, inst).run() == "completed"
    finally:
        inst.close()
        sim.close()
        store.close()
    return tmp_path / name


@pytest.fixture(scope="module")
def powered_run(tmp_path_factory) -> Path:
    return _dry_run(tmp_path_factory.mktemp("powered"), POWERED)


@pytest.mark.slow  # the module's powered dry run: about 1–2 s
def test_a_powered_soak_is_stored_and_exported_from_the_true_power_on(powered_run, tmp_path):
    store = RunStore.open(powered_run, readonly=True)
    try:
        assert store.meta("schema_version") == 2
        pieces = store.soak_pieces()
        assert len(pieces) == 4  # two stages, each 600 s + 120 s
        for (_, a), (_, b) in zip(pieces[::2], pieces[1::2], strict=True):
            assert a.step == b.step and b.t_start == a.t_end and b.t_end - a.t_start == pytest.approx(SOAK_S)
            assert a.seq_to + 1 == b.seq_from and a.n_samples + b.n_samples == SOAK_S * 10
            assert a.t_start == a.power_on_t == a.stream_t0  # the soak starts at the power-on
        first_dwell = {d.stage: d for d in reversed(store.dwells())}
        for _, p in pieces:
            assert first_dwell[p.stage].power_on_t == p.power_on_t
        rec = recording_from_store(store)
    finally:
        store.close()
    soak = rec["soak"] > 0.5
    assert soak.sum() == 2 * SOAK_S * 10
    assert np.all(rec["rate_cmd_dps"][soak] == 0) and np.all(rec["in_dwell"][soak] == 0)
    assert set(rec["chamber_setpoint_c"][soak]) == {23.0, 30.0}
    t_first = rec["time_s"][0]
    assert soak[0] and t_first == pieces[0][1].power_on_t
    csv = tmp_path / "r.csv"
    write_csv(rec, csv)
    back = read_csv(csv)
    assert np.array_equal(back["soak"], rec["soak"]) and back.sample_rate_hz == pytest.approx(10.0)


@pytest.mark.slow  # the module's powered dry run: about 1–2 s
def test_synthesis_gives_the_dry_runs_soak_samples(powered_run):
    store = RunStore.open(powered_run, readonly=True)
    try:
        real = recording_from_store(store)
    finally:
        store.close()
    cfg = load_sim_config(None)
    cfg.seed = 3
    synth = synthesize(compile_procedure(load_yaml(POWERED, "p.yaml")), cfg)
    assert "soak" in synth.columns
    for step in np.unique(real["step"][real["soak"] > 0.5]):
        a, b = real["step"] == step, synth["step"] == step
        assert np.all(synth["soak"][b] == 1)
        # the same samples from the power-on (the synthesis polls the chamber less finely: a stage may start
        # up to one poll apart)
        ta, tb = real["time_s"][a], synth["time_s"][b]
        assert len(ta) == len(tb) == SOAK_S * 10 and np.allclose(ta - ta[0], tb - tb[0]) and abs(ta[0] - tb[0]) < 20
        # the same output within noise (2 mV white, 7200 samples) and the same DUT temperature
        assert abs(real["gyro_mv"][a].mean() - synth["gyro_mv"][b].mean()) < 0.2
        assert abs(real["gyro_temp_c"][a].mean() - synth["gyro_temp_c"][b].mean()) < 0.05


# dwells and samples of tests.test_pacing's TINY dry run (seed 3) before soaks were recorded; a change
# of the simulator's physics changes it on purpose: recompute it then (the test's own digest)
TINY_TABLES_SHA256 = "11513e7dcc71e0554c5491ea260a8302437433a9c0e3fcfa060c84a6f8978e85"


def _tables_digest(run: Path) -> str:
    db = sqlite3.connect(run / "run.sqlite")
    h = hashlib.sha256()
    for table in ("dwells", "samples"):
        for row in db.execute(f"SELECT * FROM {table} ORDER BY rowid"):
            h.update(repr(row).encode())
    db.close()
    return h.hexdigest()


def test_a_procedure_without_powered_soaks_stores_what_it_stored_before(tmp_path):
    run = run_in_process(tmp_path, "tiny", VirtualClock())
    assert _tables_digest(run) == TINY_TABLES_SHA256
    store = RunStore.open(run, readonly=True)
    try:
        assert store.soak_pieces() == []
        rec = recording_from_store(store)
    finally:
        store.close()
    assert "soak" not in rec.columns  # and its export has the columns it had


def _as_version_1(run: Path, dst: Path) -> Path:
    """A copy of ``run`` as a schema-1 store: no soak tables."""
    dst.mkdir()
    src = sqlite3.connect(run / "run.sqlite")
    out = sqlite3.connect(dst / "run.sqlite")
    src.backup(out)
    src.close()
    out.execute("DROP TABLE soak_samples")
    out.execute("DROP TABLE soaks")
    out.execute("UPDATE meta SET value = '1' WHERE key = 'schema_version'")
    out.commit()
    out.execute("VACUUM")
    out.close()
    return dst


@pytest.mark.slow  # the module's powered dry run: about 1–2 s
def test_an_old_store_and_csv_without_soak_samples_read_as_before(powered_run, tmp_path):
    old = _as_version_1(powered_run, tmp_path / "old")
    new_store, old_store = RunStore.open(powered_run, readonly=True), RunStore.open(old, readonly=True, complete=True)
    try:
        assert old_store.soak_pieces() == [] and soaks_from_store(old_store, 1) == []
        a, b = dwells_from_store(new_store), dwells_from_store(old_store)
        assert [s.mean_mv for s in a] == [s.mean_mv for s in b]  # the dwells do not depend on the soak samples
        old_rec, new_rec = recording_from_store(old_store), recording_from_store(new_store)
        assert len(soaks_from_store(new_store, 1)) == 2
    finally:
        new_store.close()
        old_store.close()
    assert "soak" not in old_rec.columns
    dwell_rows = new_rec["soak"] < 0.5
    for k in old_rec.columns:
        assert np.array_equal(old_rec[k], new_rec[k][dwell_rows])
    # a CSV without the soak column (and one with it) give the same dwells
    csv = tmp_path / "old.csv"
    write_csv(old_rec, csv)
    with_soak = tmp_path / "new.csv"
    write_csv(new_rec, with_soak)
    x, y = dwells_from_recording(read_csv(csv)), dwells_from_recording(read_csv(with_soak))
    assert [(s.rate_dps, s.n, s.mean_mv) for s in x] == [(s.rate_dps, s.n, s.mean_mv) for s in y]
    assert soaks_from_recording(read_csv(csv).for_dut(1)) == []
    assert len(soaks_from_recording(read_csv(with_soak).for_dut(1))) == 2
    # writing to an old store (resume) gains the soak tables
    RunStore.open(old).close()
    again = RunStore.open(old, readonly=True)
    try:
        assert again.meta("schema_version") == 2 and again.soak_pieces() == []
    finally:
        again.close()


@pytest.mark.slow  # the module's powered dry run: about 1–2 s
def test_the_fit_reports_the_soaks_and_does_not_fit_them(powered_run, tmp_path):
    store = RunStore.open(powered_run, readonly=True)
    try:
        rec = recording_from_store(store)
        stats = dwells_from_store(store)
        soaks = soaks_from_store(store, 1)
    finally:
        store.close()
    assert len(stats) == 2 * 3  # the dwells only
    from_csv = dwells_from_recording(rec.for_dut(1))
    assert [round(s.mean_mv, 9) for s in from_csv] == [round(s.mean_mv, 9) for s in stats]
    # the power-on of the first dwell is the soak's: 12 min (and the settle) before it
    assert all(s.since_power_s > SOAK_S for s in from_csv)
    assert [s.temperature_sp_c for s in soaks] == [23.0, 30.0]
    assert all(s.duration_s == pytest.approx(SOAK_S - 0.1) and s.n == SOAK_S * 10 for s in soaks)


@pytest.mark.slow  # the module's powered dry run: about 1–2 s
def test_the_diagnosis_sees_the_true_power_on_and_the_soak_at_zero_rate(powered_run):
    store = RunStore.open(powered_run, readonly=True)
    try:
        rec = recording_from_store(store)
    finally:
        store.close()
    data = prepare(rec)
    ctx = data.block_ctx()
    power_ons = np.unique(ctx.power_on)
    assert len(power_ons) == 2
    for k in power_ons:
        blocks = np.flatnonzero(ctx.power_on == k)
        soak = data.block_mean(data.soak.astype(float))[blocks] > 0.5
        assert soak[: int(SOAK_S / 10)].all() and not soak[int(SOAK_S / 10) :].any()  # the soak first, in 10-s blocks
        assert ctx.since_power_s[blocks][0] < 10.0  # it starts at the power-on
        assert np.all(ctx.omega_dps[blocks][soak] == 0)
        first_dwell = blocks[~soak][0]
        assert ctx.since_power_s[first_dwell] > SOAK_S  # the sweep starts warm: not a power-on
    assert data.seq_in_sweep[data.soak].max() == -1 and data.seq_in_sweep[~data.soak].min() == 0
