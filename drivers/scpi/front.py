"""The engine's DAQ when samples and DUT power come from two instruments (a SCPI scanner and/or a
SCPI supply): one object with the DAQ box driver's interface, so the engine and the safe state
are unchanged.

``status()`` reads back both: the sample source's stream state and the power device's outputs;
``collect()`` marks each sample's powered (and clipped) DUT channels as the box's status byte does.
"""

from __future__ import annotations

import contextlib

import numpy as np

from bench.physics.model import ADC_MAX
from drivers.daq.driver import STATUS_CLIP_SHIFT


class DaqFront:
    """Samples from ``sampler`` (DAQ box or scanner), DUT power from ``power`` (a SCPI supply)."""

    name = "daq"

    def __init__(self, sampler, power, channels: int = 2):
        self.sampler = sampler
        self.power_device = power
        self.channels = channels  # DUT channels of a sample (daq.channels)
        self._commanded: frozenset[int] = frozenset()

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
        for part in (self.sampler, self.power_device):
            with contextlib.suppress(Exception):
                part.close()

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

    def power(self, channels) -> None:
        """Power exactly these DUT channels through the power device (a DAQ box sampling here keeps
        its own switches as they are: off)."""
        chosen = frozenset(int(c) for c in channels)
        self._commanded = frozenset()  # unknown until the device has taken it
        self.power_device.power(chosen)
        self._commanded = chosen

    def set_power(self, *on: bool) -> None:
        self.power([i + 1 for i, flag in enumerate(on) if flag])

    def status(self) -> dict:
        """The sample source's status with the DUT power read back from the power device."""
        st = dict(self.sampler.status())
        powered = tuple(sorted(c for c, on in self.power_device.powered().items() if on))
        mask = sum(1 << (c - 1) for c in powered)
        st.update(
            powered=powered,
            power_mask=mask,
            channels=max(self.channels, *powered) if powered else self.channels,
            power_ch1=1 in powered,
            power_ch2=2 in powered,
        )
        return st

    def collect(self, seq_from: int, seq_to: int, timeout_s: float | None = None):
        """The sample source's samples, each marked with the powered channels and, of those, the clipped."""
        block = self.sampler.collect(seq_from, seq_to, timeout_s)
        power = sum(1 << (c - 1) for c in self._commanded)
        status = np.full(len(block.seq), power, dtype=np.uint32)
        for c in self._commanded:
            if 2 * c <= block.raw.shape[1]:
                col = block.raw[:, 2 * (c - 1)]
                status[(col == 0) | (col >= ADC_MAX)] |= np.uint32(1 << (c - 1 + STATUS_CLIP_SHIFT))
        block.status = status
        return block
