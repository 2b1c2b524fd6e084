"""Driver for the DAQ box (protocol v1: two channels; v2: 1…16 channels; see PROTOCOL.md).

A reader thread drains the serial port continuously (a 40-hour stream must never overflow the OS
buffer) and parses frames as they arrive. Samples are handed out by sequence number: the caller
asks for a range, receives what arrived in it, and is told how many frames were lost. Nothing is
interpolated.

Every command is retried (a timeout, a bad CRC, a failed write) and each retry is reported through
``on_fault`` (on the caller's thread: the engine puts it in the event log); faults the reader
thread meets are reported at the next command or collect. A port that fails (EIO from an
unplugged adapter) is reopened on the next attempt if it is a device node, and the box identified
again (``drivers.serialport.may_reopen``: a lost pty is never reopened); if it stays lost,
``CommLost`` is raised.
"""

from __future__ import annotations

import contextlib
import re
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import serial

from bench.core.errors import CommLost, CommTimeout, InstrumentError, ProtocolError
from bench.physics.model import ADC_MAX, AdcSpec, TempSensorSpec
from drivers.daq import protocol as P
from drivers.serialport import PORT_ERRORS, may_reopen

STATUS_CLIP_SHIFT = 16  # a sample's status word: power mask in bits 0–15, clip mask in bits 16–31


@dataclass
class SampleBlock:
    """Samples of one sequence range, in physical units, raw counts kept.

    ``raw`` holds the box's channels: (n, 2·channels) counts, rate then temperature of channel 1, 2, …;
    ``status`` is one uint32 a sample: power mask | clip mask << 16.
    """

    seq: np.ndarray
    raw: np.ndarray
    status: np.ndarray
    expected: int
    adc: AdcSpec = field(default_factory=AdcSpec)
    sensor: TempSensorSpec = field(default_factory=TempSensorSpec)

    @property
    def lost(self) -> int:
        return self.expected - len(self.seq)

    def rate_mv(self, channel: int) -> np.ndarray:
        return self.adc.to_mv(self.raw[:, 2 * (channel - 1)])

    def temp_c(self, channel: int) -> np.ndarray:
        return self.sensor.to_c(self.adc.to_mv(self.raw[:, 2 * (channel - 1) + 1]))

    def clipped(self, channel: int) -> int:
        col = self.raw[:, 2 * (channel - 1)]
        return int(np.count_nonzero((col == 0) | (col >= ADC_MAX)))

    @property
    def channels(self) -> int:
        return self.raw.shape[1] // 2


