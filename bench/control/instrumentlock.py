"""One controller per bench on this host: a host-local lock per instrument address.

Serial ports are opened exclusively, but a chamber on Modbus TCP or a SCPI scanner/supply on the
network accepts any number of clients. So every controller takes, before it identifies anything,
an ``flock`` on one file per name of each instrument (``lock_keys``: every address of this host is
one host, ``localhost``; a host name is each of its addresses; a serial device is its real path) in
a shared lock directory, and writes its record (PID, host, command,
run) into it for the refusal message. A second controller on this host is refused (exit 2) before
it sends anything. The guardian inherits the descriptors (``pass_fds``) exactly like the run lock
(bench/data/runlock.py), so the bench stays held until it has verified the safe state; in the guardian,
``acquire`` finds the inherited lock and reuses it.

Only this host is covered: a controller on another host can still reach a networked instrument
(docs/faults.md, "One controller per bench").
"""

from __future__ import annotations

import contextlib
import hashlib
import ipaddress
import json
import os
import re
import socket
import stat
import sys
import time
from dataclasses import asdict
from pathlib import Path

from bench.config.instrumentchoice import DaqKind, instrument_choice
from bench.core.errors import BenchError, InstrumentError
from bench.data.runlock import GUARDIAN_WAIT_S, LockRecord, flock_unless_held, process_start_ticks

LOCK_DIRS = (Path("/run/lock/gyrobench"), Path("/tmp/gyrobench-locks"))
_INHERITED: dict[str, int] = {}  # lock file path -> fd the guardian inherited from its controller


class BenchInUse(InstrumentError):
    """Another controller on this host holds one of the bench's instruments: exit 2, nothing sent."""


def _is_local(ip: str) -> bool:
    """Whether ``ip`` is an address of this host: loopback, unspecified (0.0.0.0, ::), or one a socket binds to."""
    try:
        addr = ipaddress.ip_address(ip)
    except ValueError:
        return False
    if isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped is not None:
        addr = addr.ipv4_mapped
    if addr.is_loopback or addr.is_unspecified:
        return True
    family = socket.AF_INET if addr.version == 4 else socket.AF_INET6
    try:
        with socket.socket(family, socket.SOCK_DGRAM) as s:
            s.bind((str(addr), 0))  # only an address of one of this host's interfaces binds
        return True
    except OSError:
        return False


def host_keys(host: str) -> list[str]:
    """The names of one host for a lock: ``localhost`` for every address of this host, else each address
    the name resolves to (a name that does not resolve: itself, lower-cased)."""
    host = host.strip().strip("[]").lower()
    try:
        ips = {info[4][0].split("%")[0] for info in socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)}
    except (OSError, UnicodeError):
        ips = {host}
    return sorted({"localhost" if _is_local(ip) else ip for ip in ips})


def lock_keys(address: str) -> list[str]:
    """Every name under which a controller locks the instrument at ``address`` (one or more).

    A Modbus TCP endpoint (``tcp:HOST:PORT``), a pyserial ``socket://`` or ``rfc2217://`` URL and a
    VISA ``TCPIP…::SOCKET`` resource are ``tcp:H:PORT`` for each H of ``host_keys``; a VISA LAN
    instrument (``TCPIP…::HOST::DEVICE::INSTR``) is ``lan:H:DEVICE``; a serial device (a path, or a VISA
    ``ASRL/dev/…::INSTR``) is its real path, so that ``/dev/serial/by-id/…`` is its ``/dev/ttyUSB0``;
    any other resource as written (upper-cased, as VISA compares them).
    """
    text = address.strip()
    m = (
        re.fullmatch(r"(?i)TCPIP\d*::([^:]+|\[[^\]]+\])::(\d+)::SOCKET", text)
        or re.fullmatch(r"tcp:(.+):(\d+)", text)
        or re.fullmatch(r"(?i)(?:socket|rfc2217)://([^/]+|\[[^\]]+\]):(\d+)/?", text)
    )
    if m:
        return [f"tcp:{h}:{int(m.group(2))}" for h in host_keys(m.group(1))]
    m = re.fullmatch(r"(?i)TCPIP\d*::([^:]+|\[[^\]]+\])(?:::([^:]+))?::INSTR", text)
    if m:
        return [f"lan:{h}:{(m.group(2) or 'inst0').lower()}" for h in host_keys(m.group(1))]
    m = re.fullmatch(r"(?i)ASRL(/.+)::INSTR", text)
    if m:
        return [os.path.realpath(m.group(1))]
    if text.startswith(("/", ".")):
        return [os.path.realpath(text)]
    return [text.upper()]


def normalise(address: str) -> str:
    """The first of ``lock_keys(address)``: how a refusal names the instrument."""
    return lock_keys(address)[0]


