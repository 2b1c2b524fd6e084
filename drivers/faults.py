"""Fault injection for the simulated doubles: named setups, scheduled events, seeded random faults.

A fault plan is consulted by the doubles at the points where a real instrument would misbehave
(a request arriving, a frame being sent). See docs/faults.md for the names.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# kind -> instrument it belongs to
FAULT_KINDS = {
    "modbus_timeout": "chamber",
    "modbus_exception": "chamber",
    "drop_connection": "chamber",
    "serial_garbage": "ratetable",
    "serial_no_reply": "ratetable",
    "table_trip": "ratetable",
    "daq_bad_crc": "daq",
    "daq_no_reply": "daq",
    "lost_frames": "daq",
    "stream_garbage": "daq",
    "silent_daq": "daq",
    "silent_table": "ratetable",
    "unplugged_chamber": "chamber",
    "cooling_failure": "chamber",
    "stuck_temp_sensor": "daq",
    "psu_no_reply": "psu",
    "psu_garbage": "psu",
}

# named setups: lists of (kind, at_s, duration_s, count)
NAMED_SETUPS: dict[str, list[tuple[str, float, float | None, int]]] = {
    "flaky-modbus": [("modbus_exception", 600.0, None, 3), ("drop_connection", 1800.0, None, 1)],
    "noisy-serial": [
        ("serial_garbage", 900.0, None, 3),
        ("daq_bad_crc", 1200.0, None, 2),
        ("stream_garbage", 1500.0, None, 2),
    ],
    "lossy-daq": [("lost_frames", 7300.0, None, 40)],
    "cooling-failure": [("cooling_failure", 60.0, None, 1)],
    "table-trip": [("table_trip", 7300.0, None, 1)],
    "stuck-sensor": [("stuck_temp_sensor", 7300.0, None, 1)],
    "silent-daq": [("silent_daq", 7300.0, 1e9, 1)],
    "unplugged-chamber": [("unplugged_chamber", 7300.0, 1e9, 1)],
}

REQUEST_FAULT_WINDOW_S = 120.0  # a request fault hits requests within this long after its time, or none

REQUEST_KINDS = {
    "modbus_timeout",
    "modbus_exception",
    "drop_connection",
    "serial_garbage",
    "serial_no_reply",
    "table_trip",
    "daq_bad_crc",
    "daq_no_reply",
    "psu_no_reply",
    "psu_garbage",
}


@dataclass
class FaultEvent:
    kind: str
    at_s: float
    duration_s: float | None = None
    count: int = 1
    fired: int = 0
    random: bool = False  # a random glitch: it hits requests near its time or none


@dataclass
class FaultPlan:
    events: list[FaultEvent] = field(default_factory=list)
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    injected: dict[str, int] = field(default_factory=dict)
    bench: object = None

    @classmethod
    def from_config(cls, cfg: dict | None, seed: int, t_start: float = 0.0) -> FaultPlan:
        """The plan a sim config describes; on a resumed run, events before ``t_start`` already happened."""
        cfg = cfg or {}
        events: list[FaultEvent] = []
        for name in cfg.get("setups") or []:
            if name not in NAMED_SETUPS:
                raise ValueError(f"unknown fault setup {name!r}; known: {', '.join(NAMED_SETUPS)}")
            events += [FaultEvent(k, a, d, c) for (k, a, d, c) in NAMED_SETUPS[name]]
        for e in cfg.get("events") or []:
            if e["kind"] not in FAULT_KINDS:
                raise ValueError(f"unknown fault kind {e['kind']!r}; known: {', '.join(FAULT_KINDS)}")
            events.append(FaultEvent(e["kind"], float(e["at"]), e.get("duration"), int(e.get("count") or 1)))
        fseed = cfg.get("seed")
        rng = np.random.default_rng(seed + 7919 if fseed is None else fseed)
        rate = float(cfg.get("random_rate_per_h") or 0.0)
        if rate > 0:
            horizon_h = float(cfg.get("horizon_h") or 48.0)
            n = int(rng.poisson(rate * horizon_h))
            transient = [
                "modbus_exception",
                "drop_connection",
                "serial_garbage",
                "serial_no_reply",
                "daq_bad_crc",
                "daq_no_reply",
                "lost_frames",
                "stream_garbage",
            ]
            for _ in range(n):
                events.append(
                    FaultEvent(
                        str(rng.choice(transient)),
                        float(rng.uniform(0, horizon_h * 3600)),
                        None,
                        int(rng.integers(1, 4)),
                        random=True,
                    )
                )
        events = [e for e in events if e.at_s >= t_start or (e.duration_s and e.at_s + e.duration_s > t_start)]
        events.sort(key=lambda e: e.at_s)
        return cls(events, rng)

    def attach(self, bench) -> None:
        self.bench = bench
        bench.clock.subscribe(self._on_time)

    def _count(self, kind: str, n: int = 1) -> None:
        self.injected[kind] = self.injected.get(kind, 0) + n

    def _due(self, instrument: str, t: float, kinds: set[str]) -> FaultEvent | None:
        for e in self.events:
            if e.at_s > t:
                break
            if e.fired < e.count and e.kind in kinds and FAULT_KINDS[e.kind] == instrument:
                if e.random and t > e.at_s + REQUEST_FAULT_WINDOW_S:
                    e.fired = e.count  # nobody asked while it lasted: a glitch does not wait to be seen
                    continue
                return e
        return None

    def take(self, instrument: str, t: float) -> str | None:
        """Called when a request reaches ``instrument``: the fault to apply to it, if any."""
        e = self._due(instrument, t, REQUEST_KINDS)
        if e is None:
            return None
        e.fired += 1
        self._count(e.kind)
        return e.kind

    def unplugged(self, instrument: str, t: float) -> bool:
        """Whether ``instrument`` is cut off at time t (an event with a duration: from at to at + duration)."""
        for e in self.events:
            if e.at_s > t:
                break
            if e.kind == f"unplugged_{instrument}" and t < e.at_s + (e.duration_s or 1e12):
                if not e.fired:
                    e.fired = 1
                    self._count(e.kind)
                return True
        return False

    def frame_mask(self, instrument: str, times: np.ndarray, keep: np.ndarray) -> np.ndarray:
        for e in self.events:
            if e.kind == "lost_frames" and e.fired < e.count and times[0] <= e.at_s + 1e9 and e.at_s <= times[-1]:
                idx = np.flatnonzero(times >= e.at_s)
                take = idx[: e.count - e.fired]
                keep[take] = False
                e.fired += len(take)
                self._count("lost_frames", len(take))
            if e.kind == "silent_daq" and e.at_s <= times[-1]:
                end = e.at_s + (e.duration_s or 1e12)
                silent = (times >= e.at_s) & (times < end)
                if silent.any():
                    if e.fired == 0:
                        self._count("silent_daq")
                    e.fired = 1
                    keep &= ~silent
        return keep

    def corrupt_stream(self, instrument: str, times: np.ndarray, data: bytes) -> bytes:
        for e in self.events:
            if e.kind == "stream_garbage" and e.fired < e.count and e.at_s <= times[-1] and len(data) > 40:
                out = bytearray(data)
                pos = int(self.rng.integers(0, len(out) - 20))
                out[pos:pos] = b"\x00\xff\xa5\x13garbage"
                out[pos + 30] ^= 0x5A
                data = bytes(out)
                e.fired += 1
                self._count("stream_garbage")
        return data

    def _on_time(self, t0: float, t1: float) -> None:
        b = self.bench
        for e in self.events:
            if e.at_s > t1:
                break
            if e.fired:
                continue
            if e.kind == "cooling_failure":
                b.plant.cooling_ok = False
            elif e.kind == "stuck_temp_sensor":
                for ch in b.dut_model.channels:
                    ch.stuck_temp_counts = 2500
            elif e.kind == "silent_table":
                b.table.endpoint.silent = True
            else:
                continue
            e.fired = 1
            self._count(e.kind)
