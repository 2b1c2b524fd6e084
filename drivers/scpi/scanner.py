"""Driver of a scanning DAQ/DMM in the style of the Keysight DAQ970A / 34970A, over PyVISA.

It reads each DUT channel's rate and temperature outputs as DC volts on two scanner channels,
swept once per sample by the internal timer (``TRIG:SOUR TIM``, ``TRIG:TIM 1/rate``, ``TRIG:COUN
INF``), with each reading's time since the start of the scan and its channel
(``FORM:READ:TIME ON``, ``FORM:READ:CHAN ON``). Readings are drained from reading memory with
``DATA:POIN?`` / ``DATA:REM?`` and handed to the engine exactly like the DAQ box's: sample k is the
sweep whose time stamp is k / rate, in the run store's counts (``AdcSpec``: the stored stream keeps
its format). A sweep that is missing (memory overflow, a reply lost) is a lost sample, counted,
never filled in.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bench.core.errors import CommTimeout, InstrumentError, ProtocolError
from bench.physics.model import AdcSpec, TempSensorSpec
from drivers.daq import protocol as P
from drivers.daq.driver import SampleBlock
from drivers.scpi.commands import SCANNER
from drivers.scpi.scpi import parse_definite_block
from drivers.scpi.visa import ScpiSession, SessionInstrument, integer

MAX_REMOVE = 50_000  # readings fetched by one DATA:REM? (a few MB of text at most)
POLL_S = 0.05  # wall-clock pause between reads of reading memory while waiting for a sample
SCAN_IN_PROGRESS = 1 << 4  # STAT:OPER:COND? bit


@dataclass(frozen=True)
class ScanChannels:
    """Which scanner channels read one DUT channel's rate and temperature outputs."""

    dut: int
    rate: int
    temp: int


