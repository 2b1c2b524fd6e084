"""The DAQ box wire protocol (v1 and v2): framing, CRC and codecs shared by the driver and its double.

See ``drivers/daq/PROTOCOL.md`` for the specification. All multi-byte fields are little-endian.
Sample frames are fixed-size for a given channel count, so a run of them is decoded and checked
with numpy at once. v1 boxes (two channels) send 18-byte frames of type 0x01; v2 boxes (1…16
channels) send frames of type 0x02 that carry their channel count. The parser hands out both as
one normalised record (``samples_dtype``): seq, 2·n raw counts, a power and a clip mask.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

import numpy as np

SYNC = b"\xa5\x5a"
TYPE_SAMPLE = 0x01  # v1: two channels
TYPE_SAMPLE_N = 0x02  # v2: n channels (1…MAX_CHANNELS), n in the frame
MAX_CHANNELS = 16
TYPE_COMMAND = 0x10
TYPE_REPLY = 0x20

SAMPLE_FRAME_LEN = 18
COMMAND_FRAME_LEN = 8
REPLY_HEADER_LEN = 6  # sync(2) type(1) cmd(1) status(1) len(1)

# commands
CMD_IDENT = 0x01
CMD_START = 0x02
CMD_STOP = 0x03
CMD_SET_RATE = 0x04
CMD_POWER = 0x05
CMD_STATUS = 0x06
CMD_WATCHDOG = 0x07

COMMAND_NAMES = {
    CMD_IDENT: "IDENT",
    CMD_START: "START",
    CMD_STOP: "STOP",
    CMD_SET_RATE: "SET_RATE",
    CMD_POWER: "POWER",
    CMD_STATUS: "STATUS",
    CMD_WATCHDOG: "WATCHDOG",
}
STATUS_V1_LEN = 8  # rate u16 · power u8 · streaming u8 · frames u32
STATUS_V2_LEN = 10  # rate u16 · power u16 · streaming u8 · frames u32 · channels u8

# reply status codes
ST_OK = 0
ST_BAD_CRC = 1
ST_UNKNOWN_CMD = 2
ST_BAD_ARG = 3
ST_BUSY = 4
STATUS_NAMES = {
    ST_OK: "ok",
    ST_BAD_CRC: "bad CRC",
    ST_UNKNOWN_CMD: "unknown command",
    ST_BAD_ARG: "bad argument",
    ST_BUSY: "busy",
}

# sample-frame status bits
FLAG_CH1_POWER = 0x01
FLAG_CH2_POWER = 0x02
FLAG_CH1_CLIP = 0x04
FLAG_CH2_CLIP = 0x08

SAMPLE_DTYPE = np.dtype(
    [
        ("sync", "<u2"),
        ("type", "u1"),
        ("seq", "<u4"),
        ("rate1", "<u2"),
        ("temp1", "<u2"),
        ("rate2", "<u2"),
        ("temp2", "<u2"),
        ("status", "u1"),
        ("crc", "<u2"),
    ]
)
assert SAMPLE_DTYPE.itemsize == SAMPLE_FRAME_LEN


def sample_frame_len(n: int) -> int:
    """Bytes of a v2 sample frame with ``n`` channels: sync, type, n, seq, n × (rate, temp), power, clip, CRC."""
    return 14 + 4 * n


_WIRE_DTYPES: dict[int, np.dtype] = {}
_SAMPLES_DTYPES: dict[int, np.dtype] = {}


def wire_dtype(n: int) -> np.dtype:
    """The numpy layout of a v2 sample frame with ``n`` channels."""
    if n not in _WIRE_DTYPES:
        _WIRE_DTYPES[n] = np.dtype(
            [
                ("sync", "<u2"),
                ("type", "u1"),
                ("n", "u1"),
                ("seq", "<u4"),
                ("raw", "<u2", (2 * n,)),
                ("power", "<u2"),
                ("clip", "<u2"),
                ("crc", "<u2"),
            ]
        )
        assert _WIRE_DTYPES[n].itemsize == sample_frame_len(n)
    return _WIRE_DTYPES[n]


def samples_dtype(n: int) -> np.dtype:
    """What the parser hands out for a box of ``n`` channels: seq, raw (rate, temp of channel 1, 2, …), masks."""
    if n not in _SAMPLES_DTYPES:
        _SAMPLES_DTYPES[n] = np.dtype([("seq", "<u4"), ("raw", "<u2", (2 * n,)), ("power", "<u2"), ("clip", "<u2")])
    return _SAMPLES_DTYPES[n]


def channel_mask(channels) -> int:
    """Bit c-1 for each channel c (the POWER argument and the frames' masks)."""
    mask = 0
    for c in channels:
        if not 1 <= int(c) <= MAX_CHANNELS:
            raise ValueError(f"channel {c} outside 1…{MAX_CHANNELS}")
        mask |= 1 << (int(c) - 1)
    return mask


SYNC_WORD = 0x5AA5  # b"\xa5\x5a" read little-endian
CRC_INIT = 0xFFFF


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF), as binascii.crc_hqx computes it."""
    return binascii.crc_hqx(data, CRC_INIT)


def _crc_table() -> np.ndarray:
    table = np.zeros(256, dtype=np.uint16)
    for i in range(256):
        table[i] = binascii.crc_hqx(bytes([i]), 0) & 0xFFFF
    return table


_TABLE = _crc_table()


def crc16_rows(rows: np.ndarray) -> np.ndarray:
    """CRC-16/CCITT-FALSE of each row of a (n, m) uint8 array, vectorised over rows."""
    crc = np.full(rows.shape[0], CRC_INIT, dtype=np.uint16)
    for j in range(rows.shape[1]):
        idx = ((crc >> 8) ^ rows[:, j]) & 0xFF
        crc = (_TABLE[idx] ^ (crc << 8)).astype(np.uint16)
    return crc


def _frame(body: bytes) -> bytes:
    """One frame: the sync word, ``body`` (from its type byte on) and the CRC of ``body``."""
    return SYNC + body + struct.pack("<H", crc16(body))


def _frames(dtype: np.dtype, kind: int, **fields: np.ndarray) -> bytes:
    """Sample frames at once, one per element of ``fields``' arrays: the sync word, the type byte ``kind``,
    the fields, and each frame's CRC over everything between its sync word and its CRC (as ``_frame``)."""
    k = len(fields["seq"])
    frames = np.zeros(k, dtype=dtype)
    frames["sync"] = SYNC_WORD
    frames["type"] = kind
    for name, values in fields.items():
        frames[name] = values
    size = dtype.itemsize
    frames["crc"] = crc16_rows(frames.view(np.uint8).reshape(k, size)[:, 2 : size - 2])
    return frames.tobytes()


