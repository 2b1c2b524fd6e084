"""DAQ protocol v1: byte-exact frames, CRC, and the parser under garbage and corruption."""

import struct

import numpy as np

from drivers.daq import protocol as P


def test_crc_is_ccitt_false():
    assert P.crc16(b"123456789") == 0x29B1  # the standard check value of CRC-16/CCITT-FALSE


def test_command_frame_bytes():
    frame = P.encode_command(P.CMD_SET_RATE, 10)
    body = bytes([0x10, 0x04, 0x0A, 0x00])
    assert frame == b"\xa5\x5a" + body + struct.pack("<H", P.crc16(body))
    assert P.decode_command(frame) == (P.CMD_SET_RATE, 10)


def test_sample_frame_layout_and_vectorised_crc_match_scalar():
    data = P.encode_samples(
        np.array([7, 8]),
        np.array([8504, 100]),
        np.array([2000, 1]),
        np.array([0, 2]),
        np.array([0, 3]),
        np.array([1, 5]),
    )
    assert len(data) == 2 * P.SAMPLE_FRAME_LEN
    f = data[:18]
    assert f[:3] == b"\xa5\x5a\x01"
    assert struct.unpack("<I", f[3:7]) == (7,)
    assert struct.unpack("<4H", f[7:15]) == (8504, 2000, 0, 0)
    assert f[15] == 1
    assert struct.unpack("<H", f[16:18])[0] == P.crc16(f[2:16])


def _frames(n, start=0):
    seq = np.arange(start, start + n)
    return P.encode_samples(seq, seq % 16384, seq % 100, seq * 0, seq * 0, seq * 0 + 1)


def test_parser_recovers_from_garbage_and_split_reads():
    data = b"\x00\xff\xa5garbage" + _frames(50) + b"\x13\x37" + _frames(10, 50)
    parser = P.StreamParser()
    got = []
    for i in range(0, len(data), 7):  # arbitrary split points
        chunks, _ = parser.feed(data[i : i + 7])
        got += [int(s) for c in chunks for s in c["seq"]]
    assert got == list(range(60))
    assert parser.stats.garbage_bytes >= 11


def test_parser_drops_and_counts_crc_errors_never_invents_samples():
    data = bytearray(_frames(20))
    data[5 * 18 + 9] ^= 0xFF  # corrupt a payload byte of frame 5
    parser = P.StreamParser()
    chunks, _ = parser.feed(bytes(data))
    seqs = [int(s) for c in chunks for s in c["seq"]]
    assert 5 not in seqs and len(seqs) == 19
    assert parser.stats.crc_errors == 1


def test_reply_frames_interleaved_with_samples():
    reply = P.encode_reply(P.CMD_IDENT, P.ST_OK, b"SIMDAQ")
    parser = P.StreamParser()
    chunks, replies = parser.feed(_frames(3) + reply + _frames(2, 3))
    assert [r.payload for r in replies] == [b"SIMDAQ"]
    assert sum(len(c) for c in chunks) == 5


def test_bad_crc_reply_is_dropped():
    reply = bytearray(P.encode_reply(P.CMD_STATUS, P.ST_OK, b"\x00" * 8))
    reply[-1] ^= 1
    parser = P.StreamParser()
    _, replies = parser.feed(bytes(reply))
    assert replies == [] and parser.stats.crc_errors == 1
