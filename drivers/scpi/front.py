"""The engine's DAQ when samples and DUT power come from two instruments (a SCPI scanner and/or a
SCPI supply): one object with the DAQ box driver's interface, so the engine and the safe state
are unchanged.

``status()`` reads back both: the sample source's stream state and the power device's outputs;
``collect()`` marks each sample's powered (and clipped) DUT channels as the box's status byte does.
"""

from __future__ import annotations

import numpy as np

from bench.physics import ADC_MAX
from drivers.daq import protocol as P

POWER_FLAGS = (P.FLAG_CH1_POWER, P.FLAG_CH2_POWER)
CLIP_FLAGS = (P.FLAG_CH1_CLIP, P.FLAG_CH2_CLIP)


class DaqFront:
    """Samples from ``sampler`` (DAQ box or scanner), DUT power from ``power`` (a SCPI supply)."""

    name = "daq"

    def __init__(self, sampler, power):
        self.sampler = sampler
        self.power = power
        self._commanded: tuple[bool, ...] = ()

    # the sample source's attributes the engine and CLI read
    @property
    def port(self) -> str:
        return self.sampler.port

    @property
    def identity(self) -> str | None:
        return self.sampler.identity

    @property
    def parse_stats(self):
        return self.sampler.parse_stats

    @property
    def adc(self):
        return self.sampler.adc

    @property
    def last_seq(self) -> int:
        return self.sampler.last_seq

    def close(self) -> None:
        for part in (self.sampler, self.power):
            try:
                part.close()
            except Exception:
                pass

    def report_faults(self) -> None:
        self.sampler.report_faults()

    def set_watchdog(self, seconds: int) -> None:
        self.sampler.set_watchdog(seconds)

    def set_sample_rate(self, hz: int) -> None:
        self.sampler.set_sample_rate(hz)

    def start(self) -> None:
        self.sampler.start()

    def stop(self) -> None:
        self.sampler.stop()

    def discard_before(self, seq: int) -> None:
        self.sampler.discard_before(seq)

    def set_power(self, *on: bool) -> None:
        """DUT power through the power device (a DAQ box sampling here keeps its own switches off)."""
        self.power.set_power(*on)
        self._commanded = tuple(bool(x) for x in on)

    def status(self) -> dict:
        """The sample source's status with the DUT power read back from the power device."""
        st = dict(self.sampler.status())
        powered = self.power.powered()
        for ch in (1, 2):
            st[f"power_ch{ch}"] = bool(powered.get(ch, False))
        st["dut_powered"] = {ch: bool(v) for ch, v in powered.items()}
        return st

    def collect(self, seq_from: int, seq_to: int, timeout_s: float | None = None):
        block = self.sampler.collect(seq_from, seq_to, timeout_s)
        status = np.zeros(len(block.seq), dtype=np.uint8)
        for i, on in enumerate(self._commanded[:2]):
            if on:
                status |= np.uint8(POWER_FLAGS[i])
                col = block.raw[:, 2 * i]
                status[(col == 0) | (col >= ADC_MAX)] |= np.uint8(CLIP_FLAGS[i])
        block.status = status
        return block