def encode_command(cmd: int, arg: int = 0) -> bytes:
    return _frame(struct.pack("<BBH", TYPE_COMMAND, cmd, arg & 0xFFFF))


def decode_command(frame: bytes) -> tuple[int, int]:
    """(cmd, arg) of an 8-byte command frame; ValueError names what is wrong."""
    if len(frame) != COMMAND_FRAME_LEN or frame[:2] != SYNC or frame[2] != TYPE_COMMAND:
        raise ValueError("not a command frame")
    (crc,) = struct.unpack("<H", frame[6:8])
    if crc16(frame[2:6]) != crc:
        raise ValueError("bad CRC")
    _, cmd, arg = struct.unpack("<BBH", frame[2:6])
    return cmd, arg


def encode_reply(cmd: int, status: int, payload: bytes = b"") -> bytes:
    return _frame(struct.pack("<BBBB", TYPE_REPLY, cmd, status, len(payload)) + payload)


def encode_samples(
    seq: np.ndarray, rate1: np.ndarray, temp1: np.ndarray, rate2: np.ndarray, temp2: np.ndarray, status: np.ndarray
) -> bytes:
    """Encode n sample frames at once (all arguments are arrays of length n)."""
    return _frames(
        SAMPLE_DTYPE, TYPE_SAMPLE, seq=seq, rate1=rate1, temp1=temp1, rate2=rate2, temp2=temp2, status=status
    )


def encode_samples_n(seq: np.ndarray, raw: np.ndarray, power: np.ndarray, clip: np.ndarray) -> bytes:
    """Encode v2 sample frames at once: ``raw`` is (k, 2n) counts (rate, temp per channel), masks per frame."""
    _k, width = raw.shape
    n = width // 2
    if not 1 <= n <= MAX_CHANNELS or width != 2 * n:
        raise ValueError(f"{width} raw columns: 2 × 1…{MAX_CHANNELS} channels expected")
    return _frames(wire_dtype(n), TYPE_SAMPLE_N, n=n, seq=seq, raw=raw, power=power, clip=clip)


