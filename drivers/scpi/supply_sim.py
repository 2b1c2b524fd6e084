"""The DC power supply double (Keysight E36312A style: three outputs), SCPI over TCP, on the bench clock.

Each output is wired to one DUT (default: output n to DUT n). A DUT is a resistive load
(``load_ohm``) that is powered, in the DUT model of ``drivers.daq.sim``, while its output is on and
the voltage at it reaches ``dut_min_v``; in constant-current limit the voltage drops to
I_limit · R. ``MEASure`` reads back what the output delivers (0 V, 0 A when off).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from bench.core.clock import Clock
from drivers.daq.sim import DutModel
from drivers.scpi.scpi import Message, ScpiError, boolean, channel_list, is_channel_list, nr3, number
from drivers.scpi.server import Client, ScpiInstrument, ScpiServer

IDENT = "gyrobench,SIM-E36312A,SIM{sn:06d},2.1.0-sim"


@dataclass
class Output:
    max_v: float
    max_a: float
    volts: float = 0.0
    amps: float = 0.0
    on: bool = False


def outputs() -> dict[int, Output]:
    """E36312A ratings: output 1 6 V / 5 A, outputs 2 and 3 25 V / 1 A (plus the 3 % over-range)."""
    return {1: Output(6.18, 5.15), 2: Output(25.75, 1.03), 3: Output(25.75, 1.03)}


class SupplyDouble(ScpiInstrument):
    """An E36312A-style supply powering the DUT model; ``server.resource`` is its VISA address."""

    has_lock = True  # SYSTem:LOCK (drivers/scpi/server.py)

    def __init__(
        self,
        model: DutModel,
        clock: Clock,
        world_lock: threading.RLock | None = None,
        wiring: dict[int, int] | None = None,
        load_ohm: float = 200.0,
        dut_min_v: float = 2.7,
        port: int = 0,
        serial: int = 2,
        faults=None,
    ):
        super().__init__()
        self.model = model
        self.clock = clock
        self.faults = faults
        self._world = world_lock if world_lock is not None else threading.RLock()
        self.wiring = wiring if wiring is not None else {n: n - 1 for n in range(1, min(3, len(model.channels)) + 1)}
        self.load_ohm = load_ohm
        self.dut_min_v = dut_min_v
        self.identity = IDENT.format(sn=serial)
        self.outputs = outputs()
        self.selected = 1
        self.stuck_on: set[int] = set()  # a fault: outputs whose relay no longer opens (OUTP OFF has no effect)
        for pattern, handler, query in (
            ("INSTrument[:SELect]", self._inst_select, None),
            ("INSTrument:NSELect", self._inst_nselect, None),
            ("[SOURce:]VOLTage[:LEVel][:IMMediate][:AMPLitude]", lambda m: self._level(m, "volts"), None),
            ("[SOURce:]CURRent[:LEVel][:IMMediate][:AMPLitude]", lambda m: self._level(m, "amps"), None),
            ("OUTPut[:STATe]", self._output, None),
        ):
            self.route(pattern, handler, query)
        for pattern, index in (("MEASure[:SCALar]:VOLTage[:DC]", 0), ("MEASure[:SCALar]:CURRent[:DC]", 1)):
            self.route(pattern, lambda m, i=index: self._measure(m, i), query=True, guard=True)  # a measurement
        self.server = ScpiServer(self, port)

    @property
    def resource(self) -> str:
        return self.server.resource

    def reset(self) -> None:
        with self.lock:
            self.outputs = outputs()
            self.selected = 1
            self._apply()

    # -- helpers ----------------------------------------------------------------------------------
    def _targets(self, m: Message, n_values: int) -> tuple[list[str], list[int]]:
        """Value parameters and the outputs they apply to (a trailing (@list), or the selected one)."""
        params = list(m.params)
        chans = [self.selected]
        if params and is_channel_list(params[-1]):
            chans = channel_list(params.pop(), set(self.outputs))
            if not chans:
                raise ScpiError(-224)
        if len(params) > n_values:
            raise ScpiError(-108)
        if len(params) < n_values:
            raise ScpiError(-109)
        return params, chans

    def delivered(self, n: int) -> tuple[float, float]:
        """(volts, amps) at output ``n``'s terminals, into its DUT load (none: open circuit)."""
        o = self.outputs[n]
        if not o.on:
            return 0.0, 0.0
        if n not in self.wiring:
            return o.volts, 0.0
        v = min(o.volts, o.amps * self.load_ohm)
        return v, v / self.load_ohm

    def _apply(self) -> None:
        """Power each DUT in the model as its output delivers."""
        states = [False] * len(self.model.channels)
        for n, dut in self.wiring.items():
            if dut < len(states):
                states[dut] = self.delivered(n)[0] >= self.dut_min_v
        with self._world:
            self.model.set_power(self.clock.now(), *states)

    # -- commands ---------------------------------------------------------------------------------
    def _inst_select(self, m: Message) -> str | None:
        if m.query:
            return f"CH{self.selected}"
        word = self._single(m).upper()
        for prefix in ("CH", "OUTPUT", "OUTP", "OUT"):
            if word.startswith(prefix) and word[len(prefix) :].isdigit():
                n = int(word[len(prefix) :])
                if n in self.outputs:
                    self.selected = n
                    return None
        raise ScpiError(-224)

    def _inst_nselect(self, m: Message) -> str | None:
        if m.query:
            return str(self.selected)
        n = number(self._single(m), 1, len(self.outputs))
        if n != int(n):
            raise ScpiError(-224)
        self.selected = int(n)
        return None

    def _level(self, m: Message, what: str) -> str | None:
        if m.query:
            _, chans = self._targets(m, 0)
            return ",".join(nr3(getattr(self.outputs[c], what)) for c in chans)
        (value,), chans = self._targets(m, 1)
        for c in chans:
            o = self.outputs[c]
            number(value, 0.0, o.max_v if what == "volts" else o.max_a)  # -222 before anything changes
        for c in chans:
            o = self.outputs[c]
            setattr(o, what, number(value, 0.0, o.max_v if what == "volts" else o.max_a))
        self._apply()
        return None

    def _output(self, m: Message) -> str | None:
        if m.query:
            _, chans = self._targets(m, 0)
            return ",".join("1" if self.outputs[c].on else "0" for c in chans)
        (value,), chans = self._targets(m, 1)
        on = boolean(value)
        for c in chans:
            self.outputs[c].on = on or (c in self.stuck_on and self.outputs[c].on)
        self._apply()
        return None

    def _measure(self, m: Message, index: int) -> str:
        _, chans = self._targets(m, 0)
        return ",".join(nr3(self.delivered(c)[index]) for c in chans)

    @staticmethod
    def _single(m: Message) -> str:
        if not m.params:
            raise ScpiError(-109)
        if len(m.params) > 1:
            raise ScpiError(-108)
        return m.params[0]

    def handle_line(self, line: str, client: Client | None = None) -> str | None:
        asks = "?" in line  # a reply fault hits a message that is answered
        fault = self.faults.take("psu", self.clock.now()) if self.faults is not None and asks else None
        if fault == "psu_no_reply":
            return None
        answer = super().handle_line(line, client)
        if fault == "psu_garbage" and answer is not None:
            return "\xb0\xff" + answer[1:]  # bytes 0xB0 0xFF: not ASCII (a noisy line, a wrong baud rate on a bridge)
        return answer

    def close(self) -> None:
        self.server.close()
