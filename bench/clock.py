"""Clocks: wall time on hardware, virtual time in dry runs.

The engine owns time. Simulated doubles subscribe to the clock and are told about every interval
that passes, so that each double produces exactly what that interval holds, whichever clock it is.
"""

from __future__ import annotations

import threading
import time
from typing import Callable, Protocol

Subscriber = Callable[[float, float], None]


class Clock(Protocol):
    """What the engine and drivers need from a clock (seconds since the clock started)."""

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...

    def subscribe(self, callback: Subscriber) -> None: ...

    @property
    def is_virtual(self) -> bool: ...


class VirtualClock:
    """Time that moves only when the engine says so; subscribers see every interval in order."""

    is_virtual = True

    def __init__(self, start: float = 0.0):
        self._t = float(start)
        self._subscribers: list[Subscriber] = []
        self._lock = threading.RLock()

    def now(self) -> float:
        return self._t

    def subscribe(self, callback: Subscriber) -> None:
        with self._lock:
            self._subscribers.append(callback)

    def unsubscribe(self, callback: Subscriber) -> None:
        with self._lock:
            if callback in self._subscribers:
                self._subscribers.remove(callback)

    def advance(self, seconds: float) -> None:
        """Move time forward and let every subscriber process the interval (t0, t1]."""
        if seconds < 0:
            raise ValueError("virtual time cannot go backwards")
        with self._lock:
            t0 = self._t
            t1 = t0 + seconds
            self._t = t1
            for callback in list(self._subscribers):
                callback(t0, t1)

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self.advance(seconds)


class WallClock:
    """Real time, optionally scaled (``speed`` > 1 runs simulated physics faster than real time).

    Subscribers are called from a ticker thread every ``tick`` seconds of wall time.
    """

    is_virtual = False

    def __init__(self, speed: float = 1.0, tick: float = 0.02, start: float = 0.0):
        if speed <= 0:
            raise ValueError("speed must be positive")
        self.speed = speed
        self.start = float(start)
        self.tick = tick
        self._t0 = time.monotonic()
        self._subscribers: list[Subscriber] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last = 0.0

    def now(self) -> float:
        return self.start + (time.monotonic() - self._t0) * self.speed

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds / self.speed)

    def subscribe(self, callback: Subscriber) -> None:
        with self._lock:
            self._subscribers.append(callback)
            if self._thread is None:
                self._last = self.now()
                self._thread = threading.Thread(target=self._run, name="wallclock-ticker", daemon=True)
                self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.tick):
            t1 = self.now()
            with self._lock:
                subscribers = list(self._subscribers)
            for callback in subscribers:
                try:
                    callback(self._last, t1)
                except Exception as exc:  # one failing instrument must not stop time for the others
                    import sys
                    import traceback

                    print(f"clock subscriber {callback!r} failed: {exc}", file=sys.stderr)
                    traceback.print_exc()
            self._last = t1

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
