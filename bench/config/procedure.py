"""Procedures: YAML (safe-loaded, schema-validated) compiled to a plan of typed steps.

The format is declarative and every quantity carries its unit in the key (``_c``, ``_dps``) or in
the value (durations: ``'5 min'``). See docs/procedure-format.md.
"""

from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass
from pathlib import Path

from bench.config.spec import SPEC_SCHEMA, spec_from_document
from bench.core.errors import InputError
from bench.core.names import RUN_NAME_RULE, run_name_problem
from bench.core.schema import MAX_CAMPAIGN_S, Document, F, ListOf, OneOf, Schema, dotted, load_yaml, read_text, validate

RANGE = Schema(
    {"start": F("float", required=True), "stop": F("float", required=True), "step": F("float", required=True)},
    name="range (start, stop, step)",
)


def _values_field(unit_doc: str, required: bool = True) -> F:
    return F(
        OneOf([F(ListOf(F("float"), min_len=1)), F(Schema({"range": F(RANGE, required=True)}, name="range"))]),
        required=required,
        doc=unit_doc,
    )


MAX_CHANNELS = 16  # DUT channels of one fixture (drivers/daq/PROTOCOL.md)
SERIAL_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,31}$")
SERIAL_RULE = "1–32 characters A–Z a–z 0–9 . _ -, starting with a letter or digit"


def _serial_problem(text: str) -> str | None:
    return None if SERIAL_RE.match(text) else "not a serial number"


CHANNEL = F("int", min=1, max=MAX_CHANNELS, doc="DAQ channel")
DUT_ITEM = F(
    OneOf(
        [
            CHANNEL,
            F(
                Schema(
                    {
                        "channel": F("int", required=True, min=1, max=MAX_CHANNELS, doc="DAQ channel"),
                        "serial": F("str", default=None, check=_serial_problem, doc=SERIAL_RULE),
                    },
                    name="DUT (channel, serial)",
                )
            ),
        ]
    )
)


@dataclass(frozen=True)
class DutSlot:
    """One DUT on the fixture: the DAQ channel it is wired to and its serial number (None: not given)."""

    channel: int
    serial: str | None = None

    @property
    def label(self) -> str:
        """The serial, or ``ch05`` when none was given: a name safe for a folder."""
        return self.serial or f"ch{self.channel:02d}"

    def to_json(self) -> dict:
        return {"channel": self.channel, "serial": self.serial}


def parse_duts(doc: Document, items: list, path: tuple) -> tuple[DutSlot, ...]:
    """DUT slots from validated ``channels`` items; a channel or serial given twice is refused naming its line."""
    slots: list[DutSlot] = []
    for i, item in enumerate(items):
        slot = DutSlot(item, None) if isinstance(item, int) else DutSlot(item["channel"], item["serial"])
        for other in slots:
            if other.channel == slot.channel:
                raise InputError(
                    doc.place(path + (i,)),
                    dotted(path + (i,)),
                    f"channel {slot.channel} a second time",
                    f"each channel at most once (channels 1–{MAX_CHANNELS})",
                    "duplicate value: each channel at most once",
                )
            if slot.serial is not None and other.serial == slot.serial:
                raise InputError(
                    doc.place(path + (i,) + ("serial",)),
                    dotted(path + (i, "serial")),
                    f"serial {slot.serial} a second time (channel {other.channel} has it)",
                    "a different serial number on each DUT",
                    "duplicate serial number",
                )
        slots.append(slot)
    return tuple(sorted(slots, key=lambda s: s.channel))


SOAK = Schema(
    {
        "mode": F("str", default="fixed", choices=("fixed", "stable", "adaptive")),
        "duration": F("duration", default=None, min=0, doc="fixed soak time"),
        "signal": F(
            "str",
            default="dut",
            choices=("dut", "chamber"),
            doc="what the stability criterion watches (dut powers the DUT during the soak)",
        ),
        "band_c": F("float", default=0.1, min=0.001, max=10),
        "slope_c_per_min": F("float", default=0.005, min=1e-5, max=10),
        "window": F("duration", default=600.0, min=10),
        "min": F("duration", default=600.0, min=0),
        "max": F("duration", default=10800.0, min=60, doc="time-out of the stability criterion"),
        "residual_c": F("float", default=0.05, min=0.001, max=10, doc="adaptive: predicted residual error bound"),
        "on_timeout": F("str", default="continue", choices=("continue", "abort")),
        "power_dut": F(
            "bool",
            default=False,
            doc="fixed soak: power the DUT before the soak (its warm-up and "
            "self-heating are over when the sweep starts); its output "
            "during the soak is recorded",
        ),
    },
    name="soak",
)

SWEEP = Schema(
    {
        "rates_dps": _values_field("°/s"),
        "settle": F("duration", default=30.0, min=0),
        "dwell": F("duration", required=True, min=1),
        "record": F("bool", default=True),
    },
    name="sweep",
)

STAGE = Schema(
    {
        "temperature_c": F("float", required=True),
        "soak": F(SOAK, default=None),
        "sweep": F(SWEEP, default=None),
        "stand": F("duration", default=None, min=0),
        "record": F("bool", default=None),
    },
    name="stage",
)

