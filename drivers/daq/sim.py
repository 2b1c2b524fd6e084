"""Simulated DAQ box: a DUT physics model, and the interface that speaks protocol v1 on a pty.

The model is advanced by the clock; at each interval it produces exactly the sample frames that
the interval holds (sample k of a stream taken at t_start + k / rate).
"""

from __future__ import annotations

import struct
import threading
from dataclasses import dataclass, field

import numpy as np

from bench.core.clock import Clock
from bench.physics.gyro import gyro_mean_mv, gyro_noise_mv
from bench.physics.model import (
    AdcSpec,
    GyroContext,
    GyroParams,
    TableDynamics,
    TempSensorSpec,
    ThermalPlant,
    scale_factor,
)
from bench.physics.plant import PlantChannel, table_angle_deg
from drivers.daq import protocol as P
from drivers.ptyport import PtyEndpoint, serial_number


def ident_for(channels: int) -> str:
    """The simulated box's identity: protocol v2 for any channel count (drivers/daq/PROTOCOL.md)."""
    return f"SIMDAQ-{channels}CH,protocol=2,adc=14bit,channels={channels}"


@dataclass
class DutChannel:
    params: GyroParams
    powered: bool = False
    power_on_t: float = -1e9
    stuck_temp_counts: int | None = None  # fault: temperature sensor stuck
    plant: PlantChannel | None = None  # the high-fidelity plant (gyro.plant), when configured
    rng: np.random.Generator | None = None  # this DUT's own noise (None: the box's shared stream, channels 1–2)


