"""The DUTs of a production fixture as the analysis sees them: which channels an input holds, their
serial numbers, and which one ``--dut`` names (a channel number or a serial).

A run store records its DUTs (meta ``duts``: channel and serial each, from the procedure and the
bench config); older stores and recording CSVs give channels only.
"""

from __future__ import annotations

from pathlib import Path

from bench.config.dutchoice import ALL
from bench.config.dutslots import DutSlot
from bench.core.errors import InputError, Place
from bench.data import recording
from bench.data.recording import recording_from_store
from bench.data.store import RunStore, mask_channels


def store_duts(store) -> list[DutSlot]:
    """The DUTs a run store recorded: its ``duts`` meta, else the channels its dwells hold (no serials)."""
    meta = store.meta("duts")
    if meta:
        return [DutSlot(int(d["channel"]), d.get("serial")) for d in meta]
    mask = 0
    for (m,) in store.db.execute("SELECT DISTINCT channel_mask FROM dwells"):
        mask |= int(m)
    return [DutSlot(c) for c in mask_channels(mask)]


def recording_duts(rec) -> list[DutSlot]:
    """The DUTs of a recording (channels from its ``dut`` column; a recording carries no serials)."""
    return [DutSlot(c) for c in rec.duts()]


def describe(duts: list[DutSlot]) -> str:
    return ", ".join(f"{d.channel} ({d.serial})" if d.serial else str(d.channel) for d in duts)


def choose_dut(
    source: str | Path, duts: list[DutSlot], wanted: str | int | None, what: str = "fit", allow_all: bool = False
) -> DutSlot:
    """The DUT ``--dut`` names (channel number or serial), or the only one; several DUTs without
    ``--dut`` and a DUT not in the input are refused (exit 2) listing the input's DUTs. With
    ``allow_all`` the refusals also offer ``--dut all`` (see `choose_duts`)."""
    if not duts:
        raise InputError(Place(str(source)), None, "no DUT channels", "recorded dwells of at least one DUT")
    if wanted is None:
        if len(duts) > 1:
            how = (
                f"--dut CHANNEL, --dut SERIAL or --dut {ALL} to say which one to {what} ({ALL}: every DUT)"
                if allow_all
                else f"--dut CHANNEL or --dut SERIAL to say which one to {what} (or `bench report` for all)"
            )
            raise InputError(
                Place(str(source)), "--dut", f"DUT channels {describe(duts)} in the input", how, "several DUTs"
            )
        return duts[0]
    text = str(wanted).strip()
    for d in duts:
        if (text.isdigit() and d.channel == int(text)) or (d.serial is not None and d.serial == text):
            return d
    raise InputError(
        Place(str(source)),
        "--dut",
        f"--dut {text}",
        f"a DUT of the input: channel {describe(duts)}" + (f", or {ALL}" if allow_all else ""),
        "no such DUT",
    )


def choose_duts(
    source: str | Path, duts: list[DutSlot], wanted: str | int | None, what: str = "diagnose"
) -> list[DutSlot]:
    """Every DUT for ``--dut all``, else the one `choose_dut` picks (with the same refusals, offering ``all``)."""
    if wanted is not None and str(wanted).strip().lower() == ALL:
        if not duts:
            raise InputError(Place(str(source)), None, "no DUT channels", "recorded dwells of at least one DUT")
        return list(duts)
    return [choose_dut(source, duts, wanted, what, allow_all=True)]


def dut_recording(path: str | Path, dut: str | int | None):
    """(recording of one DUT, its slot) from a run store or recording CSV; a store is read for that DUT only.
    Several DUTs without ``dut`` are refused (exit 2, `choose_dut`)."""
    rec, slots = duts_recording(path, dut)
    if len(slots) > 1:
        raise InputError(
            Place(str(path)),
            "--dut",
            f"--dut {dut}",
            f"one DUT of the input: channel {describe(slots)}",
            "one DUT's recording asked for",
        )
    return rec, slots[0]


def duts_recording(path: str | Path, dut: str | int | None) -> tuple:
    """(recording, slots): the DUTs ``dut`` names (a channel, a serial, ``all``, or None for the only one)
    and one recording holding them, read once; a run store is read for those channels only."""
    p = Path(path)
    if p.is_dir():
        store = RunStore.open(p, readonly=True, complete=True)
        try:
            store.require_complete()
            slots = choose_duts(p, store_duts(store), dut)
            return recording_from_store(store, channels=tuple(s.channel for s in slots)), slots
        finally:
            store.close()
    if not p.exists():
        raise InputError(Place(str(p)), None, "no such file or run", "a run store directory or a recording CSV")
    rec = recording.read_csv(p)
    return rec, choose_duts(p, recording_duts(rec), dut)