class ScannerDriver(SessionInstrument):
    """The bench's sample source on a SCPI scanner; ``resource`` is a VISA resource string."""

    name = "daq"

    def __init__(
        self,
        resource: str,
        channels: list[ScanChannels],
        timeout_s: float = 2.0,
        retries: int = 2,
        range_v: float = 10.0,
        width_channels: int = 2,
        adc: AdcSpec | None = None,
        sensor: TempSensorSpec | None = None,
        on_fault: Callable[[str, str], None] | None = None,
        lock: bool = True,
    ):
        self.session = ScpiSession("daq", resource, SCANNER, timeout_s, retries, on_fault, lock)
        self.resource = resource
        self.port = resource  # what messages about "the port" name
        self.channels = sorted(channels, key=lambda c: c.dut)
        self.range_v = range_v
        self.timeout_s = timeout_s
        self.adc = adc or AdcSpec()
        self.sensor = sensor or TempSensorSpec()
        self.scan_list = [ch for c in self.channels for ch in (c.rate, c.temp)]
        width = 2 * max([width_channels] + [c.dut for c in self.channels])
        self._column = {}  # scanner channel → column of the raw sample (rate1, temp1, rate2, temp2, …)
        for c in self.channels:
            self._column[c.rate] = 2 * (c.dut - 1)
            self._column[c.temp] = 2 * (c.dut - 1) + 1
        self._width = width
        self.rate_hz = 10
        self.streaming = False
        self.parse_stats = P.ParseStats()
        self.scans_received = 0
        self._chunks: list[tuple[np.ndarray, np.ndarray]] = []  # (seq, raw counts)
        self._pending = np.zeros((0, 3))  # readings of a sweep not yet complete: (k, channel, volts)
        self._last_seq = -1

    # -- connection -----------------------------------------------------------------------------
    def report_faults(self) -> None:
        """Faults are reported as they happen (there is no reader thread)."""

    def set_watchdog(self, seconds: int) -> None:
        if seconds:
            raise InstrumentError(
                self.name, "the scanner has no watchdog", "daq.watchdog must be 0 with daq.kind: scpi"
            )

    def power(self, channels) -> None:
        raise InstrumentError(self.name, "the scanner switches no DUT power", "choose dut_power.kind: scpi")

    # -- scan -----------------------------------------------------------------------------------
    def set_sample_rate(self, hz: int) -> None:
        """Samples per second; the timer has 1 ms resolution, so 1000/hz must be whole milliseconds."""
        if hz < 1 or (1000 % int(hz)) or hz != int(hz):
            raise InstrumentError(
                self.name,
                f"sample rate {hz} Hz",
                "the scan timer has 1 ms resolution: "
                "a rate that divides 1000 (1, 2, 4, 5, 8, 10, 20, 25, 40, 50, 100 … Hz)",
            )
        self.rate_hz = int(hz)

    def start(self) -> None:
        """Configure the scan and start it: sweep 0 is taken now, sweep k at k / rate; buffers are dropped."""
        s = self.session
        s.send("abort")
        s.send("clear_status")
        s.send("configure_dcv", range_v=self.range_v, channels=self.scan_list)
        s.send("time_stamps_on")
        s.send("relative_time")
        s.send("channel_tags_on")
        s.send("scan_list", channels=self.scan_list)
        s.send("timer_trigger")
        s.send("trigger_interval", interval_s=1.0 / self.rate_hz)
        s.send("endless_scan")
        s.check("scan configuration")
        listed = s.ask("scan_list_query", parse=lambda text: parse_definite_block(text.strip()))
        if listed != "(@" + ",".join(map(str, self.scan_list)) + ")":
            raise ProtocolError(self.name, f"scan list reads back {listed}", f"expected {self.scan_list}")
        self._clear_stream()
        s.send("initiate")
        s.check("INIT")
        self.streaming = True

    def stop(self) -> None:
        self.session.send("abort")
        self.session.check("ABOR")
        self.streaming = False

    def status(self) -> dict:
        """Whether a scan is in progress (read back from the instrument), the rate, the sweeps received."""
        self._drain()
        condition = self.session.ask("operation_condition", parse=integer)
        return {
            "sample_rate_hz": self.rate_hz,
            "streaming": bool(condition & SCAN_IN_PROGRESS),
            "frames_sent": self.scans_received,
        }

    def _clear_stream(self) -> None:
        self._chunks.clear()
        self._pending = np.zeros((0, 3))
        self._last_seq = -1

    # -- readings -------------------------------------------------------------------------------
    def _drain_tolerant(self) -> None:
        """Drain, but a scanner that does not answer leaves the samples missing (counted as lost by
        the caller, reported as a fault), as a silent DAQ box does: collecting never raises."""
        try:
            self._drain()
        except (CommTimeout, ProtocolError) as exc:
            self.session.on_fault("daq_comm", f"daq: reading memory not read ({exc})")

    def _drain(self) -> None:
        """Move every reading in the instrument's memory into sweeps (bounded reads)."""
        if not self.streaming:
            return
        for _ in range(100):
            n = self.session.ask("points", parse=integer)
            if n <= 0:
                return
            self._add_readings(self.session.ask("remove", parse=self._readings, count=min(n, MAX_REMOVE)))
            if n <= MAX_REMOVE:
                return

    def _readings(self, text: str) -> np.ndarray:
        """A ``DATA:REM?`` answer as (reading, time, channel) rows; ``ValueError`` (counted) if it is not one."""
        try:
            fields = np.array(text.strip().split(","), dtype=float)
            if fields.size % 3:
                raise ValueError(f"{fields.size} fields, expected reading,time,channel triples")
            if not np.isfinite(fields).all():
                raise ValueError("a field that is not a finite number")
            r = fields.reshape(-1, 3)
            if (r[:, 1] < 0).any() or (r[:, 1] > 1e9).any():
                raise ValueError("a time stamp outside 0…1e9 s")
        except ValueError:
            self.parse_stats.bad_values += 1
            raise
        return r

    def _add_readings(self, r: np.ndarray) -> None:
        period = 1.0 / self.rate_hz
        k = np.rint(r[:, 1] / period)
        readings = np.concatenate([self._pending, np.stack([k, r[:, 2], r[:, 0]], axis=1)])
        unknown = ~np.isin(readings[:, 1], self.scan_list)
        if unknown.any():
            self.parse_stats.bad_values += int(unknown.sum())
            readings = readings[~unknown]
        if not len(readings):
            self._pending = readings
            return
        last_k = readings[-1, 0]
        # the newest sweep may still be arriving; every older one is as complete as it will get
        self._pending = readings[readings[:, 0] == last_k]
        done = readings[readings[:, 0] < last_k]
        if len(self._pending) == len(self.scan_list):
            done, self._pending = readings, np.zeros((0, 3))
        self._add_sweeps(done)

    def _add_sweeps(self, readings: np.ndarray) -> None:
        if not len(readings):
            return
        ks, inverse, counts = np.unique(readings[:, 0], return_inverse=True, return_counts=True)
        raw = np.zeros((len(ks), self._width), dtype=np.uint16)
        seen = np.zeros((len(ks), self._width), dtype=bool)
        cols = np.array([self._column[int(c)] for c in readings[:, 1]])
        raw[inverse, cols] = self.adc.to_counts(readings[:, 2] * 1000.0)
        seen[inverse, cols] = True
        complete = seen[:, [self._column[c] for c in self.scan_list]].all(axis=1) & (counts == len(self.scan_list))
        ks, raw = ks[complete].astype(np.int64), raw[complete]
        fresh = ks > self._last_seq
        ks, raw = ks[fresh], raw[fresh]
        if len(ks):
            self._chunks.append((ks, raw))
            self._last_seq = int(ks[-1])
            self.scans_received += len(ks)

    @property
    def last_seq(self) -> int:
        self._drain_tolerant()
        return self._last_seq

    def collect(self, seq_from: int, seq_to: int, timeout_s: float | None = None) -> SampleBlock:
        """Sweeps with seq_from ≤ seq ≤ seq_to, waiting (wall clock) until seq_to or a later one arrives."""
        wait = self.timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + wait
        self._drain_tolerant()
        while self._last_seq < seq_to and time.monotonic() < deadline and self.streaming:
            time.sleep(POLL_S)
            self._drain_tolerant()
        parts = [(s, r) for s, r in self._chunks if len(s) and s[-1] >= seq_from and s[0] <= seq_to]
        seq = np.concatenate([s for s, _ in parts]) if parts else np.zeros(0, dtype=np.int64)
        raw = np.concatenate([r for _, r in parts]) if parts else np.zeros((0, self._width), dtype=np.uint16)
        keep = (seq >= seq_from) & (seq <= seq_to)
        seq, raw = seq[keep], raw[keep]
        status = np.zeros(len(seq), dtype=np.uint32)  # power and clip masks: set by the front (front.py)
        self._chunks = [(s[s > seq_to], r[s > seq_to]) for s, r in self._chunks if len(s) and s[-1] > seq_to]
        return SampleBlock(seq, raw, status, seq_to - seq_from + 1, self.adc, self.sensor)

    def discard_before(self, seq: int) -> None:
        self._chunks = [(s[s >= seq], r[s >= seq]) for s, r in self._chunks if len(s) and s[-1] >= seq]
