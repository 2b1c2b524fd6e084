"""A pseudo-terminal endpoint for a simulated serial instrument.

The double owns the master side; the driver opens the slave path with pyserial exactly as it
would open ``/dev/ttyUSB0``.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import select
import termios
import threading
import tty
from collections.abc import Callable

_DOUBLES = itertools.count(1)


def serial_number() -> str:
    """A serial number unique to this double (process and instance), as a real instrument has one:
    a driver that reopens a port, or a guardian, can tell this double from another one like it."""
    return f"{os.getpid()}-{next(_DOUBLES)}"


class PtyEndpoint:
    """Owns a pty pair; calls ``on_bytes(data)`` from a reader thread for every chunk received."""

    def __init__(self, name: str, on_bytes: Callable[[bytes], None]):
        self.name = name
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave, termios.TCSANOW)
        attrs = termios.tcgetattr(self._slave)
        attrs[3] &= ~termios.ECHO
        termios.tcsetattr(self._slave, termios.TCSANOW, attrs)
        self.path = os.ttyname(self._slave)
        self._on_bytes = on_bytes
        self._stop = threading.Event()
        self._write_lock = threading.Lock()
        self.silent = False  # fault: the instrument neither reads nor answers
        self._thread = threading.Thread(target=self._run, name=f"pty-{name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.master], [], [], 0.05)
            except (OSError, ValueError):
                return
            if not ready:
                continue
            try:
                data = os.read(self.master, 65536)
            except OSError:
                if self._stop.is_set():
                    return
                continue
            if data and not self.silent:
                self._on_bytes(data)

    def write(self, data: bytes) -> None:
        """Write all of ``data`` to the driver side (blocks while the driver's buffer is full)."""
        if self.silent or not data:
            return
        view = memoryview(data)
        stalled = 0
        with self._write_lock:
            while view:
                if self._stop.is_set():
                    return
                _, ready, _ = select.select([], [self.master], [], 0.1)
                if not ready:
                    stalled += 1
                    if stalled > 20:  # nobody has read for 2 s: drop, as a real UART would overflow
                        return
                    continue
                stalled = 0
                try:
                    n = os.write(self.master, view[:65536])
                except BlockingIOError:
                    continue
                except OSError:
                    return
                view = view[n:]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


class PtyBridge:
    """Two linked pseudo-terminals (like ``socat pty pty``): for a double that opens a port itself."""

    def __init__(self, name: str):
        self.name = name
        self._pairs = []
        for _ in range(2):
            master, slave = os.openpty()
            tty.setraw(slave, termios.TCSANOW)
            self._pairs.append((master, slave))
        self.server_path = os.ttyname(self._pairs[0][1])
        self.client_path = os.ttyname(self._pairs[1][1])
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"ptybridge-{name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        a, b = self._pairs[0][0], self._pairs[1][0]
        peer = {a: b, b: a}
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([a, b], [], [], 0.05)
            except (OSError, ValueError):
                return
            for fd in ready:
                try:
                    data = os.read(fd, 65536)
                    if data:
                        os.write(peer[fd], data)
                except OSError:
                    continue

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        for pair in self._pairs:
            for fd in pair:
                with contextlib.suppress(OSError):
                    os.close(fd)
