"""SCPI commands declared as data: each driver sends only commands listed here, with its
arguments checked against their limits before anything is sent (like the chamber's register maps).

A command is its text template, its arguments (kind, limits, unit) and whether it is a query.
``docs/scpi-instruments.md`` lists the same commands; a test checks the two agree and that the
double accepts every one of them.
"""

from __future__ import annotations

from dataclasses import dataclass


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
            if not chans or any(not (self.min or 0) <= c <= (self.max or 1e9) for c in chans):
                raise ValueError(f"{command}: {self.name} {chans} outside {self.min}…{self.max}")
            return "(@" + ",".join(map(str, chans)) + ")"
        if self.kind == "word":
            word = str(value).upper()
            if word not in self.choices:
                raise ValueError(f"{command}: {self.name} {value!r} not one of {', '.join(self.choices)}")
            return word
        number = float(value)
        if self.kind == "int":
            if number != int(number):
                raise ValueError(f"{command}: {self.name} {value!r} is not an integer")
        if not (number == number) or (self.min is not None and number < self.min) or \
                (self.max is not None and number > self.max):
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


class CommandSet:
    """The commands one driver may send, by name."""

    def __init__(self, instrument: str, commands: list[Command]):
        self.instrument = instrument
        self.commands = {c.name: c for c in commands}

    def __getitem__(self, name: str) -> Command:
        return self.commands[name]

    def __iter__(self):
        return iter(self.commands.values())


COMMON = [
    Command("identify", "*IDN?", query=True, doc="identification, asked before anything else"),
    Command("clear_status", "*CLS", doc="clear the error queue and event registers"),
    Command("next_error", "SYST:ERR?", query=True, doc="oldest error of the queue, +0,\"No error\" when empty"),
    Command("operation_complete", "*OPC?", query=True, doc="1 once every command before it has completed"),
]

SCAN_CHANNEL = Arg("channels", "channels", 101, 399)

SCANNER = CommandSet("scanner", COMMON + [
    Command("abort", "ABOR", doc="stop a scan in progress"),
    Command("configure_dcv", "CONF:VOLT:DC {range_v},{channels}",
            (Arg("range_v", "float", 0.1, 300.0, unit="V"), SCAN_CHANNEL),
            doc="DC volts on these channels (redefines the scan list; turns the reading format fields off)"),
    Command("time_stamps_on", "FORM:READ:TIME ON", doc="each reading carries its time"),
    Command("relative_time", "FORM:READ:TIME:TYPE REL", doc="time in seconds since the start of the scan"),
    Command("channel_tags_on", "FORM:READ:CHAN ON", doc="each reading carries its channel number"),
    Command("scan_list", "ROUT:SCAN {channels}", (SCAN_CHANNEL,), doc="the channels one sweep reads, in order"),
    Command("scan_list_query", "ROUT:SCAN?", query=True, doc="scan list read back (definite-length block)"),
    Command("timer_trigger", "TRIG:SOUR TIM", doc="sweeps paced by the internal timer"),
    Command("trigger_interval", "TRIG:TIM {interval_s}", (Arg("interval_s", "float", 0.001, 359_999.0, unit="s"),),
            doc="sweep-to-sweep interval, 1 ms resolution"),
    Command("endless_scan", "TRIG:COUN INF", doc="sweep until ABORt"),
    Command("initiate", "INIT", doc="start the scan; clears reading memory; sweep 0 at once"),
    Command("operation_condition", "STAT:OPER:COND?", query=True, doc="bit 4 (16): scan in progress"),
    Command("points", "DATA:POIN?", query=True, doc="readings in memory"),
    Command("remove", "DATA:REM? {count}", (Arg("count", "int", 1, 100_000),), query=True,
            doc="read and erase the oldest readings (error if fewer are in memory)"),
])

SUPPLY = CommandSet("supply", COMMON + [
    Command("voltage", "VOLT {volts},{outputs}", (Arg("volts", "float", 0.0, 60.0, unit="V"),
                                                  Arg("outputs", "channels", 1, 16)), doc="voltage setting"),
    Command("current_limit", "CURR {amps},{outputs}", (Arg("amps", "float", 0.0, 10.0, unit="A"),
                                                       Arg("outputs", "channels", 1, 16)), doc="current limit"),
    Command("output", "OUTP {state},{outputs}", (Arg("state", "word", choices=("ON", "OFF")),
                                                 Arg("outputs", "channels", 1, 16)), doc="outputs on or off"),
    Command("output_query", "OUTP? {outputs}", (Arg("outputs", "channels", 1, 16),), query=True,
            doc="1 or 0 for each output"),
    Command("measure_voltage", "MEAS:VOLT? {outputs}", (Arg("outputs", "channels", 1, 16),), query=True,
            doc="voltage measured at each output"),
    Command("measure_current", "MEAS:CURR? {outputs}", (Arg("outputs", "channels", 1, 16),), query=True,
            doc="current measured at each output"),
])
