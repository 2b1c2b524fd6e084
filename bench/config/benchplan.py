"""A plan judged on a bench: its temperatures, rates and acceleration within the bench config's limits,
each rate change one the table makes before ``table.at_rate_timeout``, every DUT channel wired to the
chosen instruments, and each DUT's serial from the procedure or the bench config's mounted DUTs. A plan
the bench cannot run is refused naming the procedure's line and key, before anything moves."""

from __future__ import annotations

from bench.config.dutslots import MAX_CHANNELS, DutSlot
from bench.config.instrumentchoice import instrument_choice
from bench.config.procedure import Dwell, Plan, TableStop
from bench.core.errors import InputError
from bench.core.ranges import Range
from bench.core.schema import dotted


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
