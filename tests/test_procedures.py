"""Procedure format, validation before anything moves, plan counts and the duration estimate."""

from __future__ import annotations

import re
import subprocess

import pytest

from bench.config.benchconfig import default_limits
from bench.config.benchplan import check_against_bench
from bench.config.procedure import SetTemperature, compile_procedure, load_procedure
from bench.control.estimate import estimate
from bench.core.errors import InputError
from bench.core.schema import load_yaml
from tests.conftest import ROOT, bench_cmd

PAPER = ROOT / "procedures" / "paper-2014.yaml"


def test_paper_plan_is_8_by_33_with_the_papers_timing():
    plan = load_procedure(PAPER)
    assert plan.temperatures == [-20, -10, 0, 10, 20, 30, 40, 50]
    assert len(plan.dwells) == 8 * 33
    rates = [d.rate_dps for d in plan.dwells[:33]]
    assert rates == [-48 + 3 * i for i in range(33)]
    assert {d.dwell_s for d in plan.dwells} == {300.0}
    soaks = [s for s in plan.steps if s.kind == "soak"]
    assert len(soaks) == 8 and {s.duration_s for s in soaks} == {3600.0}
    stands = [s for s in plan.steps if s.kind == "stand"]
    assert len(stands) == 8 and {s.duration_s for s in stands} == {3600.0}
    est = estimate(plan, default_limits())
    # 264 × (5 min + 30 s settle) + 8 × 2 h soak/stand + chamber ramps ≈ 42 h
    assert 40 * 3600 < est["duration_s"] < 44 * 3600
    assert est["samples"] == pytest.approx(264 * 330 * 10, rel=0.01)


def test_order_and_return_to_reference_are_expressible():
    text = """
procedure: t
temperatures_c: [40, -10, 25]
soak: {mode: stable, signal: chamber, max: 1 h}
sweep: {rates_dps: [10, -10, 0], dwell: 1 min}
return_to_c: 25
"""
    plan = compile_procedure(load_yaml(text, "t.yaml"))
    sets = [s.temperature_c for s in plan.steps if isinstance(s, SetTemperature)]
    assert sets == [40, -10, 25, 25]
    assert [d.rate_dps for d in plan.dwells[:3]] == [10, -10, 0]


def test_stages_override_per_temperature():
    text = """
procedure: t
soak: {duration: 30 min}
sweep: {rates_dps: [1, 2], dwell: 1 min}
stages:
  - {temperature_c: 25, record: false}
  - temperature_c: 50
    sweep: {rates_dps: {range: {start: 0, stop: 9, step: 3}}, dwell: 2 min}
"""
    plan = compile_procedure(load_yaml(text, "t.yaml"))
    assert [d.record for d in plan.dwells] == [False, False, True, True, True, True]
    assert [d.rate_dps for d in plan.dwells[2:]] == [0, 3, 6, 9]


