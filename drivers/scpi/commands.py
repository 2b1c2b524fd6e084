"""SCPI commands declared as data: each driver sends only commands listed here, with its
arguments checked against their limits before anything is sent (like the chamber's register maps).

A command is its text template, its arguments (kind, limits, unit) and whether it is a query.
A command only some models of an instrument have (the ``SYSTem:LOCK`` commands) is declared with
those models (``Model``): the driver sends it only once ``*IDN?`` has named one of them.
``docs/scpi-instruments.md`` lists the same commands; a test checks the two agree and that the
double accepts every one of them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from bench.core.ranges import Range


@dataclass(frozen=True)
class Arg:
    """One argument: ``float`` / ``int`` (with limits), ``channels`` (a channel list), ``word`` (one of ``choices``)."""

    name: str
    kind: str
    min: float | None = None
    max: float | None = None
    choices: tuple[str, ...] = ()
    unit: str = ""

    def render(self, command: str, value) -> str:
        if self.kind == "channels":
            chans = [int(c) for c in value]
            if not chans or any(c not in Range(self.min or 0, self.max or 1e9) for c in chans):
                raise ValueError(f"{command}: {self.name} {chans} outside {self.min}…{self.max}")
            return "(@" + ",".join(map(str, chans)) + ")"
        if self.kind == "word":
            word = str(value).upper()
            if word not in self.choices:
                raise ValueError(f"{command}: {self.name} {value!r} not one of {', '.join(self.choices)}")
            return word
        number = float(value)
        if self.kind == "int" and number != int(number):
            raise ValueError(f"{command}: {self.name} {value!r} is not an integer")
        if number not in Range(self.min, self.max):
            raise ValueError(f"{command}: {self.name} {value!r} {self.unit} outside [{self.min}, {self.max}]")
        return str(int(number)) if self.kind == "int" else f"{number:.6g}"


@dataclass(frozen=True)
class Command:
    name: str
    template: str
    args: tuple[Arg, ...] = ()
    query: bool = False
    doc: str = ""

    def render(self, **values) -> str:
        """The command's text with its arguments checked and formatted (ValueError if one is out of range)."""
        names = {a.name for a in self.args}
        if set(values) != names:
            raise ValueError(f"{self.name}: arguments {sorted(values)}, expected {sorted(names)}")
        return self.template.format(**{a.name: a.render(self.name, values[a.name]) for a in self.args})


@dataclass(frozen=True)
class Model:
    """A family of instruments, known by its ``*IDN?`` answer (``pattern``), and the commands only it has."""

    name: str
    pattern: str
    extra: tuple[Command, ...] = ()

    def matches(self, identity: str) -> bool:
        return re.search(self.pattern, identity) is not None

    def command(self, name: str) -> Command | None:
        return next((c for c in self.extra if c.name == name), None)

    @property
    def lock(self) -> bool:
        """Whether the model has its own lock (``SYSTem:LOCK:REQuest?``) for a controller to hold."""
        return self.command("lock_request") is not None


class CommandSet:
    """The commands one driver may send, by name: those of every model, and each model's own."""

    def __init__(self, instrument: str, commands: list[Command], models: tuple[Model, ...] = ()):
        self.instrument = instrument
        self.commands = {c.name: c for c in commands}
        self.models = models

    def __getitem__(self, name: str) -> Command:
        return self.commands[name]

    def __iter__(self):
        """Every command declared, each model's own included (once each): what the docs and doubles list."""
        seen = dict(self.commands)
        for m in self.models:
            for c in m.extra:
                seen.setdefault(c.name, c)
        return iter(seen.values())

    def model(self, identity: str) -> Model | None:
        """The first declared model the ``*IDN?`` answer names (None: only the common commands)."""
        return next((m for m in self.models if m.matches(identity)), None)

    def command(self, name: str, model: Model | None) -> Command:
        """A command every model has, or one of ``model``'s own; ``KeyError`` if it is neither."""
        found = self.commands.get(name) or (model.command(name) if model is not None else None)
        if found is None:
            raise KeyError(f"{self.instrument}: {name} is not declared" + (f" for {model.name}" if model else ""))
        return found


COMMON = [
    Command("identify", "*IDN?", query=True, doc="identification, asked before anything else"),
    Command("clear_status", "*CLS", doc="clear the error queue and event registers"),
    Command("next_error", "SYST:ERR?", query=True, doc='oldest error of the queue, +0,"No error" when empty'),
    Command("operation_complete", "*OPC?", query=True, doc="1 once every command before it has completed"),
]

