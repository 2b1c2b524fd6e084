"""Bench config: which instruments, on which ports, with which limits (schema-validated YAML)."""

from __future__ import annotations

from pathlib import Path

import yaml

from bench.procedure import DUT_ITEM, MAX_CHANNELS, parse_duts
from bench.schema import F, ListOf, OneOf, Schema, load_validated, load_yaml, validate
from drivers.ratetable.commandmap import DEFAULT_MAP as DEFAULT_TABLE_MAP
from drivers.ratetable.commandmap import MAP_OPTION_DOC as TABLE_MAP_DOC
from drivers.ratetable.commandmap import map_option_problem as table_map_problem


def _regex_problem(text: str) -> str | None:
    import re

    try:
        re.compile(text)
    except re.error as exc:
        return f"not a regular expression ({exc})"
    return None


def _identity(what: str) -> F:
    return F("str", default=None, check=_regex_problem,
             doc=f"regular expression the {what} must match; unset: any well-formed answer")

def _serial_problem(text: str) -> str | None:
    from bench.procedure import SERIAL_RE, SERIAL_RULE

    return None if SERIAL_RE.match(text) else f"not a serial number ({SERIAL_RULE})"


BENCH_SCHEMA = Schema({
    "name": F("str", default="bench"),
    "reference_dut": F("str", default=None, check=_serial_problem,
                       doc="serial of the bench's reference DUT, recalibrated to watch the bench drift (docs/lot.md)"),
    "chamber": F(Schema({
        "transport": F("str", required=True, choices=("tcp", "rtu")),
        "host": F("str", default="127.0.0.1"),
        "port": F(OneOf([F("int", min=1, max=65535), F("str")]), required=True,
                  doc="TCP port for tcp, serial device for rtu"),
        "unit": F("int", default=None, min=0, max=247),
        "map": F("str", default="watlow_f4", doc="watlow_f4 | ezt570i | path to a map YAML"),
        "baudrate": F("int", default=9600, choices=(1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200)),
        "parity": F("str", default="N", choices=("N", "E", "O")),
        "stopbits": F("int", default=1, choices=(1, 2)),
        "timeout": F("duration", default=1.0, min=0.05, max=30),
        "retries": F("int", default=3, min=0, max=10),
        "safe_setpoint_c": F("float", default=25.0, min=-40, max=60),
        "identity": F(Schema({}, name="identity registers", extra=True),
                      doc="identify registers of the map and the values they must read, e.g. {units: 1}"),
        "limits": F(Schema({
            "min_c": F("float", default=-40.0),
            "max_c": F("float", default=85.0),
            "heat_rate_c_per_min": F("float", default=3.0, min=0.01, max=100),
            "cool_rate_c_per_min": F("float", default=2.0, min=0.01, max=100),
            "settle_tau_s": F("float", default=240.0, min=1, max=1e5, doc="first-order time constant near setpoint"),
        }, name="chamber limits")),
    }, name="chamber"), required=True),
    "rate_table": F(Schema({
        "port": F("str", required=True, doc="pyserial URL: /dev/ttyUSB0, a pty path, socket://host:port"),
        "baudrate": F("int", default=9600),
        "timeout": F("duration", default=1.0, min=0.05, max=30),
        "retries": F("int", default=3, min=0, max=10),
        "max_rate_dps": F("float", default=300.0, min=1),
        "max_accel_dps2": F("float", default=100.0, min=0.1),
        "watchdog": F("duration", default=0.0, min=0, doc="table stops if the controller is silent this long (0: off)"),
        "map": F("str", default=DEFAULT_TABLE_MAP, check=table_map_problem, doc=TABLE_MAP_DOC),
        "identity": _identity("answer to the map's identify command"),
    }, name="rate_table"), required=True),
    "daq": F(Schema({
        "port": F("str", required=True),
        "baudrate": F("int", default=921600),
        "timeout": F("duration", default=2.0, min=0.05, max=60),
        "retries": F("int", default=3, min=0, max=10),
        "adc_full_scale_mv": F("float", default=5000.0, min=1),
        "temp_offset_mv": F("float", default=500.0),
        "temp_slope_mv_per_c": F("float", default=10.0, min=0.01),
        "watchdog": F("duration", default=0.0, min=0, doc="DUT power off if the controller is silent this long (0: off)"),
        "identity": _identity("answer to IDENT"),
        "channels": F("int", default=2, min=1, max=MAX_CHANNELS, doc="the DAQ's DUT channels (the box reports its own)"),
        "duts": F(ListOf(DUT_ITEM, max_len=MAX_CHANNELS), default=list,
                  doc="the DUTs mounted on the fixture: {channel: N, serial: ID} each"),
    }, name="daq"), required=True),
    "engine": F(Schema({
        "monitor_interval": F("duration", default=30.0, min=0.01, max=600),
        "dut_thermal_tau_s": F("float", default=600.0, min=1, doc="DUT mount time constant, for duration estimates"),
        "dut_self_heating_c": F("float", default=1.5, min=0, max=50, doc="DUT temperature rise when powered, for estimates"),
        "dut_self_heating_tau_s": F("float", default=180.0, min=1, doc="time constant of that rise, for estimates"),
    }, name="engine")),
    "simulator": F(Schema({
        "pid": F("int", default=None, min=1, doc="process of `bench sim` that serves these ports"),
        "host": F("str", default=None),
        "start_ticks": F("int", default=None, min=0, doc="its start time (/proc), to tell a reused PID"),
        "started": F("str", default=""),
    }, name="simulator"), doc="written by `bench sim --write-bench`: the ports are valid only while it runs"),
}, name="bench config")


