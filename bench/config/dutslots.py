"""The DUT slots of a fixture: a DUT is a DAQ channel and, when given, its serial number.

A procedure's ``dut.channels``, a bench config's ``daq.duts``, ``--dut`` and ``--serial`` all name DUTs
this way, so the channel range, the serial-number rule and the check for a channel or serial given
twice are written here once."""

from __future__ import annotations

import re
from dataclasses import dataclass

from bench.core.errors import InputError
from bench.core.schema import Document, F, OneOf, Schema, dotted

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


def _slot(item: int | dict) -> DutSlot:
    return DutSlot(item, None) if isinstance(item, int) else DutSlot(item["channel"], item["serial"])


def check_folder_names(doc: Document, items: list, path: tuple) -> None:
    """Refuse a serial that is the folder name (``ch03``) of another DUT without one: each DUT's folder in a
    report or an export is its label. Checked on user input only: a stored run is read as it was."""
    slots = [_slot(item) for item in items]
    for i, slot in enumerate(slots):
        clash = next((o for o in slots if o.serial is None and o.label == slot.serial), None)
        if clash is not None:
            raise InputError(
                doc.place(path + (i, "serial")),
                dotted(path + (i, "serial")),
                f"serial {slot.serial} (the folder name of channel {clash.channel}, which has no serial)",
                f"a serial that is no other DUT's folder name ({clash.label}), or one on channel {clash.channel} too",
                "serial clashes with another DUT's folder name",
            )


def parse_duts(doc: Document, items: list, path: tuple) -> tuple[DutSlot, ...]:
    """DUT slots from validated ``channels`` items; a channel or serial given twice is refused naming its line."""
    slots: list[DutSlot] = []
    for i, item in enumerate(items):
        slot = _slot(item)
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
