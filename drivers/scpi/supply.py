"""Driver of a programmable DC supply in the style of the Keysight E36xx (E36312A, E3631A family),
over PyVISA: the DUTs' power, one output per DUT channel.

Every command names its outputs with a channel list (``VOLT 5,(@1)``, ``OUTP ON,(@1,2)``,
``MEAS:VOLT? (@1)``), so no ``INSTrument`` selection state is relied on. Before an output is
switched on its voltage and current limit are written and checked. The power read-back (the safe
state's) is ``OUTP?`` and the measured voltage: an output counts as off only if it says off and
its terminals measure below ``off_below_v``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from bench.core.errors import InstrumentError
from drivers.scpi.commands import SUPPLY
from drivers.scpi.visa import ScpiSession, SessionInstrument


class SupplyDriver(SessionInstrument):
    """DUT power on a SCPI supply; ``outputs`` maps DUT channel → supply output."""

    name = "dut_power"

    def __init__(
        self,
        resource: str,
        outputs: dict[int, int],
        voltage_v: float = 5.0,
        current_limit_a: float = 0.1,
        off_below_v: float = 0.5,
        timeout_s: float = 2.0,
        retries: int = 2,
        on_fault: Callable[[str, str], None] | None = None,
        lock: bool = True,
    ):
        self.session = ScpiSession("dut_power", resource, SUPPLY, timeout_s, retries, on_fault, lock)
        self.resource = resource
        self.port = resource
        self.outputs = dict(sorted(outputs.items()))
        self.voltage_v = voltage_v
        self.current_limit_a = current_limit_a
        self.off_below_v = off_below_v
        self._configured = False

    def configure(self) -> None:
        """Voltage and current limit of every DUT output (written, then the error queue checked)."""
        outs = list(self.outputs.values())
        for name, value in (("voltage", {"volts": self.voltage_v}), ("current_limit", {"amps": self.current_limit_a})):
            try:
                SUPPLY[name].render(outputs=outs, **value)  # both checked before either is sent
            except ValueError as exc:
                raise InstrumentError(self.name, "command refused before sending", str(exc)) from None
        self.session.send("voltage", volts=self.voltage_v, outputs=outs)
        self.session.send("current_limit", amps=self.current_limit_a, outputs=outs)
        self.session.check("output settings")
        self._configured = True

    def power(self, channels) -> None:
        """Power exactly these DUT channels (an empty set: all off); a channel without an output is refused."""
        chosen = {int(c) for c in channels}
        wanted = {ch: ch in chosen for ch in self.outputs}
        extra = sorted(chosen - set(self.outputs))
        if extra:
            raise InstrumentError(
                self.name,
                f"DUT channel(s) {extra} have no supply output",
                f"dut_power.outputs names {sorted(self.outputs)}",
            )
        on_outs = [self.outputs[ch] for ch, v in wanted.items() if v]
        if on_outs and not self._configured:
            self.configure()  # voltage and limit before any output is switched on
        off = [self.outputs[ch] for ch, v in wanted.items() if not v]
        if off:
            self.session.send("output", state="OFF", outputs=off)
        if on_outs:
            self.session.send("output", state="ON", outputs=on_outs)
        self.session.check("output switching")

    def readback(self) -> dict[int, tuple[bool, float, float]]:
        """DUT channel → (output on, measured volts, measured amps)."""
        outs = list(self.outputs.values())
        states = self._values("output_query", outs)
        volts = self._values("measure_voltage", outs)
        amps = self._values("measure_current", outs)
        return {ch: (bool(states[i]), volts[i], amps[i]) for i, ch in enumerate(self.outputs)}

    def _values(self, command: str, outs: list[int]) -> list[float]:
        """One finite number per output (a garbled answer is asked again, then ``GarbledReply``)."""

        def parse(text: str) -> list[float]:
            values = [float(x) for x in text.strip().split(",")]
            if len(values) != len(outs) or not all(math.isfinite(v) for v in values):
                raise ValueError(f"{len(values)} values for {len(outs)} outputs, or one not finite")
            return values

        return self.session.ask(command, parse=parse, outputs=outs)

    def powered(self) -> dict[int, bool]:
        """DUT channel → powered, as read back: on, or off but still measuring ``off_below_v`` or more."""
        return {ch: on or volts >= self.off_below_v for ch, (on, volts, _) in self.readback().items()}
