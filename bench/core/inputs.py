"""How every reader takes an input file: one rule each for the file, its text and its numbers.

1. An input is a regular file. A device (``/dev/zero``), a FIFO, a socket or a directory is refused
   before it is opened for reading (a FIFO would block, a device never ends), and what is read is
   bounded: at most ``limit`` bytes are ever held, however the file grows while it is read.
2. Text is UTF-8; a byte-order mark at its start is dropped (spreadsheets write one). A byte that is
   not UTF-8 is refused naming its line and column (and the byte). A line ends with LF, CRLF or CR
   CR LF (a CRLF file passed once more through a Windows text-mode write), each one line end, so the
   line numbers in errors are the ones an editor shows.
3. A number in a delimited text file (a recording, a summary table, a foreign recording) is a plain
   decimal: ASCII digits with an optional sign, one decimal point and an exponent (``-40``, ``0.5``,
   ``2.5e-3``). Digit-group underscores (``2_5.00``), other scripts' digits (``٢٥``), hex and words
   are refused where Python's ``float`` would take them. The procedure reader holds YAML numbers to
   the same rule (``bench.core.yamldoc``).

This module stays light (no numpy, no yaml): every reader imports it.
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path

from bench.core.errors import InputError, Place

BOM = "\ufeff"

# the plain decimal: ASCII only ([0-9], not \d, which also matches other scripts' digits)
PLAIN_DECIMAL = r"[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
_PLAIN_DECIMAL = re.compile(PLAIN_DECIMAL)
# what a float() of a non-finite value is spelled as: refused as "not finite" rather than "not a number"
_NON_FINITE = re.compile(r"[-+]?(?:nan|inf|infinity)", re.IGNORECASE)
PLAIN_DECIMAL_ALLOWED = (
    "a plain decimal number such as 16, -40, 0.5 or 2.5e-3 (ASCII digits; no digit-group underscores)"
)


def is_plain_decimal(text: str) -> bool:
    """True if ``text`` (surrounding blanks aside) is a plain decimal number (rule 3)."""
    return _PLAIN_DECIMAL.fullmatch(text.strip(" \t")) is not None


def plain_float(text: str) -> float:
    """``text`` as a float under rule 3; ``ValueError`` for anything else. ``nan``/``inf`` are returned
    as such (each reader refuses them with its own range), so that its error can say "not finite"."""
    cell = text.strip(" \t")
    if _PLAIN_DECIMAL.fullmatch(cell) or _NON_FINITE.fullmatch(cell):
        return float(cell)
    raise ValueError(f"not a plain decimal number: {text!r}")


def regular_file(path: str | Path, what: str) -> os.stat_result:
    """The ``stat`` of ``path`` if it is an existing regular file (symlinks followed); else InputError (rule 1)."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise InputError(Place(str(p)), None, "no such file", f"an existing {what}") from None
    except OSError as exc:
        raise InputError(Place(str(p)), None, exc.strerror or str(exc), f"a readable {what}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = (
            "a directory"
            if stat.S_ISDIR(st.st_mode)
            else "a FIFO (named pipe)"
            if stat.S_ISFIFO(st.st_mode)
            else "a socket"
            if stat.S_ISSOCK(st.st_mode)
            else "a device"
            if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
            else "not a regular file"
        )
        raise InputError(Place(str(p)), None, kind, f"a regular file: {what}", "not a regular file")
    return st


def read_bounded(path: str | Path, what: str, limit: int) -> bytes:
    """The bytes of the regular file ``path``, refused (InputError) if it is not one or holds more than ``limit``.

    The size is checked before reading and again while reading (never more than ``limit + 1`` bytes
    are read), and the open never blocks: a file swapped for a FIFO after the check is refused too.
    """
    p = Path(path)
    st = regular_file(p, what)
    too_big = InputError(
        Place(str(p)), None, f"{max(st.st_size, limit + 1):,} bytes", f"a {what} of at most {limit:,} bytes"
    )
    if st.st_size > limit:
        raise too_big
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise InputError(Place(str(p)), None, exc.strerror or str(exc), f"a readable {what}") from None
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise InputError(Place(str(p)), None, "not a regular file", f"a regular file: {what}", "not a regular file")
        try:
            data = fh.read(limit + 1)
        except OSError as exc:
            raise InputError(Place(str(p)), None, exc.strerror or str(exc), f"a readable {what}") from None
    if len(data) > limit:
        raise too_big
    return data


def decode_utf8(raw: bytes, file: str) -> str:
    """``raw`` as UTF-8 text without a leading byte-order mark; a byte that is not UTF-8 is an
    InputError naming its line and column (rule 2)."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        start = raw.rfind(b"\n", 0, exc.start) + 1
        column = len(raw[start : exc.start].decode("utf-8", errors="replace")) + 1
        raise InputError(
            Place(file, line, column), None, f"byte 0x{raw[exc.start]:02x}", "UTF-8 text", "not UTF-8 text"
        ) from None
    if "\r\r\n" in text:  # CRLF written again through a Windows text-mode write: one line end, not two
        text = text.replace("\r\r\n", "\r\n")
    return text[1:] if text.startswith(BOM) else text