@dataclass
class DutModel:
    """The DUTs on the table inside the chamber (one per DAQ channel), as the DAQ sees them."""

    thermal: ThermalPlant
    table: TableDynamics
    channels: list[DutChannel]
    rng: np.random.Generator
    table_rate_noise_dps: float = 0.002
    temp_noise_c: float = 0.03
    adc: AdcSpec = field(default_factory=AdcSpec)
    sensor: TempSensorSpec = field(default_factory=TempSensorSpec)

    def power(self, t: float, channels) -> None:
        """Power exactly these channels (1-based) at bench time ``t``."""
        on = set(channels)
        self.set_power(t, *[i + 1 in on for i in range(len(self.channels))])

    def set_power(self, t: float, *on: bool) -> None:
        """Power channel 1, 2, … by flag; channels without a flag are switched off."""
        flags = list(on) + [False] * (len(self.channels) - len(on))
        for ch, on in zip(self.channels, flags, strict=False):
            if on and not ch.powered:
                ch.power_on_t = t
            if ch.plant is not None and on != ch.powered:
                ch.plant.network.set_power(t, on)
            ch.powered = on
        self.thermal.powered = any(c.powered for c in self.channels)

    def sample(self, times: np.ndarray, sample_period_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Raw counts (n, 2·channels) and power and clip masks (n,) for samples at ``times`` (sorted,
        already reached), taken every ``sample_period_s`` by the stream. An unpowered channel reads 0."""
        n = len(times)
        self.thermal.advance_to(float(times[-1]))
        omega = self.table.rate_at(times) + self.rng.normal(0.0, self.table_rate_noise_dps, n)
        die = self.thermal.die_at(times)
        dtdt = self.thermal.die_rate_at(times)
        raw = np.zeros((n, 2 * len(self.channels)), dtype=np.uint16)
        power = np.zeros(n, dtype=np.uint16)
        clip_mask = np.zeros(n, dtype=np.uint16)
        branch = np.full(n, self.heating_branch, dtype=float)
        for i, ch in enumerate(self.channels):
            rng = self.rng if ch.rng is None else ch.rng
            if not ch.powered and ch.rng is not None:
                continue
            # channels 1 and 2 draw from the box's stream in the two-channel box's order (the temperature
            # noise even while unpowered), so runs of one or two DUTs reproduce those of earlier versions
            if ch.plant is None:
                temp_out = die + rng.normal(0.0, self.temp_noise_c, n)
            else:
                temps = ch.plant.temperatures(times)
                temp_out = temps.die_c + rng.normal(0.0, self.temp_noise_c, n)
            if not ch.powered:
                continue
            if ch.plant is None:
                ctx = GyroContext(
                    t_s=times,
                    omega_dps=omega,
                    temp_c=die,
                    since_power_s=times - ch.power_on_t,
                    dtemp_dt_c_per_s=dtdt,
                    heating_branch=branch,
                )
                mv = gyro_mean_mv(ch.params, ctx) + gyro_noise_mv(ch.params, rng, n, sample_period_s)
            else:
                mv = self._plant_mv(ch, times, omega, temps, dtdt, branch, sample_period_s, rng)
            counts = self.adc.to_counts(mv)
            raw[:, 2 * i] = counts
            temp_counts = self.adc.to_counts(self.sensor.to_mv(temp_out))
            if ch.stuck_temp_counts is not None:
                temp_counts[:] = ch.stuck_temp_counts
            raw[:, 2 * i + 1] = temp_counts
            power |= np.uint16(1 << i)
            clip = (counts == 0) | (counts >= (1 << self.adc.bits) - 1)
            clip_mask[clip] |= np.uint16(1 << i)
        return raw, power, clip_mask

    heating_branch: float = 1.0

    def _plant_mv(
        self,
        ch: DutChannel,
        times: np.ndarray,
        omega: np.ndarray,
        temps,
        dtdt: np.ndarray,
        branch: np.ndarray,
        sample_period_s: float,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """Output of a plant-modelled DUT: the paper's model at the sense element's temperature, the
        plant's parts, white noise, then the output stage (the ADC quantises and clips after)."""
        since = times - ch.power_on_t
        dtdt = ch.plant.die_rate(
            times
        )  # the plant's die, whose temperature is recorded (not the simple thermal model's)
        ctx = GyroContext(
            t_s=times,
            omega_dps=omega,
            temp_c=temps.die_c,
            since_power_s=since,
            sense_temp_c=temps.sense_c,
            dtemp_dt_c_per_s=dtdt,
            heating_branch=branch,
        )
        k_omega = scale_factor(ch.params.d, omega, temps.sense_c) * omega
        angle = table_angle_deg(self.table, times) if "table_wobble" in ch.plant.parts else None
        mv = gyro_mean_mv(ch.params, ctx) + ch.plant.extra_mv(times, temps, omega, k_omega, since, angle)
        mv = mv + gyro_noise_mv(ch.params, rng, len(times), sample_period_s)
        return ch.plant.output_stage(mv, ch.params.v0_mv)


def dut_model_from_config(
    config, thermal: ThermalPlant, table: TableDynamics, rng: np.random.Generator, channels: int | None = None
) -> DutModel:
    """The DUTs a sim config describes, one per DAQ channel (``daq.channels``): channel 1 is the
    configured gyro, the others are drawn around it from the seed (``lot``; channel 2 also scaled by
    the legacy ``gyro2_scale``). Channels 3–16 each have their own noise stream (a child of ``rng``'s
    seed; nothing is drawn from ``rng``), so such a DUT's recording does not depend on which others
    are powered; channels 1 and 2 keep the two-channel box's shared stream, so that one- and two-DUT
    runs reproduce those recorded before the fixture.

    ``channels``: how many (default the config's ``daq.channels``, else 16). One constructor for the
    simulated bench and the in-process synthesis, so both see the same DUTs.
    """
    count = channels or config.daq_channels or P.MAX_CHANNELS
    channels = []
    for c in range(1, count + 1):
        params = config.lot.draw(config.gyro, c, config.seed)
        if c == 2:
            params.d = params.d * config.gyro2_scale
        channels.append(DutChannel(params, rng=None if c <= 2 else np.random.default_rng(_child_seed(rng, 0xD07, c))))
    model = DutModel(thermal, table, channels, rng, config.table.rate_noise_dps, config.temp_noise_c)
    plant_cfg = getattr(config, "plant", None)
    if plant_cfg is not None and plant_cfg.enabled:
        for c, ch in enumerate(model.channels, start=1):
            seed = rng.integers(2**63) if c <= 2 else _child_seed(rng, 0x9A7, c)
            ch.plant = PlantChannel(plant_cfg, thermal.air_c, thermal.t, thermal.p.grid_s, np.random.default_rng(seed))
            thermal.listeners.append(ch.plant.network.step)
    return model


def _child_seed(rng: np.random.Generator, purpose: int, channel: int) -> np.random.SeedSequence:
    """A seed for one channel's stream, derived from ``rng``'s seed without drawing from ``rng``."""
    ss = rng.bit_generator.seed_seq
    return np.random.SeedSequence(entropy=ss.entropy, spawn_key=tuple(ss.spawn_key) + (purpose, channel))


class DaqDouble:
    """The DAQ box's interface: protocol v1 over a pty, streaming from a DutModel on a clock."""

    def __init__(self, model: DutModel, clock: Clock, faults=None, world_lock: threading.RLock | None = None):
        self.model = model
        self.clock = clock
        self.faults = faults
        self.rate_hz = 10
        self.streaming = False
        self._t_start = 0.0
        self._next_k = 0
        self.frames_sent = 0
        self.watchdog_s = 0
        self._last_cmd_t = 0.0
        self.watchdog_tripped = False
        self._lock = threading.RLock()  # the stream and commands, in order
        # the physical world the model reads (chamber air, table), shared with the other doubles; taken
        # after ``_lock``, never before it
        self._world = world_lock if world_lock is not None else threading.RLock()
        self._inbuf = bytearray()
        self.ident = f"{ident_for(len(model.channels))},sn={serial_number()}"
        self.endpoint = PtyEndpoint("daq", self._on_bytes)
        self.path = self.endpoint.path
        clock.subscribe(self._on_time)

    # -- commands ------------------------------------------------------------------------------
    def _on_bytes(self, data: bytes) -> None:
        with self._lock:
            self._inbuf += data
            while True:
                start = self._inbuf.find(P.SYNC)
                if start < 0:
                    self._inbuf.clear()
                    return
                del self._inbuf[:start]
                if len(self._inbuf) < P.COMMAND_FRAME_LEN:
                    return
                frame = bytes(self._inbuf[: P.COMMAND_FRAME_LEN])
                del self._inbuf[: P.COMMAND_FRAME_LEN]
                try:
                    cmd, arg = P.decode_command(frame)
                except ValueError:
                    cmd = frame[3] if len(frame) > 3 else 0
                    self.endpoint.write(P.encode_reply(cmd, P.ST_BAD_CRC))
                    continue
                self.endpoint.write(self._handle(cmd, arg))

    def _handle(self, cmd: int, arg: int) -> bytes:
        t = self.clock.now()
        self._last_cmd_t = t
        self.watchdog_tripped = False  # any command re-arms the watchdog
        if self.faults is not None:
            kind = self.faults.take("daq", t)
            if kind == "daq_no_reply":
                return b""
            if kind == "daq_bad_crc":
                reply = bytearray(P.encode_reply(cmd, P.ST_OK, self._payload(cmd)))
                reply[-1] ^= 0xFF
                return bytes(reply)
        if cmd == P.CMD_IDENT:
            return P.encode_reply(cmd, P.ST_OK, self.ident.encode())
        if cmd == P.CMD_START:
            self.streaming = True
            self._t_start = t
            self._next_k = 0
            return P.encode_reply(cmd, P.ST_OK)
        if cmd == P.CMD_STOP:
            self.streaming = False
            return P.encode_reply(cmd, P.ST_OK)
        if cmd == P.CMD_SET_RATE:
            if not 1 <= arg <= 1000 or self.streaming:
                return P.encode_reply(cmd, P.ST_BAD_ARG if not self.streaming else P.ST_BUSY)
            self.rate_hz = arg
            return P.encode_reply(cmd, P.ST_OK)
        if cmd == P.CMD_POWER:
            if arg >> len(self.model.channels):
                return P.encode_reply(cmd, P.ST_BAD_ARG)
            with self._world:
                self.model.set_power(t, *[bool(arg & (1 << i)) for i in range(len(self.model.channels))])
            self.watchdog_tripped = False
            return P.encode_reply(cmd, P.ST_OK)
        if cmd == P.CMD_STATUS:
            return P.encode_reply(cmd, P.ST_OK, self._payload(cmd))
        if cmd == P.CMD_WATCHDOG:
            self.watchdog_s = arg
            return P.encode_reply(cmd, P.ST_OK)
        return P.encode_reply(cmd, P.ST_UNKNOWN_CMD)

    def _payload(self, cmd: int) -> bytes:
        if cmd == P.CMD_STATUS:
            power = P.channel_mask(i + 1 for i, c in enumerate(self.model.channels) if c.powered)
            return struct.pack(
                "<HHBIB",
                self.rate_hz,
                power,
                int(self.streaming),
                self.frames_sent & 0xFFFFFFFF,
                len(self.model.channels),
            )
        if cmd == P.CMD_IDENT:
            return self.ident.encode()
        return b""

    # -- time ----------------------------------------------------------------------------------
    BLOCK = 20000  # samples generated at once, to bound memory on long gaps

    def _on_time(self, t0: float, t1: float) -> None:
        """Send every sample frame whose time the interval (t0, t1] has reached.

        Frame k of a stream is taken at t_start + k / rate, on the bench clock, however the clock
        splits time into intervals. A frame counts as sent only once it has been generated, so a
        failure while generating loses nothing: the next interval sends it.
        """
        with self._lock:
            if self.watchdog_s and not self.watchdog_tripped and t1 - self._last_cmd_t > self.watchdog_s:
                with self._world:
                    self.model.set_power(t1)
                self.streaming = False
                self.watchdog_tripped = True
            while self.streaming:
                period = 1.0 / self.rate_hz
                k_end = int(np.floor((t1 - self._t_start) / period + 1e-9))
                if k_end < self._next_k:
                    return
                ks = np.arange(self._next_k, min(k_end, self._next_k + self.BLOCK - 1) + 1)
                self.endpoint.write(self._frames(ks, self._t_start + ks * period, period))
                self._next_k = int(ks[-1]) + 1

    def _frames(self, ks: np.ndarray, times: np.ndarray, period: float) -> bytes:
        """The encoded frames of samples ``ks`` taken at ``times`` (faults applied)."""
        with self._world:
            raw, power, clip = self.model.sample(times, period)
        keep = np.ones(len(ks), dtype=bool)
        if self.faults is not None:
            keep = self.faults.frame_mask("daq", times, keep)
        data = P.encode_samples_n(ks[keep].astype(np.uint32), raw[keep], power[keep], clip[keep])
        if self.faults is not None:
            data = self.faults.corrupt_stream("daq", times, data)
        self.frames_sent += int(keep.sum())
        return data

    def close(self) -> None:
        self.endpoint.close()