def load_bench(path: str | Path) -> dict:
    """Load and validate a bench config; a register map given as a path is resolved next to it.

    A map path must stay inside the bench config's folder (no absolute paths, no ``..`` out of it):
    a config copied from elsewhere cannot make the controller read files it was not given.
    """
    data, doc = load_validated(path, BENCH_SCHEMA, "bench config")
    check_duts(data, doc)
    check_watchdogs(data, doc)
    check_ranges(data, doc)
    m = data["chamber"]["map"]
    if Path(m).suffix or "/" in m or "\\" in m:
        base = Path(path).resolve().parent
        target = (base / m).resolve()
        if not target.is_relative_to(base):
            from bench.errors import InputError

            raise InputError(doc.place(("chamber", "map")), "chamber.map", m,
                             "a built-in map name (watlow_f4, ezt570i) or a YAML path inside the bench config's folder",
                             "path outside the bench config's folder")
        data["chamber"]["map"] = str(target)
    check_chamber_writes(data, doc)
    check_table_map(data, doc, Path(path).resolve().parent)
    return data


def check_duts(data: dict, doc) -> None:
    """The mounted DUTs: each channel and serial once, every channel within ``daq.channels``;
    stored as ``{channel, serial}`` mappings in channel order."""
    from bench.errors import InputError

    slots = parse_duts(doc, data["daq"]["duts"], ("daq", "duts"))
    box = data["daq"]["channels"]
    for i, item in enumerate(data["daq"]["duts"]):
        channel = item if isinstance(item, int) else item["channel"]
        if channel > box:
            raise InputError(doc.place(("daq", "duts", i)), f"daq.duts[{i}]", f"channel {channel}",
                             f"channels 1–{box} (daq.channels)", "channel beyond the DAQ's channels")
    data["daq"]["duts"] = [s.to_json() for s in slots]


def check_table_map(data: dict, doc, base: Path) -> None:
    """The rate table's command map loads (a path resolved inside the bench config's folder, as the
    chamber's), and the table limits the config sets are values that map's table accepts."""
    from bench.errors import InputError
    from drivers.ratetable.commandmap import bench_limit_problems, load_command_map

    t = data["rate_table"]
    if Path(t["map"]).suffix or "/" in t["map"] or "\\" in t["map"]:
        target = (base / t["map"]).resolve()
        if not target.is_relative_to(base):
            raise InputError(doc.place(("rate_table", "map")), "rate_table.map", t["map"], TABLE_MAP_DOC,
                             "path outside the bench config's folder")
        t["map"] = str(target)
    for key, value, allowed in bench_limit_problems(load_command_map(t["map"]), t):
        raise InputError(doc.place(("rate_table", key)), f"rate_table.{key}", value, allowed,
                         "beyond what the rate table's command map accepts")


