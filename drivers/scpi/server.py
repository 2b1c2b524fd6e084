"""A SCPI instrument double served over TCP (raw socket, port 5025 style) on 127.0.0.1.

``ScpiInstrument`` keeps what every IEEE 488.2 / SCPI instrument has: the error queue
(``SYST:ERR?``: oldest first, ``+0,"No error"`` when empty, ``-350 Queue overflow`` when full),
``*IDN?``, ``*RST``, ``*CLS``, ``*OPC?``, ``*OPC``, ``*ESR?``, ``*STB?``. A subclass adds its
command tree as (header pattern, handler) pairs. Each line received is one program message; its
commands are separated by ``;``; the answers of its queries go back on one line, joined by ``;``.
A header that matches no pattern is ``-113 Undefined header``; a query of a set-only command or a
set of a query-only one is also -113, as on the Keysight instruments.

The server is bounded: a listening socket on 127.0.0.1, a few connection threads (daemon), every
connection closed by ``close()``. pyvisa with the pyvisa-py backend talks to it as
``TCPIP::127.0.0.1::PORT::SOCKET``.
"""

from __future__ import annotations

import socket
import socketserver
import threading
from collections import deque
from typing import Callable

from drivers.scpi.scpi import NO_ERROR, Message, ScpiError, header_regex, parse_command, split_commands

Handler = Callable[[Message], "str | None"]
MAX_LINE = 1 << 20  # a program message longer than this is refused (-102), not buffered without end
MAX_CONNECTIONS = 4


class ScpiInstrument:
    """Error queue, common commands and header dispatch; subclasses register their commands."""

    identity = "gyrobench,SIM-SCPI,0,1.0"
    error_queue_size = 20

    def __init__(self) -> None:
        self.errors: deque[str] = deque()
        self.lock = threading.RLock()  # commands and the clock's advance, in order
        self.hung = False  # a fault: the instrument reads commands and never answers (for time-out tests)
        self.received: list[str] = []  # every command, in order (tests check what a driver sent)
        self._esr = 0
        self._routes: list[tuple[object, bool | None, Handler]] = []
        self.route("*IDN", lambda m: self.identity, query=True)
        self.route("*RST", lambda m: self.reset(), query=False)
        self.route("*CLS", lambda m: self.clear_status(), query=False)
        self.route("*OPC", self._opc)
        self.route("*ESR", lambda m: str(self._take_esr()), query=True)
        self.route("*STB", lambda m: str(self.status_byte()), query=True)
        self.route("SYSTem:ERRor[:NEXT]", lambda m: self.next_error(), query=True)
        self.route("SYSTem:VERSion", lambda m: "1999.0", query=True)

    # -- registration and dispatch -------------------------------------------------------------
    def route(self, pattern: str, handler: Handler, query: bool | None = None) -> None:
        """``query``: True query-only, False set-only, None both (the handler reads ``m.query``)."""
        self._routes.append((header_regex(pattern), query, handler))

    def handle_line(self, line: str) -> str | None:
        """Execute one program message; the answer line (without terminator), or None if it asks nothing."""
        with self.lock:
            answers = []
            for text in split_commands(line):
                self.received.append(text)
                try:
                    msg = parse_command(text)
                    answer = self._dispatch(msg)
                except ScpiError as exc:
                    self.push_error(exc)
                    continue
                if msg.query and answer is not None:
                    answers.append(answer)
            if self.hung:
                return None
            return ";".join(answers) if answers else None

    def _dispatch(self, msg: Message) -> str | None:
        for regex, query, handler in self._routes:
            if regex.fullmatch(msg.header):
                if query is not None and query != msg.query:
                    raise ScpiError(-113)
                return handler(msg)
        raise ScpiError(-113)

    # -- error queue and status -----------------------------------------------------------------
    def push_error(self, exc: ScpiError) -> None:
        if exc.code <= -100 and exc.code > -200:
            self._esr |= 0x20  # command error
        elif exc.code <= -200 and exc.code > -300:
            self._esr |= 0x10  # execution error
        if len(self.errors) >= self.error_queue_size:
            self.errors[-1] = ScpiError(-350).entry()  # the last place says the queue overflowed
            return
        self.errors.append(exc.entry())

    def next_error(self) -> str:
        return self.errors.popleft() if self.errors else NO_ERROR

    def clear_status(self) -> None:
        self.errors.clear()
        self._esr = 0

    def _take_esr(self) -> int:
        esr, self._esr = self._esr, 0
        return esr

    def status_byte(self) -> int:
        return (0x04 if self.errors else 0) | (0x20 if self._esr else 0)

    def _opc(self, m: Message) -> str | None:
        if m.query:
            return "1"  # the doubles complete every operation before answering
        self._esr |= 0x01
        return None

    def reset(self) -> None:
        """``*RST``: subclasses put their settings back to the factory state (the error queue is kept)."""

    @staticmethod
    def no_params(m: Message) -> None:
        if m.params:
            raise ScpiError(-108)


class _Handler(socketserver.StreamRequestHandler):
    def handle(self) -> None:
        server: ScpiServer = self.server  # type: ignore[assignment]
        with server.conn_lock:
            if len(server.connections) >= MAX_CONNECTIONS:
                return
            server.connections.add(self.connection)
        try:
            while not server.closing.is_set():
                line = self.rfile.readline(MAX_LINE + 1)
                if not line:
                    return
                if len(line) > MAX_LINE:
                    server.instrument.push_error(ScpiError(-102))
                    return
                text = line.decode("ascii", "replace").strip("\r\n")
                if not text.strip():
                    continue
                answer = server.instrument.handle_line(text)
                if answer is not None:
                    # U+0080…U+00FF go out as those bytes: a double's fault may send non-ASCII bytes
                    self.wfile.write(answer.encode("latin-1", "replace") + b"\n")
                    self.wfile.flush()
        except (ConnectionError, OSError):
            return
        finally:
            with server.conn_lock:
                server.connections.discard(self.connection)


class ScpiServer(socketserver.ThreadingTCPServer):
    """Serves one ``ScpiInstrument`` on 127.0.0.1 (port 0: the system picks a free one)."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, instrument: ScpiInstrument, port: int = 0, host: str = "127.0.0.1"):
        self.instrument = instrument
        self.closing = threading.Event()
        self.conn_lock = threading.Lock()
        self.connections: set[socket.socket] = set()
        super().__init__((host, port), _Handler)
        self.host, self.port = self.server_address[:2]
        self._thread = threading.Thread(target=self.serve_forever, kwargs={"poll_interval": 0.05},
                                        name=f"scpi-{self.port}", daemon=True)
        self._thread.start()

    @property
    def resource(self) -> str:
        """The VISA resource string of this double."""
        return f"TCPIP::{self.host}::{self.port}::SOCKET"

    def close(self) -> None:
        self.closing.set()
        self.shutdown()
        with self.conn_lock:
            for c in list(self.connections):
                try:
                    c.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                c.close()
        self.server_close()
        self._thread.join(timeout=1.0)