BAD_PROCEDURES = {
    "syntax": ("procedure: x\nsweep: [1, 2\n", r"x.yaml:\d+:\d+", "YAML syntax"),
    "unknown_key": (
        "procedure: x\ntemperatures_c: [1]\nsoak: {duration: 1 min}\nsweep: {rates_dps: [1], dwell: 1 min, dwel: 2}\n",
        r"x.yaml:4:\d+",
        "unknown key",
    ),
    "bare_number_duration": (
        "procedure: x\ntemperatures_c: [1]\nsoak: {duration: 60}\nsweep: {rates_dps: [1], dwell: 1 min}\n",
        r"x.yaml:3:\d+",
        "unit",
    ),
    "unit_in_value": (
        "procedure: x\ntemperatures_c: [25 C]\nsoak: {duration: 1 min}\nsweep: {rates_dps: [1], dwell: 1 min}\n",
        r"x.yaml:2:\d+",
        "unit",
    ),
    "empty_sweep": (
        "procedure: x\ntemperatures_c: [1]\nsoak: {duration: 1 min}\nsweep: {rates_dps: [], dwell: 1 min}\n",
        r"x.yaml:4:\d+",
        "too few",
    ),
    "empty_range": (
        "procedure: x\ntemperatures_c: {range: {start: 0, stop: 10, step: -1}}\nsoak: {duration: 1 min}\n"
        "sweep: {rates_dps: [1], dwell: 1 min}\n",
        r"x.yaml:2:\d+",
        "empty range",
    ),
    "zero_step": (
        "procedure: x\ntemperatures_c: {range: {start: 0, stop: 10, step: 0}}\nsoak: {duration: 1 min}\n"
        "sweep: {rates_dps: [1], dwell: 1 min}\n",
        r"x.yaml:2:\d+",
        "empty range",
    ),
    "wrong_type": (
        (
            "procedure: x\ntemperatures_c: [1]\nsoak: {duration: 1 min}\n"
            "sweep: {rates_dps: [1], dwell: 1 min, record: yes please}\n"
        ),
        r"x.yaml:4:\d+",
        "wrong type",
    ),
    "missing_sweep": (
        "procedure: x\ntemperatures_c: [1]\nsoak: {duration: 1 min}\n",
        r"x.yaml:1:\d+",
        "missing required key",
    ),
    "bad_channel": (
        (
            "procedure: x\ndut: {channels: [17]}\ntemperatures_c: [1]\nsoak: {duration: 1 min}\n"
            "sweep: {rates_dps: [1], dwell: 1 min}\n"
        ),
        r"x.yaml:2:\d+",
        "allowed",
    ),
    "yaml_tag": ("procedure: !!python/object:os.system x\ntemperatures_c: [1]\n", r"x.yaml:1:\d+", "tag"),
    "negative_dwell": (
        "procedure: x\ntemperatures_c: [1]\nsoak: {duration: 1 min}\nsweep: {rates_dps: [1], dwell: -1 min}\n",
        r"x.yaml:4:\d+",
        "duration",
    ),
    "duplicate_key": ("procedure: x\nprocedure: y\n", r"x.yaml:2:\d+", "duplicate"),
    "nan": (
        "procedure: x\ntemperatures_c: [.nan]\nsoak: {duration: 1 min}\nsweep: {rates_dps: [1], dwell: 1 min}\n",
        r"x.yaml:2:\d+",
        "finite",
    ),
    "soak_min_gt_max": (
        (
            "procedure: x\ntemperatures_c: [1]\n"
            "soak: {mode: stable, min: 2 h, max: 1 h}\nsweep: {rates_dps: [1], dwell: 1 min}\n"
        ),
        r"x.yaml:3:\d+",
        "minimum soak",
    ),
    "fixed_without_duration": (
        "procedure: x\ntemperatures_c: [1]\nsoak: {mode: fixed}\nsweep: {rates_dps: [1], dwell: 1 min}\n",
        r"x.yaml:3:\d+",
        "needs a duration",
    ),
    "not_a_mapping": ("- just\n- a list\n", r"x.yaml", "wrong type"),
    "empty": ("", r"x.yaml:1:1", "empty"),
    "alias_bomb": (
        "a: &a [x,x,x,x,x,x,x,x,x,x]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a,*a]\nc: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b,*b]\n"
        "d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c,*c]\n"
        "e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d,*d]\nf: [*e,*e,*e,*e,*e,*e,*e,*e,*e,*e]\n",
        r"x.yaml:\d+:\d+",
        "nodes",
    ),
    # a stage's own soak is checked as the top-level one is, naming the stage's key (line 6 and 7)
    "stage_soak_min_over_max": (
        "procedure: x\nsoak: {mode: adaptive, max: 2 h}\nsweep: {rates_dps: [1], dwell: 1 min}\nstages:\n"
        "  - {temperature_c: 20}\n  - {temperature_c: 30, soak: {min: 3 h}}\n",
        r"x.yaml:6:\d+: key 'stages.1.soak.min'",
        "minimum soak longer than its time-out",
    ),
    "stage_soak_max_under_min": (
        "procedure: x\nsoak: {mode: adaptive, min: 1 h}\nsweep: {rates_dps: [1], dwell: 1 min}\nstages:\n"
        "  - {temperature_c: 20}\n  - {temperature_c: 30}\n  - {temperature_c: 40, soak: {max: 30 min}}\n",
        r"x.yaml:7:\d+: key 'stages.2.soak.max'",
        "minimum soak longer than its time-out",
    ),
    "stage_fixed_soak_without_duration": (
        "procedure: x\nsoak: {mode: adaptive}\nsweep: {rates_dps: [1], dwell: 1 min}\nstages:\n"
        "  - {temperature_c: 20, soak: {mode: fixed}}\n",
        r"x.yaml:5:\d+: key 'stages.0.soak.duration'",
        "a fixed soak needs a duration",
    ),
}


