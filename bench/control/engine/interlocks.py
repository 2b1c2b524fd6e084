"""Interlocks: objects installed on the engine, like Bluesky's suspenders.

Each interlock has a *check* (a reason to trip, given the latest readings, or None), an *action*
(``InterlockAction``: abort, pause or redo) and a *clear condition* (by default: the check no
longer trips on fresh readings). The engine evaluates every installed interlock on each monitor
tick, on each collected sample block and while an instrument is silent; it alone decides what a
trip does (``bench.control.engine.monitor``).

An interlock only judges what it is given: a reading that is missing (an instrument silent this
tick, the table rate outside a dwell) is never a trip.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from bench.core.ranges import Range
from bench.core.states import InterlockAction

STUCK_SAMPLES = 200  # identical temperature readings in one dwell that mean a stuck sensor


@dataclass
class Silence:
    """An instrument that has not answered since ``since`` (bench time)."""

    since: float
    error: str


@dataclass
class Readings:
    """What the engine knows now; fields it did not read this time are None."""

    t: float
    chamber_c: float | None = None
    setpoint_c: float | None = None
    setpoint_reached: bool = False
    table_dps: float | None = None  # measured rate (read during dwells only)
    table_cmd_dps: float | None = None
    dut_temp_c: float | None = None
    block: object | None = None  # a SampleBlock just collected
    channels: tuple[int, ...] = (1,)
    silent: dict[str, Silence] = field(default_factory=dict)


@dataclass
class Trip:
    """One interlock trip: who, why, and what the interlock remembers to judge its clearing."""

    interlock: Interlock
    reason: str
    context: dict = field(default_factory=dict)

    @property
    def action(self) -> InterlockAction:
        return self.interlock.action


class Interlock:
    """Base class. Subclasses define ``name`` and ``check``; ``cleared`` defaults to 'check passes'."""

    name = "interlock"

    def __init__(self, action: InterlockAction = InterlockAction.ABORT):
        self.action = InterlockAction(action)

    def check(self, r: Readings) -> Trip | None:
        raise NotImplementedError

    def cleared(self, trip: Trip, r: Readings) -> bool | None:
        """True when the condition behind ``trip`` is gone; None when these readings cannot tell."""
        again = self.check(r)
        return again is None if self._can_judge(r) else None

    def _can_judge(self, r: Readings) -> bool:
        return True

    def __repr__(self) -> str:
        return f"{type(self).__name__}(action={self.action.value})"


class ChamberLimits(Interlock):
    """The chamber air beyond its limits (2 °C of margin): heating or cooling out of control."""

    name = "chamber_limits"

    def __init__(self, min_c: float, max_c: float, action: InterlockAction = InterlockAction.ABORT):
        super().__init__(action)
        self.min_c, self.max_c = min_c, max_c

    def check(self, r: Readings) -> Trip | None:
        pv = r.chamber_c
        if pv is not None and (pv < self.min_c - 2.0 or pv > self.max_c + 2.0):
            return Trip(self, f"chamber at {pv:.1f} °C outside its limits [{self.min_c}, {self.max_c}] °C")
        return None

    def _can_judge(self, r: Readings) -> bool:
        return r.chamber_c is not None


class ChamberDeviation(Interlock):
    """The chamber drifted from a setpoint it had reached."""

    name = "chamber_deviation"

    def __init__(self, deviation_c: float, action: InterlockAction = InterlockAction.ABORT):
        super().__init__(action)
        self.deviation_c = deviation_c

    def check(self, r: Readings) -> Trip | None:
        pv, sp = r.chamber_c, r.setpoint_c
        if pv is not None and sp is not None and r.setpoint_reached and abs(pv - sp) > self.deviation_c:
            return Trip(
                self, f"chamber at {pv:.2f} °C deviates from setpoint {sp} °C by more than {self.deviation_c} °C"
            )
        return None

    def _can_judge(self, r: Readings) -> bool:
        return r.chamber_c is not None


class TableRateDeviation(Interlock):
    """The table's measured rate away from its command during a dwell."""

    name = "table_rate_deviation"

    def __init__(self, deviation_dps: float, action: InterlockAction = InterlockAction.ABORT):
        super().__init__(action)
        self.deviation_dps = deviation_dps

    def check(self, r: Readings) -> Trip | None:
        rate, cmd = r.table_dps, r.table_cmd_dps
        if rate is not None and cmd is not None and abs(rate - cmd) > self.deviation_dps:
            return Trip(
                self, f"table at {rate:.3f} °/s deviates from command {cmd} °/s by more than {self.deviation_dps} °/s"
            )
        return None

    def _can_judge(self, r: Readings) -> bool:
        return r.table_dps is not None and r.table_cmd_dps is not None


class DutTemperature(Interlock):
    """The DUT's own temperature sensor outside the allowed range."""

    name = "dut_temperature"

    def __init__(self, min_c: float, max_c: float, action: InterlockAction = InterlockAction.ABORT):
        super().__init__(action)
        self.min_c, self.max_c = min_c, max_c

    def check(self, r: Readings) -> Trip | None:
        t = r.dut_temp_c
        if t is not None and t not in Range(self.min_c, self.max_c):
            return Trip(self, f"DUT temperature {t:.2f} °C outside [{self.min_c}, {self.max_c}] °C")
        return None

    def _can_judge(self, r: Readings) -> bool:
        return r.dut_temp_c is not None


class StuckSensor(Interlock):
    """A real temperature output always shows noise of about an LSB; a flat line is a stuck sensor."""

    name = "stuck_sensor"

    def check(self, r: Readings) -> Trip | None:
        block = r.block
        if block is None or len(block.seq) < STUCK_SAMPLES:
            return None
        for ch in r.channels:
            counts = block.raw[:, 2 * (ch - 1) + 1]
            if int(counts.max()) == int(counts.min()):
                return Trip(
                    self,
                    f"DUT {ch} temperature sensor stuck at {float(block.temp_c(ch)[0]):.2f} °C "
                    f"({len(counts)} identical readings)",
                    {"channel": ch},
                )
        return None

    def _can_judge(self, r: Readings) -> bool:
        return r.block is not None and len(r.block.seq) >= STUCK_SAMPLES


class CommLoss(Interlock):
    """An instrument silent (after the driver's retries) for longer than the comm-loss time-out."""

    name = "comm_loss"

    def __init__(self, limit_s: float, action: InterlockAction = InterlockAction.ABORT):
        super().__init__(action)
        self.limit_s = limit_s

    def check(self, r: Readings) -> Trip | None:
        for instrument, s in r.silent.items():
            if r.t - s.since >= self.limit_s:
                return Trip(
                    self,
                    f"comm loss: {instrument} silent for {r.t - s.since:.0f} s (limit {self.limit_s:.0f} s): {s.error}",
                    {"instrument": instrument},
                )
        return None

    def cleared(self, trip: Trip, r: Readings) -> bool | None:
        return trip.context["instrument"] not in r.silent


def default_interlocks(settings: dict, bench: dict) -> list[Interlock]:
    """The interlocks every run installs, with the procedure's thresholds and interlock policy."""
    il = settings["interlocks"]
    lim = bench["chamber"]["limits"]
    action = InterlockAction(settings["policy"]["interlock_action"])
    return [
        CommLoss(il["comm_loss"], action),
        ChamberLimits(lim["min_c"], lim["max_c"], action),
        ChamberDeviation(il["chamber_deviation_c"], action),
        TableRateDeviation(il["table_rate_deviation_dps"], action),
        DutTemperature(il["dut_temp_min_c"], il["dut_temp_max_c"], action),
        StuckSensor(action),
    ]
