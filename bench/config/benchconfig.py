"""Bench config: which instruments, on which ports, with which limits (schema-validated YAML)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import yaml

from bench.config.procedure import (
    DUT_ITEM,
    MAX_CHANNELS,
    SERIAL_RE,
    SERIAL_RULE,
    DutSlot,
    Plan,
    check_reachable,
    parse_duts,
)
from bench.core.errors import InputError, Place
from bench.core.ranges import Range
from bench.core.schema import F, ListOf, OneOf, Schema, dotted, load_validated, load_yaml, validate
from drivers.chamber.registermap import load_map, write_problem
from drivers.ratetable.commandmap import DEFAULT_MAP as DEFAULT_TABLE_MAP
from drivers.ratetable.commandmap import MAP_OPTION_DOC as TABLE_MAP_DOC
from drivers.ratetable.commandmap import bench_limit_problems, load_command_map
from drivers.ratetable.commandmap import map_option_problem as table_map_problem


def _regex_problem(text: str) -> str | None:
    try:
        re.compile(text)
    except re.error as exc:
        return f"not a regular expression ({exc})"
    return None


def _resource_problem(text: str) -> str | None:
    import pyvisa.rname  # lazy: start-up time (pyvisa only when a bench config names a VISA resource)

    try:
        pyvisa.rname.parse_resource_name(text)
    except pyvisa.rname.InvalidResourceName as exc:
        return f"not a VISA resource name ({exc})"
    return None


def _identity(what: str) -> F:
    return F(
        "str",
        default=None,
        check=_regex_problem,
        doc=f"regular expression the {what} must match; unset: any well-formed answer",
    )


def _serial_problem(text: str) -> str | None:
    return None if SERIAL_RE.match(text) else f"not a serial number ({SERIAL_RULE})"


BENCH_SCHEMA = Schema(
    {
        "name": F("str", default="bench"),
        "reference_dut": F(
            "str",
            default=None,
            check=_serial_problem,
            doc="serial of the bench's reference DUT, recalibrated to watch the bench drift (docs/lot.md)",
        ),
        "chamber": F(
            Schema(
                {
                    "transport": F("str", required=True, choices=("tcp", "rtu")),
                    "host": F("str", default="127.0.0.1"),
                    "port": F(
                        OneOf([F("int", min=1, max=65535), F("str")]),
                        required=True,
                        doc="TCP port for tcp, serial device for rtu",
                    ),
                    "unit": F("int", default=None, min=0, max=247),
                    "map": F("str", default="watlow_f4", doc="watlow_f4 | ezt570i | path to a map YAML"),
                    "baudrate": F("int", default=9600, choices=(1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200)),
                    "parity": F("str", default="N", choices=("N", "E", "O")),
                    "stopbits": F("int", default=1, choices=(1, 2)),
                    "timeout": F("duration", default=1.0, min=0.05, max=30),
                    "retries": F("int", default=3, min=0, max=10),
                    "safe_setpoint_c": F("float", default=25.0, min=-40, max=60),
                    "identity": F(
                        Schema({}, name="identity registers", extra=True),
                        doc="identify registers of the map and the values they must read, e.g. {units: 1}",
                    ),
                    "limits": F(
                        Schema(
                            {
                                "min_c": F("float", default=-40.0),
                                "max_c": F("float", default=85.0),
                                "heat_rate_c_per_min": F("float", default=3.0, min=0.01, max=100),
                                "cool_rate_c_per_min": F("float", default=2.0, min=0.01, max=100),
                                "settle_tau_s": F(
                                    "float",
                                    default=240.0,
                                    min=1,
                                    max=1e5,
                                    doc="first-order time constant near setpoint",
                                ),
                            },
                            name="chamber limits",
                        )
                    ),
                },
                name="chamber",
            ),
            required=True,
        ),
        "rate_table": F(
            Schema(
                {
                    "port": F("str", required=True, doc="pyserial URL: /dev/ttyUSB0, a pty path, socket://host:port"),
                    "baudrate": F("int", default=9600),
                    "timeout": F("duration", default=1.0, min=0.05, max=30),
                    "retries": F("int", default=3, min=0, max=10),
                    "max_rate_dps": F("float", default=300.0, min=1),
                    "max_accel_dps2": F("float", default=100.0, min=0.1),
                    "watchdog": F(
                        "duration", default=0.0, min=0, doc="table stops if the controller is silent this long (0: off)"
                    ),
                    "map": F("str", default=DEFAULT_TABLE_MAP, check=table_map_problem, doc=TABLE_MAP_DOC),
                    "identity": _identity("answer to the map's identify command"),
                },
                name="rate_table",
            ),
            required=True,
        ),
        "daq": F(
            Schema(
                {
                    "kind": F(
                        "str",
                        default="box",
                        choices=("box", "scpi"),
                        doc="box: the DAQ box on daq.port; scpi: a SCPI scanner (DAQ970A style) on daq.scpi.resource",
                    ),
                    "port": F("str", default=None, doc="the DAQ box's pyserial URL (daq.kind: box)"),
                    "scpi": F(
                        Schema(
                            {
                                "resource": F(
                                    "str",
                                    default=None,
                                    check=_resource_problem,
                                    doc="VISA resource, e.g. TCPIP::192.168.1.20::5025::SOCKET",
                                ),
                                "timeout": F("duration", default=2.0, min=0.05, max=60),
                                "retries": F("int", default=2, min=0, max=10),
                                "identity": _identity("answer to *IDN?"),
                                "lock": F(
                                    "bool",
                                    default=True,
                                    doc="request the instrument's own lock (SYST:LOCK) where its model has one; "
                                    "false: never",
                                ),
                                "range_v": F(
                                    "float", default=10.0, choices=(0.1, 1.0, 10.0, 100.0, 300.0), doc="DC volts range"
                                ),
                                "channels": F(
                                    ListOf(
                                        F(
                                            Schema(
                                                {
                                                    "dut": F("int", required=True, min=1, max=MAX_CHANNELS),
                                                    "rate": F(
                                                        "int",
                                                        required=True,
                                                        min=101,
                                                        max=340,
                                                        doc="scanner channel of the rate output",
                                                    ),
                                                    "temp": F(
                                                        "int",
                                                        required=True,
                                                        min=101,
                                                        max=340,
                                                        doc="scanner channel of the temperature output",
                                                    ),
                                                },
                                                name="scan channels",
                                            )
                                        ),
                                        max_len=MAX_CHANNELS,
                                    ),
                                    default=list,
                                    doc="{dut, rate, temp} per DUT channel; "
                                    "unset: DUT n on channels 100+2n-1 and 100+2n, 20 to a slot",
                                ),
                            },
                            name="daq.scpi",
                        )
                    ),
                    "baudrate": F("int", default=921600),
                    "timeout": F("duration", default=2.0, min=0.05, max=60),
                    "retries": F("int", default=3, min=0, max=10),
                    "adc_full_scale_mv": F("float", default=5000.0, min=1),
                    "temp_offset_mv": F("float", default=500.0),
                    "temp_slope_mv_per_c": F("float", default=10.0, min=0.01),
                    "watchdog": F(
                        "duration",
                        default=0.0,
                        min=0,
                        doc="DUT power off if the controller is silent this long (0: off)",
                    ),
                    "identity": _identity("answer to IDENT"),
                    "channels": F(
                        "int",
                        default=2,
                        min=1,
                        max=MAX_CHANNELS,
                        doc="the DAQ's DUT channels (the box reports its own)",
                    ),
                    "duts": F(
                        ListOf(DUT_ITEM, max_len=MAX_CHANNELS),
                        default=list,
                        doc="the DUTs mounted on the fixture: {channel: N, serial: ID} each",
                    ),
                },
                name="daq",
            ),
            required=True,
        ),
        "dut_power": F(
            Schema(
                {
                    "kind": F(
                        "str",
                        default="daq",
                        choices=("daq", "scpi"),
                        doc="daq: the DAQ box's power switches; "
                        "scpi: a SCPI supply (E36xx style) on dut_power.resource",
                    ),
                    "resource": F("str", default=None, check=_resource_problem, doc="VISA resource of the supply"),
                    "timeout": F("duration", default=2.0, min=0.05, max=60),
                    "retries": F("int", default=2, min=0, max=10),
                    "identity": _identity("answer to *IDN?"),
                    "lock": F(
                        "bool",
                        default=True,
                        doc="request the instrument's own lock (SYST:LOCK) where its model has one; false: never",
                    ),
                    "voltage_v": F("float", default=5.0, min=0.0, max=60.0, doc="DUT supply voltage"),
                    "current_limit_a": F("float", default=0.1, min=0.001, max=10.0, doc="current limit of each output"),
                    "off_below_v": F(
                        "float",
                        default=0.5,
                        min=0.01,
                        max=5.0,
                        doc="an output counts as off when it says so and measures below this",
                    ),
                    "outputs": F(
                        ListOf(
                            F(
                                Schema(
                                    {
                                        "dut": F("int", required=True, min=1, max=MAX_CHANNELS),
                                        "output": F("int", required=True, min=1, max=16),
                                    },
                                    name="supply outputs",
                                )
                            ),
                            max_len=MAX_CHANNELS,
                        ),
                        default=list,
                        doc="{dut, output} per DUT channel; unset: DUT n on output n",
                    ),
                },
                name="dut_power",
            )
        ),
        "engine": F(
            Schema(
                {
                    "monitor_interval": F("duration", default=30.0, min=0.01, max=600),
                    "dut_thermal_tau_s": F(
                        "float", default=600.0, min=1, doc="DUT mount time constant, for duration estimates"
                    ),
                    "dut_self_heating_c": F(
                        "float", default=1.5, min=0, max=50, doc="DUT temperature rise when powered, for estimates"
                    ),
                    "dut_self_heating_tau_s": F(
                        "float", default=180.0, min=1, doc="time constant of that rise, for estimates"
                    ),
                },
                name="engine",
            )
        ),
        "simulator": F(
            Schema(
                {
                    "pid": F("int", default=None, min=1, doc="process of `bench sim` that serves these ports"),
                    "host": F("str", default=None),
                    "start_ticks": F("int", default=None, min=0, doc="its start time (/proc), to tell a reused PID"),
                    "started": F("str", default=""),
                },
                name="simulator",
            ),
            doc="written by `bench sim --write-bench`: the ports are valid only while it runs",
        ),
    },
    name="bench config",
)


def load_bench(path: str | Path) -> dict:
    """Load and validate a bench config; a register map given as a path is resolved next to it.

    A map path must stay inside the bench config's folder (no absolute paths, no ``..`` out of it):
    a config copied from elsewhere cannot make the controller read files it was not given.
    """
    data, doc = load_validated(path, BENCH_SCHEMA, "bench config")
    check_duts(data, doc)
    instrument_choice(data, doc)
    check_watchdogs(data, doc)
    check_ranges(data, doc)
    m = data["chamber"]["map"]
    if Path(m).suffix or "/" in m or "\\" in m:
        base = Path(path).resolve().parent
        target = (base / m).resolve()
        if not target.is_relative_to(base):
            raise InputError(
                doc.place(("chamber", "map")),
                "chamber.map",
                m,
                "a built-in map name (watlow_f4, ezt570i) or a YAML path inside the bench config's folder",
                "path outside the bench config's folder",
            )
        data["chamber"]["map"] = str(target)
    check_chamber_writes(data, doc)
    check_table_map(data, doc, Path(path).resolve().parent)
    return data


def check_duts(data: dict, doc) -> None:
    """The mounted DUTs: each channel and serial once, every channel within ``daq.channels``;
    stored as ``{channel, serial}`` mappings in channel order."""
    slots = parse_duts(doc, data["daq"]["duts"], ("daq", "duts"))
    box = data["daq"]["channels"]
    for i, item in enumerate(data["daq"]["duts"]):
        channel = item if isinstance(item, int) else item["channel"]
        if channel > box:
            raise InputError(
                doc.place(("daq", "duts", i)),
                f"daq.duts[{i}]",
                f"channel {channel}",
                f"channels 1–{box} (daq.channels)",
                "channel beyond the DAQ's channels",
            )
    data["daq"]["duts"] = [s.to_json() for s in slots]


def check_table_map(data: dict, doc, base: Path) -> None:
    """The rate table's command map loads (a path resolved inside the bench config's folder, as the
    chamber's), and the table limits the config sets are values that map's table accepts."""
    t = data["rate_table"]
    if Path(t["map"]).suffix or "/" in t["map"] or "\\" in t["map"]:
        target = (base / t["map"]).resolve()
        if not target.is_relative_to(base):
            raise InputError(
                doc.place(("rate_table", "map")),
                "rate_table.map",
                t["map"],
                TABLE_MAP_DOC,
                "path outside the bench config's folder",
            )
        t["map"] = str(target)
    for key, value, allowed in bench_limit_problems(load_command_map(t["map"]), t):
        raise InputError(
            doc.place(("rate_table", key)),
            f"rate_table.{key}",
            value,
            allowed,
            "beyond what the rate table's command map accepts",
        )


def check_ranges(data: dict, doc=None) -> None:
    """The chamber's limits form a range (min below max) that holds the safe setpoint: an inverted
    range would otherwise be accepted here and blamed on the procedure later."""
    where = (lambda key: doc.place(key)) if doc is not None else (lambda key: Place("bench config"))
    c = data["chamber"]
    lo, hi = c["limits"]["min_c"], c["limits"]["max_c"]
    if lo >= hi:
        raise InputError(
            where(("chamber", "limits", "min_c")),
            "chamber.limits.min_c",
            lo,
            f"< chamber.limits.max_c ({hi})",
            "inverted chamber temperature range",
        )
    if c["safe_setpoint_c"] not in Range(lo, hi):
        raise InputError(
            where(("chamber", "safe_setpoint_c")),
            "chamber.safe_setpoint_c",
            c["safe_setpoint_c"],
            f"within chamber.limits [{lo}, {hi}] °C",
            "safe setpoint outside the chamber's range",
        )


def check_chamber_writes(data: dict, doc=None, decimals: int | None = None, units_c: bool = True, resolve=None) -> None:
    """Every value the chamber will be sent fits its register: the map's stop sequence, the safe
    setpoint and the limits the procedure's setpoints lie within (range of the register type, and
    the register's own numeric limits). With ``decimals`` unknown (no instrument read yet) the
    check is the one that holds for every decimals setting; ``bench check`` repeats it with the
    instrument's own."""
    c = data["chamber"]
    rmap = load_map(c["map"])
    where = (lambda key: doc.place(key)) if doc is not None else (lambda key: Place("bench config"))
    sp = rmap.roles["setpoint"]
    for key, value in (
        (("chamber", "safe_setpoint_c"), c["safe_setpoint_c"]),
        (("chamber", "limits", "min_c"), c["limits"]["min_c"]),
        (("chamber", "limits", "max_c"), c["limits"]["max_c"]),
    ):
        problem = write_problem(rmap, sp, value, decimals, units_c, resolve)
        if problem:
            raise InputError(
                where(key),
                ".".join(key),
                value,
                problem[1],
                f"the chamber's setpoint register ({rmap.name} {sp}) cannot hold it: {problem[0]}",
            )
    for name, value in rmap.stop_sequence:
        problem = write_problem(rmap, name, value, decimals, units_c, resolve)
        if problem:
            raise InputError(
                Place(f"register map {rmap.name}"),
                f"stop_sequence {name}",
                value,
                problem[1],
                f"the stop sequence writes a value its register cannot hold: {problem[0]}",
            )