# SYSTem:LOCK (Keysight DAQ970A/DAQ973A Programming Guide, SYSTem:LOCK subsystem; 34980A help): a
# session's lock of the instrument. While it is held, other interfaces may query but not change
# the state; a LAN (socket) session's lock is released when its connection drops.
LOCK = (
    Command(
        "lock_request",
        "SYST:LOCK:REQ?",
        query=True,
        doc="lock the instrument to this session: +1 granted, +0 another interface holds it",
    ),
    Command(
        "lock_owner",
        "SYST:LOCK:OWN?",
        query=True,
        doc='the interface holding the lock ("LAN<address>", "USB" …, NONE): named in a refusal',
    ),
    Command("lock_release", "SYST:LOCK:REL", doc="give the lock back, at close (after the safe state's writes)"),
)

SCAN_CHANNEL = Arg("channels", "channels", 101, 399)

SCANNER_MODELS = (
    Model("DAQ970A/DAQ973A", r"\bDAQ97[03]A\b", LOCK),
    Model("34980A", r"\b34980A\b", LOCK),
    Model("34970A/34972A", r"\b3497[02]A\b"),  # no SYSTem:LOCK in their guides: nothing is requested
)

SUPPLY_MODELS = (
    Model("E36300 series", r"\bE363\d\dA\b", LOCK),
    Model("E3631A/E364xA", r"\bE36\d\dA\b"),  # GPIB/RS-232 supplies without SYSTem:LOCK
)

SCANNER = CommandSet(
    "scanner",
    COMMON
    + [
        Command("abort", "ABOR", doc="stop a scan in progress"),
        Command(
            "configure_dcv",
            "CONF:VOLT:DC {range_v},{channels}",
            (Arg("range_v", "float", 0.1, 300.0, unit="V"), SCAN_CHANNEL),
            doc="DC volts on these channels (redefines the scan list; turns the reading format fields off)",
        ),
        Command("time_stamps_on", "FORM:READ:TIME ON", doc="each reading carries its time"),
        Command("relative_time", "FORM:READ:TIME:TYPE REL", doc="time in seconds since the start of the scan"),
        Command("channel_tags_on", "FORM:READ:CHAN ON", doc="each reading carries its channel number"),
        Command("scan_list", "ROUT:SCAN {channels}", (SCAN_CHANNEL,), doc="the channels one sweep reads, in order"),
        Command("scan_list_query", "ROUT:SCAN?", query=True, doc="scan list read back (definite-length block)"),
        Command("timer_trigger", "TRIG:SOUR TIM", doc="sweeps paced by the internal timer"),
        Command(
            "trigger_interval",
            "TRIG:TIM {interval_s}",
            (Arg("interval_s", "float", 0.001, 359_999.0, unit="s"),),
            doc="sweep-to-sweep interval, 1 ms resolution",
        ),
        Command("endless_scan", "TRIG:COUN INF", doc="sweep until ABORt"),
        Command("initiate", "INIT", doc="start the scan; clears reading memory; sweep 0 at once"),
        Command("operation_condition", "STAT:OPER:COND?", query=True, doc="bit 4 (16): scan in progress"),
        Command("points", "DATA:POIN?", query=True, doc="readings in memory"),
        Command(
            "remove",
            "DATA:REM? {count}",
            (Arg("count", "int", 1, 100_000),),
            query=True,
            doc="read and erase the oldest readings (error if fewer are in memory)",
        ),
    ],
    SCANNER_MODELS,
)

SUPPLY = CommandSet(
    "supply",
    COMMON
    + [
        Command(
            "voltage",
            "VOLT {volts},{outputs}",
            (Arg("volts", "float", 0.0, 60.0, unit="V"), Arg("outputs", "channels", 1, 16)),
            doc="voltage setting",
        ),
        Command(
            "current_limit",
            "CURR {amps},{outputs}",
            (Arg("amps", "float", 0.0, 10.0, unit="A"), Arg("outputs", "channels", 1, 16)),
            doc="current limit",
        ),
        Command(
            "output",
            "OUTP {state},{outputs}",
            (Arg("state", "word", choices=("ON", "OFF")), Arg("outputs", "channels", 1, 16)),
            doc="outputs on or off",
        ),
        Command(
            "output_query",
            "OUTP? {outputs}",
            (Arg("outputs", "channels", 1, 16),),
            query=True,
            doc="1 or 0 for each output",
        ),
        Command(
            "measure_voltage",
            "MEAS:VOLT? {outputs}",
            (Arg("outputs", "channels", 1, 16),),
            query=True,
            doc="voltage measured at each output",
        ),
        Command(
            "measure_current",
            "MEAS:CURR? {outputs}",
            (Arg("outputs", "channels", 1, 16),),
            query=True,
            doc="current measured at each output",
        ),
    ],
    SUPPLY_MODELS,
)
