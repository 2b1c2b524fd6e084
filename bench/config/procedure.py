"""Procedures: YAML (safe-loaded, schema-validated) compiled to a plan of typed steps.

The file is read and validated through its schema (``bench.config.procedureschema``); this module
turns it into the steps a run executes, refusing one that is ambiguous, empty or larger than any
campaign (docs/procedure-format.md, "Bounds"). How a plan fits a bench is ``bench.config.benchplan``.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

from bench.config.dutslots import DutSlot, check_folder_names, parse_duts
from bench.config.procedureschema import PROCEDURE_SCHEMA, SOAK
from bench.config.spec import spec_from_document
from bench.core.errors import InputError, shown
from bench.core.names import RUN_NAME_RULE, run_name_problem
from bench.core.schema import MAX_CAMPAIGN_S, Document, load_yaml, read_text, validate

MAX_STEPS_IN_RANGE = 10000
MAX_STEPS = 100_000  # all steps of a procedure (the paper campaign has 313)
MAX_SAMPLES_PER_DWELL = 5_000_000  # a dwell's samples are held in memory until it commits (~70 MB)
MAX_SAMPLES = 200_000_000  # the whole campaign's samples: a run store of about 3 GB


# ---------------------------------------------------------------------------------------------
# Steps
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SetTemperature:
    index: int
    temperature_c: float
    tolerance_c: float
    timeout_s: float
    kind: str = "set_temperature"


@dataclass(frozen=True)
class Soak:
    index: int
    temperature_c: float
    mode: str
    duration_s: float | None
    criterion: dict
    kind: str = "soak"


@dataclass(frozen=True)
class DutPower:
    index: int
    on: bool
    channels: tuple[int, ...]
    kind: str = "dut_power"


@dataclass(frozen=True)
class Dwell:
    index: int
    stage: int
    temperature_c: float
    rate_dps: float
    settle_s: float
    dwell_s: float
    record: bool
    kind: str = "dwell"


@dataclass(frozen=True)
class TableStop:
    index: int
    kind: str = "table_stop"


@dataclass(frozen=True)
class Stand:
    index: int
    duration_s: float
    kind: str = "stand"


Step = SetTemperature | Soak | DutPower | Dwell | TableStop | Stand


@dataclass
class Plan:
    """A compiled procedure: its steps in order, its validated settings, its text (``sha256`` names it) and its DUTs."""

    name: str
    source: str
    text: str
    settings: dict
    steps: list[Step]
    temperatures: list[float]
    doc: Document | None = None
    duts: tuple[DutSlot, ...] = ()

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    @property
    def dwells(self) -> list[Dwell]:
        return [s for s in self.steps if isinstance(s, Dwell)]

    @property
    def recorded_dwells(self) -> list[Dwell]:
        return [s for s in self.dwells if s.record]

    @property
    def channels(self) -> tuple[int, ...]:
        """The DAQ channels of the DUTs, in increasing order."""
        return tuple(s.channel for s in self.duts)


def _expand(doc: Document, value, path: tuple) -> list[float]:
    if isinstance(value, list):
        return [float(v) for v in value]
    r = value["range"]
    start, stop, step = r["start"], r["stop"], r["step"]
    where = doc.place(path + ("range", "step"))
    if step == 0:
        raise InputError(where, ".".join(map(str, path)) + ".range.step", 0, "a non-zero step", "empty range")
    if (stop - start) * step < 0:
        raise InputError(
            where,
            ".".join(map(str, path)) + ".range.step",
            step,
            f"a step of sign {'+' if stop >= start else '-'} from {start} to {stop}",
            "empty range",
        )
    count = (stop - start) / step
    if not math.isfinite(count) or count + 1 > MAX_STEPS_IN_RANGE:
        shown = f"{count + 1:,.0f} values" if math.isfinite(count) else f"a step of {step} (too many values)"
        raise InputError(
            where, ".".join(map(str, path)) + ".range", shown, f"at most {MAX_STEPS_IN_RANGE} values", "range too long"
        )
    n = math.floor(count + 1e-9) + 1
    return [round(start + i * step, 9) for i in range(n)]


def compile_procedure(doc: Document) -> Plan:
    """Validate a loaded procedure and compile it into a plan of steps."""
    cfg = validate(doc, PROCEDURE_SCHEMA)
    if isinstance(doc.data, dict) and doc.data.get("spec") is not None:
        spec_from_document(doc, doc.data["spec"], ("spec",))  # its limits' consistency (min ≤ max), as fit will
    base_soak = cfg["soak"]
    _check_soak(doc, base_soak, ("soak",), {})
    stages = []
    if cfg["stages"]:
        if "temperatures_c" in (doc.data or {}):
            raise InputError(
                doc.place(("stages",)),
                "stages",
                "both stages and temperatures_c",
                "one of them",
                "ambiguous temperature list",
            )
        for i, st in enumerate(cfg["stages"]):
            raw_stage = doc.data["stages"][i]
            soak = base_soak
            if "soak" in raw_stage:
                merged = dict(doc.data.get("soak") or {}, **(raw_stage.get("soak") or {}))
                soak = validate(doc, SOAK, merged, ("stages", i, "soak"))
                _check_soak(doc, soak, ("stages", i, "soak"), raw_stage.get("soak") or {})
            own_sweep = "sweep" in raw_stage
            sweep_raw = st["sweep"] if own_sweep else cfg["sweep"]
            rates = _expand(
                doc,
                sweep_raw["rates_dps"],
                ("stages", i, "sweep", "rates_dps") if own_sweep else ("sweep", "rates_dps"),
            )
            stand = st["stand"] if st["stand"] is not None else cfg["after_sweep"]["stand"]
            record = sweep_raw["record"] if st["record"] is None else st["record"]
            stages.append((st["temperature_c"], soak, sweep_raw, rates, stand, record))
    else:
        if not isinstance(cfg["temperatures_c"], (list, dict)):
            raise InputError(
                doc.place(()),
                "temperatures_c",
                "neither temperatures_c nor stages",
                "temperatures_c: a list or range of °C, or stages: a list of per-temperature stages",
                "missing required key",
            )
        temps = _expand(doc, cfg["temperatures_c"], ("temperatures_c",))
        rates = _expand(doc, cfg["sweep"]["rates_dps"], ("sweep", "rates_dps"))
        stages = [
            (t, base_soak, cfg["sweep"], rates, cfg["after_sweep"]["stand"], cfg["sweep"]["record"]) for t in temps
        ]

    _check_size(doc, cfg, stages)
    steps: list[Step] = []
    duts = parse_duts(doc, cfg["dut"]["channels"], ("dut", "channels"))
    channels = tuple(s.channel for s in duts)

    def add(cls, *args, **kw):
        steps.append(cls(len(steps), *args, **kw))

    for stage_i, (temp, soak, sweep, rates, stand, record) in enumerate(stages):
        add(SetTemperature, temp, cfg["chamber"]["tolerance_c"], cfg["chamber"]["reach_timeout"])
        if soak.get("power_dut"):
            add(DutPower, True, channels)
            add(Soak, temp, soak["mode"], soak["duration"], dict(soak))
        else:
            add(Soak, temp, soak["mode"], soak["duration"], dict(soak))
            add(DutPower, True, channels)
        for r in rates:
            add(Dwell, stage_i, temp, r, sweep["settle"], sweep["dwell"], record)
        add(TableStop)
        add(DutPower, False, channels)
        if stand:
            add(Stand, stand)
    if cfg["return_to_c"] is not None:
        add(SetTemperature, cfg["return_to_c"], cfg["chamber"]["tolerance_c"], cfg["chamber"]["reach_timeout"])
    return Plan(cfg["procedure"], doc.file, doc.text, cfg, steps, [s[0] for s in stages], doc, duts)


def _check_soak(doc: Document, soak: dict, where: tuple, own: dict) -> None:
    """A soak that can be run: a fixed one has a duration, an adaptive one's minimum is within its time-out.
    ``where`` is the soak's key; a stage's soak (``own``: the keys it sets itself) names its own key where it
    sets one, else the top-level ``soak`` key it takes."""

    def key(name: str) -> tuple:
        return (*where, name) if name in own or where == ("soak",) else ("soak", name)

    if soak["mode"] == "fixed" and soak["duration"] is None:
        raise InputError(
            doc.place(where),
            ".".join(map(str, (*where, "duration"))),
            "no duration",
            "a duration such as '60 min'",
            "a fixed soak needs a duration",
        )
    if soak["min"] > soak["max"]:
        at = key("max") if "max" in own and "min" not in own else key("min")  # the key this soak sets itself
        raise InputError(
            doc.place(at),
            ".".join(map(str, at)),
            soak[at[-1]],
            f"≤ soak.max ({soak['max']} s)" if at[-1] == "min" else f"≥ soak.min ({soak['min']} s)",
            "minimum soak longer than its time-out",
        )


def _check_size(doc: Document, cfg: dict, stages: list) -> None:
    """Refuse a procedure that asks for more steps or bench time than any campaign.

    The bounds are in docs/procedure-format.md, "Bounds".
    """
    where = ("stages",) if cfg["stages"] else ("temperatures_c",)
    n_steps = sum(len(rates) + 5 + (1 if stand else 0) for _t, _soak, _sweep, rates, stand, _rec in stages) + 1
    if n_steps > MAX_STEPS:
        raise InputError(
            doc.place(where),
            where[0],
            f"{n_steps:,} steps ({len(stages):,} temperatures × their rates)",
            f"at most {MAX_STEPS:,} steps in a procedure",
            "procedure too large",
        )
    rate_hz = cfg["sample_rate_hz"]
    samples = 0.0
    for i, (_t, soak, sweep, rates, _stand, _rec) in enumerate(stages):
        if soak.get("power_dut") and soak["mode"] == "fixed":
            samples += (soak["duration"] or 0.0) * rate_hz  # a powered soak is recorded
        per_dwell = (sweep["settle"] + sweep["dwell"] + 60.0) * rate_hz  # with up to a minute of acceleration
        key = (
            ("stages", i, "sweep", "dwell")
            if cfg["stages"] and "sweep" in doc.data["stages"][i]
            else ("sweep", "dwell")
        )
        if per_dwell > MAX_SAMPLES_PER_DWELL:
            raise InputError(
                doc.place(key),
                ".".join(map(str, key)),
                f"about {per_dwell:,.0f} samples a dwell at {rate_hz} Hz",
                f"at most {MAX_SAMPLES_PER_DWELL:,} samples a dwell (settle + dwell + acceleration, × sample_rate_hz)",
                "dwell too long for its sample rate",
            )
        samples += per_dwell * len(rates)
    if samples > MAX_SAMPLES:
        raise InputError(
            doc.place(where),
            where[0],
            f"about {samples:,.0f} samples",
            f"at most {MAX_SAMPLES:,} samples in a campaign (a run store of about 3 GB)",
            "procedure records too much",
        )
    total = 0.0
    for _t, soak, sweep, rates, stand, _rec in stages:
        soak_s = soak["duration"] if soak["mode"] == "fixed" else soak["min"]
        total += (soak_s or 0.0) + len(rates) * (sweep["settle"] + sweep["dwell"]) + (stand or 0.0)
    if total > MAX_CAMPAIGN_S:
        raise InputError(
            doc.place(where),
            where[0],
            f"at least {total / 86400:,.1f} days of soaks, settles, dwells and stands",
            f"a campaign of at most {MAX_CAMPAIGN_S / 86400:g} days of bench time",
            "procedure too long",
        )


def load_procedure(path: str | Path) -> Plan:
    """A procedure file, validated and compiled; its name must be a run name (``bench.core.names``): the
    default run name is made of it. (A stored procedure is compiled without this check: a run made
    before the rule stays readable.)"""
    text = read_text(path, "procedure")
    doc = load_yaml(text, str(path))
    plan = compile_procedure(doc)
    check_folder_names(doc, plan.settings["dut"]["channels"], ("dut", "channels"))
    problem = run_name_problem(plan.name)
    if problem:
        raise InputError(doc.place(("procedure",)), "procedure", shown(plan.name), RUN_NAME_RULE, problem)
    return plan