def check_ranges(data: dict, doc=None) -> None:
    """The chamber's limits form a range (min below max) that holds the safe setpoint: an inverted
    range would otherwise be accepted here and blamed on the procedure later."""
    from bench.errors import InputError, Place

    where = (lambda key: doc.place(key)) if doc is not None else (lambda key: Place("bench config"))
    c = data["chamber"]
    lo, hi = c["limits"]["min_c"], c["limits"]["max_c"]
    if lo >= hi:
        raise InputError(where(("chamber", "limits", "min_c")), "chamber.limits.min_c", lo,
                         f"< chamber.limits.max_c ({hi})", "inverted chamber temperature range")
    if not lo <= c["safe_setpoint_c"] <= hi:
        raise InputError(where(("chamber", "safe_setpoint_c")), "chamber.safe_setpoint_c", c["safe_setpoint_c"],
                         f"within chamber.limits [{lo}, {hi}] °C", "safe setpoint outside the chamber's range")


def check_chamber_writes(data: dict, doc=None, decimals: int | None = None, units_c: bool = True,
                         resolve=None) -> None:
    """Every value the chamber will be sent fits its register: the map's stop sequence, the safe
    setpoint and the limits the procedure's setpoints lie within (range of the register type, and
    the register's own numeric limits). With ``decimals`` unknown (no instrument read yet) the
    check is the one that holds for every decimals setting; ``bench check`` repeats it with the
    instrument's own."""
    from bench.errors import InputError, Place
    from drivers.chamber.registermap import load_map, write_problem

    c = data["chamber"]
    rmap = load_map(c["map"])
    where = (lambda key: doc.place(key)) if doc is not None else (lambda key: Place("bench config"))
    sp = rmap.roles["setpoint"]
    for key, value in ((("chamber", "safe_setpoint_c"), c["safe_setpoint_c"]),
                       (("chamber", "limits", "min_c"), c["limits"]["min_c"]),
                       (("chamber", "limits", "max_c"), c["limits"]["max_c"])):
        problem = write_problem(rmap, sp, value, decimals, units_c, resolve)
        if problem:
            raise InputError(where(key), ".".join(key), value, problem[1],
                             f"the chamber's setpoint register ({rmap.name} {sp}) cannot hold it: {problem[0]}")
    for name, value in rmap.stop_sequence:
        problem = write_problem(rmap, name, value, decimals, units_c, resolve)
        if problem:
            raise InputError(Place(f"register map {rmap.name}"), f"stop_sequence {name}", value, problem[1],
                             f"the stop sequence writes a value its register cannot hold: {problem[0]}")


def check_watchdogs(data: dict, doc=None) -> None:
    """A watchdog shorter than three monitor intervals would trip while the controller is healthy."""
    from bench.errors import InputError, Place

    interval = data["engine"]["monitor_interval"]
    for section in ("rate_table", "daq"):
        wd = data[section]["watchdog"]
        if wd and wd < 3 * interval:
            place = doc.place((section, "watchdog")) if doc is not None else Place("bench config")
            raise InputError(place, f"{section}.watchdog", f"{wd:g} s",
                             f"0 (off) or at least 3 × engine.monitor_interval = {3 * interval:g} s",
                             "watchdog shorter than the controller's polling")


def bench_from_dict(data: dict, source: str = "<generated bench config>") -> dict:
    """Validate an in-memory bench config (e.g. the simulated bench's) through the same schema."""
    return validate(load_yaml(yaml.safe_dump(data, sort_keys=False), source), BENCH_SCHEMA)


def default_limits() -> dict:
    """Bench limits used by ``plan`` when no bench config is given."""
    return validate(load_yaml(yaml.safe_dump({"chamber": {"transport": "tcp", "port": 502},
                                              "rate_table": {"port": "loop://"},
                                              "daq": {"port": "loop://", "channels": MAX_CHANNELS}}),
                              "<default bench limits>"), BENCH_SCHEMA)