def check_watchdogs(data: dict, doc=None) -> None:
    """A watchdog shorter than three monitor intervals would trip while the controller is healthy."""
    interval = data["engine"]["monitor_interval"]
    for section in ("rate_table", "daq"):
        wd = data[section]["watchdog"]
        if wd and wd < 3 * interval:
            place = doc.place((section, "watchdog")) if doc is not None else Place("bench config")
            raise InputError(
                place,
                f"{section}.watchdog",
                f"{wd:g} s",
                f"0 (off) or at least 3 × engine.monitor_interval = {3 * interval:g} s",
                "watchdog shorter than the controller's polling",
            )


def bench_from_dict(data: dict, source: str = "<generated bench config>") -> dict:
    """Validate an in-memory bench config (e.g. the simulated bench's) through the same schema."""
    doc = load_yaml(yaml.safe_dump(data, sort_keys=False), source)
    out = validate(doc, BENCH_SCHEMA)
    instrument_choice(out, doc)
    return out


# -- which instruments: typed ------------------------------------------------------------------------


class DaqKind(str, Enum):
    """Where the DUT samples come from."""

    BOX = "box"
    SCPI = "scpi"


class PowerKind(str, Enum):
    """What switches the DUTs' power."""

    DAQ = "daq"
    SCPI = "scpi"