class DaqDriver:
    """Serial driver of the DAQ box; ``port`` is any pyserial URL (device, pty path, socket://)."""

    name = "daq"

    def __init__(
        self,
        port: str,
        baudrate: int = 921600,
        timeout_s: float = 1.0,
        retries: int = 3,
        adc: AdcSpec | None = None,
        sensor: TempSensorSpec | None = None,
        on_fault: Callable[[str, str], None] | None = None,
    ):
        self.port = port
        self.baudrate = baudrate
        self.timeout_s = timeout_s
        self.retries = retries
        self.adc = adc or AdcSpec()
        self.sensor = sensor or TempSensorSpec()
        self._ser: serial.SerialBase | None = None
        self._parser = P.StreamParser()
        self._cond = threading.Condition()
        self._chunks: list[np.ndarray] = []
        self._replies: list[P.Reply] = []
        self._last_seq = -1
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cmd_lock = threading.Lock()
        self.comm_faults: list[str] = []
        self.on_fault = on_fault or (lambda kind, msg: None)
        self._reported = 0  # comm_faults already passed to on_fault
        self.last_attempts = 0
        self.identity: str | None = None
        self.channels = 2  # DUT channels of the box: from its identity (``channels=N``), v1 boxes have two
        self._lost = False

    # -- connection ---------------------------------------------------------------------------
    def open(self) -> DaqDriver:
        try:
            self._ser = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=0.05, exclusive=True)
        except (*PORT_ERRORS, ValueError) as exc:
            raise InstrumentError(self.name, f"cannot open port {self.port}", str(exc)) from None
        self._lost = False
        self._stop.clear()
        self._thread = threading.Thread(target=self._reader, name="daq-reader", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self._ser is not None:
            with contextlib.suppress(Exception):
                self._ser.close()
        self._ser = None

    def _reader(self) -> None:
        ser = self._ser
        failing = False
        while not self._stop.is_set() and ser is not None:
            try:
                waiting = ser.in_waiting
                data = ser.read(max(waiting, 1) if waiting else 1)
                if waiting == 0 and data:
                    more = ser.in_waiting
                    if more:
                        data += ser.read(more)
            except (*PORT_ERRORS, TypeError) as exc:
                if self._stop.is_set():
                    return
                if not failing:  # once per outage, not once per poll
                    self._fault(f"serial read failed ({exc})")
                failing = True
                self._stop.wait(0.5)
                continue
            failing = False
            if not data:
                continue
            chunks, replies = self._parser.feed(data)
            if chunks or replies:
                with self._cond:
                    for c in chunks:
                        self._chunks.append(c)
                        self._last_seq = max(self._last_seq, int(c["seq"][-1]))
                    self._replies.extend(replies)
                    self._cond.notify_all()

    @property
    def parse_stats(self) -> P.ParseStats:
        return self._parser.stats

    # -- faults -------------------------------------------------------------------------------
    def _fault(self, message: str) -> None:
        with self._cond:
            self.comm_faults.append(message)

    def report_faults(self) -> None:
        """Pass the faults not yet reported to ``on_fault`` (call on the thread that owns the event log)."""
        with self._cond:
            new = self.comm_faults[self._reported :]
            self._reported = len(self.comm_faults)
        for message in new:
            self.on_fault("daq_comm", message)

    def _port_failed(self) -> None:
        self.close()
        self._lost = True

    # -- commands -----------------------------------------------------------------------------
    def command(self, cmd: int, arg: int = 0) -> bytes:
        """Send a command frame and return the reply payload (retried on timeout, bad CRC or a failed port)."""
        if self._ser is None and not self._lost:
            raise InstrumentError(self.name, "port not open")
        name0 = P.COMMAND_NAMES.get(cmd, hex(cmd))
        if self._lost and not may_reopen(self.port):
            raise CommLost(self.name, f"{name0}: port {self.port} lost", "a pseudo-terminal is never reopened")
        name = P.COMMAND_NAMES.get(cmd, hex(cmd))
        last = ""
        port_lost = False
        try:
            for attempt in range(self.retries + 1):
                if self._lost:
                    try:
                        self.open()
                    except InstrumentError as exc:
                        last, port_lost = str(exc), True
                        self._fault(f"{name}: port {self.port} lost ({exc}) (attempt {attempt + 1})")
                        self._stop.wait(min(0.2 * 2**attempt, 2.0))
                        continue
                    self._same_instrument()
                with self._cmd_lock, self._cond:
                    self._replies = [r for r in self._replies if r.cmd != cmd]
                    try:
                        self._ser.write(P.encode_command(cmd, arg))
                        self._ser.flush()
                    except PORT_ERRORS as exc:
                        last, port_lost = f"write failed: {exc}", True
                        self.comm_faults.append(
                            f"{name}: write failed, port {self.port} lost ({exc}) (attempt {attempt + 1})"
                        )
                        reply = None
                    else:
                        port_lost = False
                        ok = self._cond.wait_for(
                            lambda: any(r.cmd == cmd for r in self._replies), timeout=self.timeout_s
                        )
                        if not ok:
                            last = "no reply"
                            self.comm_faults.append(f"{name}: no reply (attempt {attempt + 1})")
                            continue
                        reply = next(r for r in self._replies if r.cmd == cmd)
                        self._replies.remove(reply)
                if reply is None:
                    self._port_failed()
                    if not may_reopen(self.port):
                        break
                    continue
                if reply.status == P.ST_BAD_CRC:
                    last = "device saw a bad CRC"
                    self._fault(f"{name}: device reported bad CRC (attempt {attempt + 1})")
                    continue
                if reply.status != P.ST_OK:
                    raise ProtocolError(
                        self.name, f"{name} refused", P.STATUS_NAMES.get(reply.status, f"status {reply.status}")
                    )
                self.last_attempts = attempt + 1
                return reply.payload
        finally:
            self.report_faults()
        if port_lost:
            raise CommLost(self.name, f"{name}: port {self.port} lost", last)
        raise CommTimeout(self.name, f"{name} failed after {self.retries + 1} attempts", last)

    def identify(self) -> str:
        """Ask the box who it is; its channel count (``channels=N`` in the answer) is taken from it."""
        self.identity = self.command(P.CMD_IDENT).decode("ascii", "replace")
        m = re.search(r"\bchannels=(\d+)\b", self.identity)
        if m and 1 <= int(m.group(1)) <= P.MAX_CHANNELS:
            self.channels = int(m.group(1))
        return self.identity

    def _same_instrument(self) -> None:
        """After a reopen, before any command: the port must still lead to the box identified first."""
        if self.identity is None:
            return
        known, self.identity = self.identity, None
        try:
            answer = self.identify()
        finally:
            self.identity = known
        if answer != known:
            self._port_failed()
            raise ProtocolError(
                self.name,
                f"a different instrument answers on {self.port} after reconnecting",
                f"{answer!r}, expected {known!r}",
            )

    def status(self) -> dict:
        """Sample rate, power mask (``powered``: the channels on), streaming and frames sent, as read back."""
        payload = self.command(P.CMD_STATUS)
        if len(payload) == P.STATUS_V1_LEN:
            rate, power, streaming, sent = struct.unpack("<HBBI", payload)
            channels = 2
        elif len(payload) == P.STATUS_V2_LEN:
            rate, power, streaming, sent, channels = struct.unpack("<HHBIB", payload)
        else:
            raise ProtocolError(
                self.name,
                "STATUS payload",
                f"{len(payload)} bytes, expected {P.STATUS_V1_LEN} (v1) or {P.STATUS_V2_LEN} (v2)",
            )
        powered = tuple(c for c in range(1, P.MAX_CHANNELS + 1) if power & (1 << (c - 1)))
        return {
            "sample_rate_hz": rate,
            "power_mask": power,
            "powered": powered,
            "channels": channels,
            "power_ch1": bool(power & 1),
            "power_ch2": bool(power & 2),
            "streaming": bool(streaming),
            "frames_sent": sent,
        }

    def set_sample_rate(self, hz: int) -> None:
        self.command(P.CMD_SET_RATE, int(hz))

    def power(self, channels) -> None:
        """Power exactly these DUT channels (an empty set: all off)."""
        self.command(P.CMD_POWER, P.channel_mask(channels))

    def set_power(self, *on: bool) -> None:
        """Power channel 1, 2, … on or off by flag (``set_power(False)``: all off)."""
        self.power([i + 1 for i, flag in enumerate(on) if flag])

    def set_watchdog(self, seconds: int) -> None:
        """Ask the box to power the DUTs off if no command arrives for ``seconds`` (0 disables)."""
        self.command(P.CMD_WATCHDOG, int(seconds))

    def start(self) -> None:
        """Start streaming; sequence numbers restart at 0 and all buffered samples are dropped.

        If START had to be sent again, the box may have started on an earlier copy whose reply was
        lost: what arrived before the last reply is dropped too, so no sample is attributed to the
        wrong start.
        """
        self._clear_stream()
        self.command(P.CMD_START)
        if self.last_attempts > 1:
            self._clear_stream()

    def _clear_stream(self) -> None:
        with self._cond:
            self._chunks.clear()
            self._last_seq = -1

    def stop(self) -> None:
        self.command(P.CMD_STOP)

    # -- samples ------------------------------------------------------------------------------
    @property
    def last_seq(self) -> int:
        with self._cond:
            return self._last_seq

    def collect(self, seq_from: int, seq_to: int, timeout_s: float | None = None) -> SampleBlock:
        """Samples with seq_from ≤ seq ≤ seq_to, waiting until seq_to (or a later frame) arrives."""
        self.report_faults()
        wait = self.timeout_s if timeout_s is None else timeout_s
        with self._cond:
            self._cond.wait_for(lambda: self._last_seq >= seq_to, timeout=wait)
            chunks = self._chunks
            keep = [c for c in chunks if int(c["seq"][-1]) > seq_to]
            parts = [c for c in chunks if int(c["seq"][-1]) >= seq_from and int(c["seq"][0]) <= seq_to]
            self._chunks = [c[c["seq"] > seq_to] if int(c["seq"][0]) <= seq_to else c for c in keep]
        # the identified box's channel count (unidentified: what its frames carry); other frames are not this box's
        dtype = P.samples_dtype(self.channels) if self.identity is not None or not parts else parts[-1].dtype
        parts = [c for c in parts if c.dtype == dtype]
        width = (dtype["raw"].shape or (4,))[0]
        block = np.concatenate(parts) if parts else np.zeros(0, dtype=dtype)
        block = block[(block["seq"] >= seq_from) & (block["seq"] <= seq_to)]
        if len(block) > 1:
            _, unique = np.unique(block["seq"], return_index=True)
            block = block[np.sort(unique)]
        status = block["power"].astype(np.uint32) | (block["clip"].astype(np.uint32) << STATUS_CLIP_SHIFT)
        return SampleBlock(
            block["seq"].astype(np.int64),
            block["raw"].astype(np.uint16).reshape(len(block), width),
            status,
            seq_to - seq_from + 1,
            self.adc,
            self.sensor,
        )

    def discard_before(self, seq: int) -> None:
        with self._cond:
            self._chunks = [c[c["seq"] >= seq] for c in self._chunks if int(c["seq"][-1]) >= seq]
