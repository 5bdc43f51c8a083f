"""Wire protocol: round trips, and every kind of bad frame rejected with its fault code."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from trunkplan.hardware.errors import ProtocolError
from trunkplan.hardware.protocol import (
    MAX_LENGTH,
    ControllerState,
    Fault,
    FaultCode,
    Feedback,
    FrameDecoder,
    Heartbeat,
    Hello,
    Hold,
    Setpoint,
    encode,
)

MESSAGES = [
    Hello("octarm-vi", 3, 3, 500.0, 0.1, "3f" * 32),
    Setpoint(np.arange(9.0).reshape(3, 3) * 91.5),
    Feedback(17, ControllerState.TRACKING, np.full((3, 4), 0.31), np.array([[0.3, 1.0, 2.0]] * 3)),
    Heartbeat(),
    Hold(),
    Fault(FaultCode.WATCHDOG, "no setpoint for 104 ms; holding"),
]


def same(a, b) -> bool:
    if type(a) is not type(b):
        return False
    for key, va in vars(a).items():
        vb = getattr(b, key)
        if isinstance(va, np.ndarray):
            if not np.array_equal(va, vb):
                return False
        elif va != vb:
            return False
    return True


def test_every_message_round_trips_whole_and_byte_by_byte():
    stream = b"".join(encode(m, seq, 1000 * seq) for seq, m in enumerate(MESSAGES, start=1))
    frames = FrameDecoder().feed(stream)
    assert [f.seq for f in frames] == list(range(1, len(MESSAGES) + 1))
    assert [f.timestamp_ns for f in frames] == [1000 * s for s in range(1, len(MESSAGES) + 1)]
    assert all(same(f.msg, m) for f, m in zip(frames, MESSAGES, strict=True))
    dec = FrameDecoder()
    one_by_one = [f for i in range(len(stream)) for f in dec.feed(stream[i:i + 1])]
    assert all(same(f.msg, m) for f, m in zip(one_by_one, MESSAGES, strict=True))
    dec.close()  # nothing left over


def test_frame_layout_is_as_documented():
    data = encode(Hold(), 7, 123456789)
    magic, length, version, mtype, seq, ts = struct.unpack_from(">2sIBBIq", data)
    assert (magic, length, version, mtype, seq, ts) == (b"TP", 18, 2, 5, 7, 123456789)
    (crc,) = struct.unpack_from(">I", data, len(data) - 4)
    assert crc == zlib.crc32(data[6:-4])
    assert len(data) == 6 + length


def code_of(data: bytes, decoder: FrameDecoder | None = None) -> str:
    with pytest.raises(ProtocolError) as info:
        (decoder or FrameDecoder()).feed(data)
    return info.value.code


def test_garbage_is_a_bad_frame():
    assert code_of(b"GET / HTTP/1.1\r\n\r\n") == "BAD_FRAME"
    assert code_of(b"TP" + struct.pack(">I", MAX_LENGTH + 1)) == "BAD_FRAME"
    assert code_of(b"TP" + struct.pack(">I", 3) + b"abc") == "BAD_FRAME"


def test_truncated_frames():
    good = encode(Setpoint(np.full((3, 3), 100.0)), 1, 0)
    # cut short, then the next frame: the length prefix swallows part of it and the CRC fails
    assert code_of(good[:-10] + encode(Hold(), 2, 0)) == "BAD_CHECKSUM"
    dec = FrameDecoder()
    assert dec.feed(good[:-1]) == []
    with pytest.raises(ProtocolError, match="BAD_FRAME: stream ended inside a frame"):
        dec.close()


def test_flipped_bit_fails_the_checksum():
    data = bytearray(encode(Setpoint(np.full((3, 3), 100.0)), 1, 0))
    data[30] ^= 0x04
    assert code_of(bytes(data)) == "BAD_CHECKSUM"


def test_wrong_version():
    assert code_of(encode(Hold(), 1, 0, version=1)) == "BAD_VERSION"  # version 1 had no robot hash in HELLO
    assert code_of(encode(Hold(), 1, 0, version=3)) == "BAD_VERSION"


def test_out_of_order_and_duplicate_sequence_numbers():
    dec = FrameDecoder()
    dec.feed(encode(Hold(), 5, 0))
    assert code_of(encode(Hold(), 4, 0), dec) == "OUT_OF_ORDER"
    dec = FrameDecoder()
    dec.feed(encode(Hold(), 5, 0))
    assert code_of(encode(Hold(), 5, 0), dec) == "OUT_OF_ORDER"
    assert FrameDecoder().feed(encode(Hold(), 1, 0) + encode(Hold(), 9, 0))[1].seq == 9  # gaps are fine


def test_payload_that_does_not_fit_its_type():
    body = struct.pack(">BBIq", 2, 2, 1, 0) + struct.pack(">BB", 3, 3) + b"\0" * 16  # 9 pressures promised, 2 sent
    body += struct.pack(">I", zlib.crc32(body))
    assert code_of(b"TP" + struct.pack(">I", len(body)) + body) == "BAD_PAYLOAD"
    body = struct.pack(">BBIq", 2, 99, 1, 0)
    body += struct.pack(">I", zlib.crc32(body))
    assert code_of(b"TP" + struct.pack(">I", len(body)) + body) == "BAD_PAYLOAD"


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_are_rejected_or_awaited_never_misread(data):
    dec = FrameDecoder()
    try:
        frames = dec.feed(data)
    except ProtocolError:
        return
    assert frames == []  # no random string of this size carries a valid CRC-32 by chance here


STREAM = encode(Setpoint(np.linspace(0, 800, 9).reshape(3, 3)), 3, 42)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, len(STREAM) - 1), st.integers(1, 255))
def test_any_single_corrupted_byte_is_caught(index, flip):
    data = bytearray(STREAM)
    data[index] ^= flip
    try:
        frames = FrameDecoder().feed(bytes(data))
    except ProtocolError:
        return
    assert frames == []  # only a grown length prefix leaves the decoder waiting for more bytes
    assert 2 <= index < 6