def scanner_channel(column: int) -> int:
    """Scanner channel of DUT output column c (rate 1, temp 1, rate 2 …): 101…120, then 201…"""
    return 100 * (1 + column // 20) + column % 20 + 1


@dataclass(frozen=True)
class ScanWiring:
    """The scanner channels of one DUT channel's rate and temperature outputs."""

    dut: int
    rate: int
    temp: int


@dataclass(frozen=True)
class ScannerConfig:
    resource: str
    timeout_s: float
    retries: int
    identity: str | None
    range_v: float
    channels: tuple[ScanWiring, ...]
    lock: bool = True  # request the instrument's own lock where its model has one


@dataclass(frozen=True)
class SupplyConfig:
    resource: str
    timeout_s: float
    retries: int
    identity: str | None
    voltage_v: float
    current_limit_a: float
    off_below_v: float
    outputs: dict[int, int]  # DUT channel → supply output
    lock: bool = True  # request the instrument's own lock where its model has one


@dataclass(frozen=True)
class InstrumentChoice:
    """The bench config's sample source and DUT power device, with their settings."""

    daq: DaqKind
    power: PowerKind
    scanner: ScannerConfig | None = None
    supply: SupplyConfig | None = None

    @property
    def uses_scpi(self) -> bool:
        return self.daq is DaqKind.SCPI or self.power is PowerKind.SCPI

    def unwired(self, channels) -> tuple[str, int] | None:
        """The first DUT channel of ``channels`` the chosen instruments cannot read or power: (key, channel)."""
        for c in channels:
            if self.scanner is not None and c not in {w.dut for w in self.scanner.channels}:
                return "daq.scpi.channels", c
            if self.supply is not None and c not in self.supply.outputs:
                return "dut_power.outputs", c
        return None


def instrument_choice(bench: dict, doc=None) -> InstrumentChoice:
    """The typed instrument choice of a validated bench config; a contradiction is refused naming its key.

    Older run stores' bench configs (without ``daq.kind`` or ``dut_power``) are the DAQ box for both.
    """

    def place(*key):
        return doc.place(key) if doc is not None else Place("bench config")

    d = bench["daq"]
    p = bench.get("dut_power") or {}
    n_channels = d.get("channels", 2)
    daq = DaqKind(d.get("kind") or "box")
    power = PowerKind(p.get("kind") or "daq")
    if daq is DaqKind.BOX and not d.get("port"):
        raise InputError(
            place("daq"), "daq.port", "no port", "the DAQ box's serial port (or daq.kind: scpi)", "missing required key"
        )
    if power is PowerKind.DAQ and daq is DaqKind.SCPI:
        raise InputError(
            place("dut_power", "kind") if p else place("daq", "kind"),
            "dut_power.kind",
            "daq",
            "scpi (a SCPI supply) with daq.kind: scpi",
            "a SCPI scanner has no DUT power switches",
        )
    if (daq is DaqKind.SCPI or power is PowerKind.SCPI) and d.get("watchdog"):
        raise InputError(
            place("daq", "watchdog"),
            "daq.watchdog",
            d["watchdog"],
            "0 with a SCPI scanner or supply",
            "the DAQ box's watchdog cannot switch off a SCPI supply's outputs",
        )
    scanner = supply = None
    if daq is DaqKind.SCPI:
        sc = d.get("scpi") or {}
        if not sc.get("resource"):
            raise InputError(
                place("daq", "scpi"),
                "daq.scpi.resource",
                "no resource",
                "the scanner's VISA resource, e.g. TCPIP::host::5025::SOCKET",
                "missing required key",
            )
        items = sc.get("channels") or [
            {"dut": c, "rate": scanner_channel(2 * c - 2), "temp": scanner_channel(2 * c - 1)}
            for c in range(1, n_channels + 1)
        ]
        seen_dut, seen_ch = set(), set()
        for i, item in enumerate(items):
            key = ("daq", "scpi", "channels", i)
            if item["dut"] in seen_dut or item["dut"] > n_channels:
                raise InputError(
                    place(*key, "dut"),
                    f"daq.scpi.channels[{i}].dut",
                    item["dut"],
                    f"each DUT channel 1–{n_channels} (daq.channels) once",
                    "DUT channel given twice" if item["dut"] in seen_dut else "beyond daq.channels",
                )
            seen_dut.add(item["dut"])
            for what in ("rate", "temp"):
                ch = item[what]
                if ch in seen_ch or not 1 <= ch % 100 <= 40 or not 1 <= ch // 100 <= 3:
                    raise InputError(
                        place(*key, what),
                        f"daq.scpi.channels[{i}].{what}",
                        ch,
                        "a scanner channel sNN (slot 1–3, channel 01–40), each once",
                        "scanner channel given twice" if ch in seen_ch else "no such scanner channel",
                    )
                seen_ch.add(ch)
        scanner = ScannerConfig(
            sc["resource"],
            float(sc.get("timeout", 2.0)),
            int(sc.get("retries", 2)),
            sc.get("identity"),
            float(sc.get("range_v", 10.0)),
            tuple(ScanWiring(i["dut"], i["rate"], i["temp"]) for i in items),
            sc.get("lock") is not False,
        )
    if power is PowerKind.SCPI:
        if not p.get("resource"):
            raise InputError(
                place("dut_power"),
                "dut_power.resource",
                "no resource",
                "the supply's VISA resource, e.g. TCPIP::host::5025::SOCKET",
                "missing required key",
            )
        items = p.get("outputs") or [{"dut": c, "output": c} for c in range(1, min(n_channels, 16) + 1)]
        outputs: dict[int, int] = {}
        for i, item in enumerate(items):
            for what, taken in (("dut", outputs.keys()), ("output", outputs.values())):
                if item[what] in taken or (what == "dut" and item["dut"] > n_channels):
                    raise InputError(
                        place("dut_power", "outputs", i, what),
                        f"dut_power.outputs[{i}].{what}",
                        item[what],
                        f"each {'DUT channel 1–' + str(n_channels) if what == 'dut' else 'output'} once",
                        f"{what} given twice" if item[what] in taken else "beyond daq.channels",
                    )
            outputs[item["dut"]] = item["output"]
        supply = SupplyConfig(
            p["resource"],
            float(p.get("timeout", 2.0)),
            int(p.get("retries", 2)),
            p.get("identity"),
            float(p.get("voltage_v", 5.0)),
            float(p.get("current_limit_a", 0.1)),
            float(p.get("off_below_v", 0.5)),
            outputs,
            p.get("lock") is not False,
        )
    return InstrumentChoice(daq, power, scanner, supply)


def check_wiring(plan, bench: dict) -> None:
    """Every DUT channel the procedure uses can be read and powered by the chosen instruments (exit 2
    before anything moves, not when the DUT is first powered hours into the run)."""
    gap = instrument_choice(bench).unwired([s.channel for s in plan.duts])
    if gap is not None:
        key, channel = gap
        raise InputError(
            plan.doc.place(("dut", "channels")) if plan.doc is not None else plan.source,
            "dut.channels",
            f"channel {channel}",
            f"channels the bench config's {key} names",
            f"the bench has no {'scanner channels' if key.startswith('daq') else 'supply output'} "
            f"for DUT channel {channel}",
        )


def default_limits() -> dict:
    """Bench limits used by ``plan`` when no bench config is given."""
    return validate(
        load_yaml(
            yaml.safe_dump(
                {
                    "chamber": {"transport": "tcp", "port": 502},
                    "rate_table": {"port": "loop://"},
                    "daq": {"port": "loop://", "channels": MAX_CHANNELS},
                }
            ),
            "<default bench limits>",
        ),
        BENCH_SCHEMA,
    )


def check_against_bench(plan: Plan, bench: dict) -> None:
    """Refuse a plan that exceeds the bench's instrument limits, naming the procedure line."""
    doc = plan.doc
    plan.duts = resolve_duts(plan, bench)
    check_wiring(plan, bench)  # the chosen scanner and supply reach every DUT channel
    lim = bench["chamber"]["limits"]
    for i, t in enumerate(
        plan.temperatures + ([plan.settings["return_to_c"]] if plan.settings["return_to_c"] is not None else [])
    ):
        if t not in Range(lim["min_c"], lim["max_c"]):
            if i == len(plan.temperatures):
                key, name = ("return_to_c",), "return_to_c"
            elif plan.settings["stages"]:
                key, name = ("stages", i, "temperature_c"), f"stages[{i}].temperature_c"
            elif isinstance(doc.data.get("temperatures_c"), list):
                key, name = ("temperatures_c", i), f"temperatures_c[{i}]"
            else:
                key, name = ("temperatures_c",), "temperatures_c"
            raise InputError(
                doc.place(key),
                name,
                f"{t} °C",
                f"[{lim['min_c']}, {lim['max_c']}] °C (bench chamber limits)",
                "temperature outside the chamber's range",
            )
    tl = bench["rate_table"]
    for d in plan.dwells:
        if abs(d.rate_dps) > tl["max_rate_dps"]:
            raise InputError(
                doc.place(("sweep", "rates_dps")),
                "sweep.rates_dps",
                f"{d.rate_dps} °/s",
                f"|rate| ≤ {tl['max_rate_dps']} °/s (bench table limit)",
                "rate beyond the table's limit",
            )
    acc = plan.settings["table"]["acceleration_dps2"]
    if acc > tl["max_accel_dps2"]:
        raise InputError(
            doc.place(("table", "acceleration_dps2")),
            "table.acceleration_dps2",
            acc,
            f"≤ {tl['max_accel_dps2']} °/s² (bench table limit)",
            "acceleration beyond the table's limit",
        )
    check_reachable(plan, min(acc, tl["max_accel_dps2"]))
    il = plan.settings["interlocks"]
    if il["dut_temp_min_c"] >= il["dut_temp_max_c"]:
        raise InputError(
            doc.place(("interlocks", "dut_temp_min_c")),
            "interlocks.dut_temp_min_c",
            il["dut_temp_min_c"],
            f"< dut_temp_max_c ({il['dut_temp_max_c']})",
            "empty DUT temperature range",
        )


def resolve_duts(plan: Plan, bench: dict) -> tuple[DutSlot, ...]:
    """The plan's DUTs on this bench: each channel within the DAQ's ``daq.channels``, its serial from the
    procedure or else from the bench config's ``daq.duts``; two different serials for one channel are refused."""
    daq = bench.get("daq") or {}
    box = daq.get("channels", MAX_CHANNELS)
    mounted = {d["channel"]: d.get("serial") for d in (daq.get("duts") or []) if isinstance(d, dict)}
    out = []
    for i, slot in enumerate(plan.duts):
        raw = ((plan.doc.data or {}).get("dut") or {}).get("channels") if plan.doc is not None else None
        key = ("dut", "channels", i) if isinstance(raw, list) and i < len(raw) else ("dut", "channels")
        place = plan.doc.place(key) if plan.doc is not None else plan.source
        if slot.channel > box:
            raise InputError(
                place,
                dotted(key),
                f"channel {slot.channel}",
                f"channels 1–{box} (bench config daq.channels: the DAQ's DUT channels)",
                "channel beyond the DAQ's channels",
            )
        serial = slot.serial
        bench_serial = mounted.get(slot.channel)
        if serial is not None and bench_serial is not None and serial != bench_serial:
            raise InputError(
                place,
                dotted(key),
                f"serial {serial} on channel {slot.channel}",
                f"the bench config's serial for that channel ({bench_serial}), or no serial in the procedure",
                "two serial numbers for one DUT",
            )
        out.append(DutSlot(slot.channel, serial or bench_serial))
    serials = [s.serial for s in out if s.serial]
    for s in set(serials):
        if serials.count(s) > 1:
            raise InputError(
                plan.doc.place(("dut", "channels")) if plan.doc is not None else plan.source,
                "dut.channels",
                f"serial {s} on two channels (procedure and bench config daq.duts together)",
                "a different serial number on each DUT",
                "duplicate serial number",
            )
    return tuple(out)