def addresses(bench: dict) -> list[tuple[str, str]]:
    """(instrument, lock key) of every instrument a controller of this bench talks to, each name of it."""
    c = bench["chamber"]
    configured = [
        ("chamber", f"tcp:{c['host']}:{c['port']}" if c["transport"] == "tcp" else str(c["port"])),
        ("rate_table", str(bench["rate_table"]["port"])),
    ]
    choice = instrument_choice(bench)
    if choice.scanner is not None:
        configured.append(("daq", choice.scanner.resource))
    elif choice.daq is DaqKind.BOX or bench["daq"].get("port"):
        configured.append(("daq", str(bench["daq"]["port"])))
    if choice.supply is not None:
        configured.append(("dut_power", choice.supply.resource))
    return list(dict.fromkeys((name, key) for name, address in configured for key in lock_keys(address)))


def lock_dir() -> Path:
    """The shared lock directory (sticky, world-writable, like /tmp): the first one usable."""
    for d in LOCK_DIRS:
        try:
            d.mkdir(mode=0o1777, exist_ok=True)
            st = os.lstat(d)
            if not stat.S_ISDIR(st.st_mode):
                continue
            if st.st_uid == os.getuid() and stat.S_IMODE(st.st_mode) != 0o1777:
                os.chmod(d, 0o1777)
            if os.access(d, os.W_OK | os.X_OK):
                return d
        except OSError:
            continue
    raise BenchError(f"no usable instrument lock directory ({', '.join(map(str, LOCK_DIRS))})")


def lock_path(address: str) -> Path:
    return lock_dir() / f"{hashlib.sha256(address.encode()).hexdigest()[:24]}.lock"


def _read(fd: int) -> dict:
    try:
        return json.loads(os.pread(fd, 65536, 0).decode() or "{}")
    except (OSError, ValueError):
        return {}


def _holder(data: dict) -> LockRecord | None:
    try:
        return LockRecord(**data["holder"])
    except (KeyError, TypeError):
        return None


class InstrumentLocks:
    """The locks of one controller's instruments; ``fds`` go to its guardian."""

    def __init__(self, run: str | None):
        self.run = run
        self.fds: dict[str, int] = {}  # lock path -> fd
        self.record = LockRecord(
            os.getpid(),
            socket.gethostname(),
            time.time(),
            " ".join(sys.argv[1:2]) or "?",
            process_start_ticks(os.getpid()),
        )

    def acquire(self, name: str, address: str, guardian_wait_s: float = GUARDIAN_WAIT_S) -> None:
        """Take the lock of one address, or raise BenchInUse naming address and holder."""
        path = os.path.realpath(lock_path(address))
        if path in self.fds:  # two keys naming one address: refused later, when the port is opened
            return
        if path in _INHERITED:  # the guardian: held since its controller took it
            self.fds[path] = _INHERITED[path]
            return
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o666)
        deadline = time.monotonic() + guardian_wait_s
        try:
            with contextlib.suppress(OSError):
                os.fchmod(fd, 0o666)  # another user's controller must be able to lock it too
            held = flock_unless_held(fd, lambda: _holder(_read(fd)), deadline)
            if held is not None:
                rec = held[0]
                data = _read(fd)
                who = rec.describe() if rec else "a process that left no record yet"
                run = f", run {data['run']}" if data.get("run") else ""
                raise BenchInUse(
                    name,
                    f"{address} is in use by {who}{run}; one controller per bench "
                    "on this host: nothing was sent (wait for that run to end)",
                )
        except BaseException:
            os.close(fd)
            raise
        self.fds[path] = fd
        self._write(fd, address)

    def _write(self, fd: int, address: str) -> None:
        data = json.dumps({"address": address, "run": self.run, "holder": asdict(self.record)}).encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, data, 0)

    def hand_to_guardian(self, pid: int) -> None:
        """Record the guardian that inherited ``fds`` (a later controller waits for it, bounded)."""
        self.record.guardian_pid = pid
        self.record.guardian_start_ticks = process_start_ticks(pid)
        for fd in self.fds.values():
            self._write(fd, _read(fd).get("address", "?"))

    def release(self) -> None:
        """Let go (the lock stays held while a guardian still has the inherited descriptor)."""
        for path, fd in self.fds.items():
            if _INHERITED.get(path) == fd:
                del _INHERITED[path]
            with contextlib.suppress(OSError):
                os.close(fd)
        self.fds.clear()

    def __enter__(self) -> InstrumentLocks:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def lock_bench(bench: dict, run: str | None = None) -> InstrumentLocks:
    """Take every instrument lock of this bench config, or raise BenchInUse (holding none)."""
    locks = InstrumentLocks(run)
    try:
        for name, address in addresses(bench):
            locks.acquire(name, address)
    except BaseException:
        locks.release()
        raise
    return locks


def adopt(fds: list[int]) -> None:
    """The guardian's side: register the instrument locks inherited from its controller."""
    for fd in fds:
        with contextlib.suppress(OSError):
            _INHERITED[os.path.realpath(os.readlink(f"/proc/self/fd/{fd}"))] = fd
