"""Which instruments a bench config chooses, typed: the DUT samples' source (the DAQ box or a SCPI
scanner) and what switches the DUTs' power (the DAQ box or a SCPI supply), with their settings and
wiring. A choice that contradicts itself is refused naming its key."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from bench.core.errors import InputError, Place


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
