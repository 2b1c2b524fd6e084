"""What the serial drivers (rate table, DAQ) share about their ports: how a port fails, and when
it may be reopened after failing."""

from __future__ import annotations

import os
import termios

import serial

# an unplugged USB adapter or a vanished pty: EIO from read/write, termios.error from tcflush
PORT_ERRORS = (serial.SerialException, OSError, termios.error)


def may_reopen(port: str) -> bool:
    """Whether a port that failed may be opened again by its path.

    A device node (``/dev/ttyUSB0``, ``/dev/serial/by-id/…``) comes back as the same adapter. A
    pseudo-terminal does not: once its master has gone, the kernel hands the number to the next
    program that asks, often someone's terminal, so a lost pty is never reopened (``bench resume
    RUN --bench NEW.yaml`` continues on the simulator's new ports).
    """
    if "://" in port:
        return port.startswith(("socket://", "rfc2217://"))
    return not os.path.realpath(port).startswith("/dev/pts/")