def _normalise_v1(frames: np.ndarray) -> np.ndarray:
    out = np.zeros(len(frames), dtype=samples_dtype(2))
    out["seq"] = frames["seq"]
    out["raw"] = np.stack([frames["rate1"], frames["temp1"], frames["rate2"], frames["temp2"]], axis=1)
    out["power"] = frames["status"] & 0x03
    out["clip"] = (frames["status"] >> 2) & 0x03
    return out


def _normalise_v2(frames: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros(len(frames), dtype=samples_dtype(n))
    for name in ("seq", "raw", "power", "clip"):
        out[name] = frames[name]
    return out


@dataclass
class Reply:
    cmd: int
    status: int
    payload: bytes


@dataclass
class ParseStats:
    crc_errors: int = 0
    garbage_bytes: int = 0
    bad_values: int = 0


class StreamParser:
    """Incremental parser of the DAQ byte stream: sample frames (v1 and v2, vectorised) and reply frames.

    Sample chunks come out normalised (``samples_dtype``), whatever frame type carried them.

    Garbage is skipped byte by byte until a sync word; frames with a bad CRC are dropped and
    counted (they show up as lost sequence numbers, never as invented samples).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.stats = ParseStats()

    def feed(self, data: bytes) -> tuple[list[np.ndarray], list[Reply]]:
        self._buf += data
        chunks: list[np.ndarray] = []
        replies: list[Reply] = []
        buf = self._buf
        pos = 0
        n = len(buf)
        while pos < n:
            if buf[pos] != 0xA5 or pos + 1 >= n or buf[pos + 1] != 0x5A:
                if buf[pos] == 0xA5 and pos + 1 >= n:
                    break
                nxt = buf.find(b"\xa5\x5a", pos + 1)
                skip_to = nxt if nxt >= 0 else (n - 1 if buf[n - 1] == 0xA5 else n)
                self.stats.garbage_bytes += skip_to - pos
                pos = skip_to
                continue
            if pos + 3 > n:
                break
            ftype = buf[pos + 2]
            if ftype in (TYPE_SAMPLE, TYPE_SAMPLE_N):
                if ftype == TYPE_SAMPLE:
                    size, dtype, n_ch = SAMPLE_FRAME_LEN, SAMPLE_DTYPE, 2
                else:
                    if pos + 4 > n:
                        break
                    n_ch = buf[pos + 3]
                    if not 1 <= n_ch <= MAX_CHANNELS:  # not a frame: a false sync inside garbage
                        self.stats.garbage_bytes += 1
                        pos += 1
                        continue
                    size, dtype = sample_frame_len(n_ch), wire_dtype(n_ch)
                # decode the longest run of well-aligned sample frames in one go
                count = (n - pos) // size
                if count == 0:
                    break
                block = np.frombuffer(bytes(buf[pos : pos + count * size]), dtype=dtype)
                aligned = (block["sync"] == SYNC_WORD) & (block["type"] == ftype)
                if ftype == TYPE_SAMPLE_N:
                    aligned &= block["n"] == n_ch
                run = count if aligned.all() else int(np.argmin(aligned))
                if run == 0:
                    run = 1  # the first looked aligned at the byte level; check it alone below
                good = block[:run]
                raw = good.view(np.uint8).reshape(run, size)
                ok = crc16_rows(raw[:, 2 : size - 2]) == good["crc"]
                if not ok.all():
                    bad = int((~ok).sum())
                    self.stats.crc_errors += bad
                    if not ok[0] and run == 1:
                        # could be a false sync inside garbage: resync one byte further
                        self.stats.crc_errors -= 1
                        self.stats.garbage_bytes += 1
                        pos += 1
                        continue
                    good = good[ok]
                if len(good):
                    chunks.append(_normalise_v1(good) if ftype == TYPE_SAMPLE else _normalise_v2(good, n_ch))
                pos += run * size
                continue
            if ftype == TYPE_REPLY:
                if pos + REPLY_HEADER_LEN > n:
                    break
                length = buf[pos + 5]
                total = REPLY_HEADER_LEN + length + 2
                if pos + total > n:
                    break
                frame = bytes(buf[pos : pos + total])
                (crc,) = struct.unpack("<H", frame[-2:])
                if crc16(frame[2:-2]) != crc:
                    self.stats.crc_errors += 1
                    pos += 1
                    continue
                replies.append(Reply(frame[3], frame[4], frame[6 : 6 + length]))
                pos += total
                continue
            self.stats.garbage_bytes += 1
            pos += 1
        del self._buf[:pos]
        return chunks, replies