PROCEDURE_SCHEMA = Schema(
    {
        "procedure": F("str", required=True, doc="a name"),
        "description": F("str", default=""),
        "sample_rate_hz": F("int", default=10, min=1, max=1000),
        "dut": F(
            Schema(
                {
                    "channels": F(
                        ListOf(DUT_ITEM, min_len=1, max_len=MAX_CHANNELS),
                        default=lambda: [1],
                        doc="DUT channels, each a channel number or {channel: N, serial: ID}",
                    )
                },
                name="dut",
            )
        ),
        "table": F(
            Schema(
                {
                    "acceleration_dps2": F("float", default=10.0, min=0.01),
                    "rate_tolerance_dps": F("float", default=0.05, min=1e-4, max=10),
                    "at_rate_timeout": F("duration", default=120.0, min=1),
                },
                name="table",
            )
        ),
        "chamber": F(
            Schema(
                {
                    "tolerance_c": F("float", default=0.5, min=0.01, max=10),
                    "reach_timeout": F("duration", default=14400.0, min=60),
                },
                name="chamber",
            )
        ),
        "temperatures_c": _values_field("°C", required=False),
        "soak": F(SOAK),
        "sweep": F(SWEEP, required=True),
        "after_sweep": F(Schema({"stand": F("duration", default=0.0, min=0)}, name="after_sweep")),
        "stages": F(ListOf(F(STAGE)), default=None, doc="per-temperature overrides, replaces temperatures_c"),
        "return_to_c": F("float", default=None, doc="a final reference temperature"),
        "spec": F(SPEC_SCHEMA, default=None, doc="the DUT's acceptance limits (docs/report.md)"),
        "policy": F(
            Schema(
                {
                    "max_lost_frames_per_dwell": F("int", default=5, min=0),
                    "remeasure_attempts": F("int", default=2, min=0, max=10),
                    "interlock_action": F("str", default="abort", choices=("abort", "pause")),
                    "pause_timeout": F("duration", default=3600.0, min=1),
                },
                name="policy",
            )
        ),
        "interlocks": F(
            Schema(
                {
                    "chamber_deviation_c": F("float", default=5.0, min=0.1, doc="after the setpoint was reached"),
                    "table_rate_deviation_dps": F("float", default=0.5, min=0.001),
                    "dut_temp_min_c": F("float", default=-45.0),
                    "dut_temp_max_c": F("float", default=90.0),
                    "comm_loss": F("duration", default=120.0, min=1),
                },
                name="interlocks",
            )
        ),
    },
    name="procedure",
)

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
    if base_soak["mode"] == "fixed" and base_soak["duration"] is None:
        raise InputError(
            doc.place(("soak",)),
            "soak.duration",
            "no duration",
            "a duration such as '60 min'",
            "a fixed soak needs a duration",
        )
    if base_soak["min"] > base_soak["max"]:
        raise InputError(
            doc.place(("soak", "min")),
            "soak.min",
            base_soak["min"],
            f"≤ soak.max ({base_soak['max']} s)",
            "minimum soak longer than its time-out",
        )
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


def check_reachable(plan: Plan, accel_dps2: float) -> None:
    """Refuse a rate change the table cannot make within ``table.at_rate_timeout`` at the acceleration it will use."""
    timeout = plan.settings["table"]["at_rate_timeout"]
    reach = accel_dps2 * timeout  # the largest rate change possible before the engine gives up waiting
    previous = 0.0
    for step in plan.steps:
        if isinstance(step, TableStop):
            target = 0.0
        elif isinstance(step, Dwell):
            target = step.rate_dps
        else:
            continue
        change = abs(target - previous)
        if change > reach + 1e-9:
            key = (
                ("table", "acceleration_dps2")
                if "acceleration_dps2" in ((plan.doc.data or {}).get("table") or {})
                else ("sweep", "rates_dps")
            )
            raise InputError(
                plan.doc.place(key),
                ".".join(key),
                f"{previous:+g} → {target:+g} °/s, {change / accel_dps2:,.0f} s at {accel_dps2:g} °/s²",
                f"rate changes of at most {reach:g} °/s (table.acceleration_dps2 × table.at_rate_timeout = "
                f"{accel_dps2:g} °/s² × {timeout:g} s), or a higher acceleration or time-out",
                "the table cannot reach this rate in time",
            )
        previous = target


def load_procedure(path: str | Path) -> Plan:
    """A procedure file, validated and compiled; its name must be a run name (``bench.core.names``): the
    default run name is made of it. (A stored procedure is compiled without this check: a run made
    before the rule stays readable.)"""
    text = read_text(path, "procedure")
    doc = load_yaml(text, str(path))
    plan = compile_procedure(doc)
    problem = run_name_problem(plan.name)
    if problem:
        shown = repr(plan.name) if len(plan.name) <= 60 else f"{plan.name[:40]!r}… ({len(plan.name)} characters)"
        raise InputError(doc.place(("procedure",)), "procedure", shown, RUN_NAME_RULE, problem)
    return plan