@pytest.mark.parametrize("name", sorted(BAD_PROCEDURES))
def test_bad_procedure_names_the_place(name):
    text, where, what = BAD_PROCEDURES[name]
    with pytest.raises(InputError) as exc:
        compile_procedure(load_yaml(text, "x.yaml"))
    msg = str(exc.value)
    assert re.search(where, msg), msg
    assert what in msg, msg
    assert "allowed" in msg


def test_limits_checked_against_the_bench():
    bench = default_limits()
    bench["chamber"]["limits"]["min_c"] = -10.0
    plan = load_procedure(PAPER)
    with pytest.raises(InputError) as exc:
        check_against_bench(plan, bench)
    assert "paper-2014.yaml:" in str(exc.value) and "-20" in str(exc.value)
    bench = default_limits()
    bench["rate_table"]["max_rate_dps"] = 40.0
    with pytest.raises(InputError) as exc:
        check_against_bench(plan, bench)
    assert "rates_dps" in str(exc.value)


@pytest.mark.parametrize("name", ["unknown_key", "syntax", "yaml_tag"])
@pytest.mark.slow
def test_cli_plan_and_run_exit_2_and_write_nothing(tmp_path, name):
    bad = tmp_path / "x.yaml"
    bad.write_text(BAD_PROCEDURES[name][0])
    for args in (["plan", str(bad)], ["run", str(bad), "--sim", "--runs", str(tmp_path / "runs")]):
        out = subprocess.run(bench_cmd() + args, capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, out.stderr
        assert "x.yaml" in out.stderr
    assert not (tmp_path / "runs").exists()


def test_docs_procedure_example_plans(tmp_path):
    doc = (ROOT / "docs" / "procedure-format.md").read_text()
    blocks = re.findall(r"```yaml\n(.*?)```", doc, re.S)
    assert blocks, "docs/procedure-format.md must contain a YAML example"
    for i, block in enumerate(blocks):
        plan = compile_procedure(load_yaml(block, f"docs-example-{i}.yaml"))
        assert plan.dwells


def test_docs_bench_config_and_sim_config_examples_validate(tmp_path):
    from bench.config.benchconfig import load_bench
    from bench.config.simconfig import load_sim_config

    for doc, loader in (("bench-config.md", load_bench), ("effects.md", load_sim_config)):
        blocks = re.findall(r"```yaml\n(.*?)```", (ROOT / "docs" / doc).read_text(), re.S)
        assert blocks
        f = tmp_path / f"{doc}.yaml"
        f.write_text(blocks[0])
        loaded = loader(f)
        assert loaded
    sim = load_sim_config(tmp_path / "effects.md.yaml")
    assert set(sim.gyro.effects) == {"warmup_transient", "bias_temperature"}
    assert load_sim_config(None).gyro.effects == {}  # the baseline is the paper's model only


def test_bad_bench_config_names_the_key(tmp_path):
    from bench.config.benchconfig import load_bench

    f = tmp_path / "bench.yaml"
    f.write_text("chamber: {transport: usb, port: 1}\nrate_table: {port: x}\ndaq: {port: y}\n")
    with pytest.raises(InputError) as exc:
        load_bench(f)
    assert "bench.yaml:1:" in str(exc.value) and "tcp | rtu" in str(exc.value)


def test_a_channel_listed_twice_is_refused_naming_the_key_and_the_rule():
    text = (
        "procedure: x\ndut: {channels: [1, 1]}\ntemperatures_c: [1]\n"
        "soak: {duration: 1 min}\nsweep: {rates_dps: [1], dwell: 1 min}\n"
    )
    with pytest.raises(InputError) as exc:
        compile_procedure(load_yaml(text, "x.yaml"))
    msg = str(exc.value)
    assert re.search(r"x.yaml:2:\d+", msg) and "dut.channels" in msg and "at most once" in msg and "1–16" in msg, msg


@pytest.mark.parametrize("value", ["0x10", "1_000", "010", "0b11", "1_0.5"])
def test_numbers_that_are_not_plain_decimals_are_refused(value):
    text = (
        f"procedure: x\ntemperatures_c: [1]\nsoak: {{duration: 1 min}}\n"
        f"sample_rate_hz: {value}\nsweep: {{rates_dps: [1], dwell: 1 min}}\n"
    )
    with pytest.raises(InputError) as exc:
        compile_procedure(load_yaml(text, "x.yaml"))
    assert re.search(r"x.yaml:4:\d+", str(exc.value)) and "plain decimal" in str(exc.value)


@pytest.mark.parametrize(
    "value, expected", [("16", 16), ("-40", -40), ("0.5", 0.5), (".5", 0.5), ("1.5e-3", 1.5e-3), ("+3", 3), ("0", 0)]
)
def test_plain_decimals_still_read(value, expected):
    assert load_yaml(f"a: {value}\n", "x.yaml").data["a"] == expected


def test_a_return_temperature_outside_the_chamber_names_return_to_c():
    text = (
        "procedure: x\ntemperatures_c: [25]\nsoak: {duration: 1 min}\nsweep: {rates_dps: [1], dwell: 1 min}\n"
        "return_to_c: -273\n"
    )
    plan = compile_procedure(load_yaml(text, "x.yaml"))
    with pytest.raises(InputError) as exc:
        check_against_bench(plan, default_limits())
    assert re.search(r"x.yaml:5:\d+", str(exc.value)) and "return_to_c" in str(exc.value), str(exc.value)
    text = text.replace("[25]", "[25, 200]").replace("-273", "25")
    with pytest.raises(InputError) as exc:
        check_against_bench(compile_procedure(load_yaml(text, "x.yaml")), default_limits())
    assert "temperatures_c[1]" in str(exc.value) and "200" in str(exc.value), str(exc.value)


def test_scientific_notation_without_a_dot_is_a_number_range_checked_as_usual(tmp_path):
    """YAML 1.1 reads a plain `1e6` as a string; where a number is expected it is read as one (then range-checked),
    not refused as 'a unit in the value'. A quoted '1e3' stays a string."""
    from bench.config.simconfig import load_sim_config
    from bench.data.importmapping import load_mapping

    sim = tmp_path / "sim.yaml"
    sim.write_text("gyro: {d: [[1e0, 0, 0], [0, 0, 0], [0, 0, 0]], noise_mv: 0}\n")
    assert load_sim_config(sim).gyro.d[0][0] == 1.0
    sim.write_text("gyro: {d: [[1e7, 0, 0], [0, 0, 0], [0, 0, 0]]}\n")
    with pytest.raises(InputError, match=r"gyro\.d.*1e\+?0?6|1e\+?0?6.*gyro\.d|1000000") as e:
        load_sim_config(sim)
    assert "unit in the value" not in str(e.value) and "sim.yaml:1" in str(e.value)
    proc = tmp_path / "p.yaml"
    base = (
        "procedure: sci\ntemperatures_c: [25]\nsoak: {duration: 1 min}\n"
        "sweep: {rates_dps: [0, 10], settle: 1 s, dwell: 1 s}\n"
    )
    proc.write_text(base + "sample_rate_hz: 1e2\n")
    assert load_procedure(proc).settings["sample_rate_hz"] == 100
    proc.write_text(base + "sample_rate_hz: 1e9\n")
    with pytest.raises(InputError, match="sample_rate_hz") as e:
        load_procedure(proc)
    assert "unit in the value" not in str(e.value) and "1000" in str(e.value)
    mapping = ROOT / "docs" / "import" / "psim-tvc.yaml"
    bad = tmp_path / "m.yaml"
    bad.write_text(mapping.read_text().replace("settle_s: 0", "settle_s: 1e308"))
    with pytest.raises(InputError, match="settle_s") as e:
        load_mapping(bad)
    assert "unit in the value" not in str(e.value) and "86400" in str(e.value)
    proc.write_text(base.replace("procedure: sci", "procedure: '1e3'"))
    assert load_procedure(proc).name == "1e3"


def test_sim_config_doc_is_generated_from_the_schema_and_covers_every_key():
    from bench.config.simdoc import render, sections
    from bench.config.simschema import SIM_SCHEMA
    from tests.conftest import ROOT

    doc = (ROOT / "docs" / "sim-config.md").read_text()
    assert doc == render(), "docs/sim-config.md is stale: python -m bench.config.simdoc > docs/sim-config.md"
    for path, _, schema in sections(SIM_SCHEMA, ""):
        section = doc.split(f"## `{path}`\n" if path else "## Top level\n", 1)[1].split("\n## ", 1)[0]
        for key, f in schema.fields.items():
            row = next((ln for ln in section.splitlines() if ln.startswith(f"| `{key}` |")), None)
            assert row is not None, f"{path}.{key} is not in docs/sim-config.md"
            assert f.doc and row.count("|") >= 6, f"{path}.{key} has no doc string in the schema"
    assert "| `noise_mv` | mV | [0, 500] | 2 |" in doc and "| `tau_s` | s | [1, 1e+06] | 120 |" in doc
    assert "docs/sim-config.md" in (ROOT / "README.md").read_text()
