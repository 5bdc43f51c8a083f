"""The trunkplan controller wire protocol, sans I/O (documented in ``hardware/PROTOCOL.md``).

This module turns messages into bytes and bytes into messages; it owns no socket, so the TCP
backend, the asyncio simulated controller and the in-process backend share it unchanged.
Everything is big-endian. A frame:

====== ===== ========================================================
offset bytes field
====== ===== ========================================================
0      2     magic ``b"TP"``
2      4     length: bytes that follow this field (18 + payload)
6      1     version (:data:`VERSION`)
7      1     message type
8      4     sequence number, strictly increasing per sender
12     8     timestamp: sender's monotonic clock [ns]
20     N     payload
20+N   4     CRC-32 (zlib) of bytes 6 .. 20+N
====== ===== ========================================================
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from .errors import ProtocolError

MAGIC = b"TP"
VERSION = 2  # 2: HELLO carries the robot hash
_HEAD = struct.Struct(">2sI")  # magic, length
_META = struct.Struct(">BBIq")  # version, type, seq, timestamp
_CRC = struct.Struct(">I")
MIN_LENGTH = _META.size + _CRC.size
#: Largest frame accepted: far above any setpoint (a 16 x 16 actuator trunk is 2 KiB), small
#: enough that a garbage length prefix cannot make a peer buffer megabytes before failing.
MAX_LENGTH = 16384


def tcp_url(host: str, port: int) -> str:
    """``tcp://HOST:PORT``, an IPv6 address in brackets (``tcp://[::1]:9750``), as URLs write it."""
    return f"tcp://[{host}]:{port}" if ":" in host else f"tcp://{host}:{port}"


class MsgType(IntEnum):
    HELLO = 1
    SETPOINT = 2
    FEEDBACK = 3
    HEARTBEAT = 4
    HOLD = 5
    FAULT = 6


MAX_FAULT_TEXT = 1000  #: bytes of a FAULT message's text (UTF-8), at most


class FaultCode(IntEnum):
    BAD_FRAME = 1  # bad magic, bad length, truncated
    BAD_CHECKSUM = 2
    BAD_VERSION = 3
    OUT_OF_ORDER = 4  # sequence number not above the previous one
    BAD_PAYLOAD = 5  # payload does not decode for its type
    UNEXPECTED = 6  # a valid message not allowed now (setpoint before hello, feedback to a controller)
    HANDSHAKE = 7  # robot hash, name or actuator count differ
    LIMIT = 8  # setpoint outside pressure, actuator or section limits
    WATCHDOG = 9  # no setpoint within the watchdog period while streaming
    BUSY = 10  # another client is connected
    FAULTED = 11  # controller is holding after a fault; send HELLO to start again


class ControllerState(IntEnum):
    IDLE = 0
    TRACKING = 1
    HOLDING = 2
    FAULTED = 3


# --- messages ---------------------------------------------------------------------------------
#: ``robot_hash`` of a HELLO that does not know its robot's definition (never matches a real one).
NO_HASH = "0" * 64


@dataclass(frozen=True)
class Hello:
    """Handshake, both directions. The controller answers with its own values.

    robot_hash : SHA-256 hex of the robot definition (:func:`trunkplan.formats.robot_hash`),
        sent as 32 raw bytes; the robot's identity, the name is for messages
    """

    robot: str
    n_sections: int
    n_actuators: int
    rate_hz: float = 0.0  # sender's control (or streaming) rate
    watchdog_s: float = 0.0  # controller's watchdog; 0 from the adapter
    robot_hash: str = NO_HASH
    type = MsgType.HELLO
    _S = struct.Struct(">BBdd32sH")

    def payload(self) -> bytes:
        name = self.robot.encode("utf-8")
        digest = bytes.fromhex(self.robot_hash)
        if len(digest) != 32:
            raise ValueError(f"robot_hash: expected 64 hex digits, got {self.robot_hash!r}")
        return self._S.pack(self.n_sections, self.n_actuators, self.rate_hz, self.watchdog_s, digest,
                            len(name)) + name

    @classmethod
    def parse(cls, data: bytes) -> Hello:
        n, m, rate, wd, digest, size = cls._S.unpack_from(data)
        if len(data) != cls._S.size + size:
            raise ValueError("name length does not match payload")
        return cls(data[cls._S.size:].decode("utf-8"), n, m, rate, wd, digest.hex())


@dataclass(frozen=True)
class Setpoint:
    """Commanded pressures [kPa], shape (n, m), adapter -> controller."""

    pressures: np.ndarray
    type = MsgType.SETPOINT

    def payload(self) -> bytes:
        p = np.asarray(self.pressures, dtype=">f8")
        n, m = p.shape
        return struct.pack(">BB", n, m) + p.tobytes()

    @classmethod
    def parse(cls, data: bytes) -> Setpoint:
        n, m = struct.unpack_from(">BB", data)
        if len(data) != 2 + 8 * n * m:
            raise ValueError(f"setpoint of {n}x{m} needs {2 + 8 * n * m} bytes, got {len(data)}")
        return cls(np.frombuffer(data, ">f8", n * m, 2).astype(float).reshape(n, m))


@dataclass(frozen=True)
class Feedback:
    """Controller -> adapter at the control rate.

    ack_seq : sequence number of the last setpoint applied (0: none yet)
    state : ControllerState
    lengths : ndarray, shape (n, m) — measured actuator lengths (string encoders) [m]
    sections : ndarray, shape (n, 3) — posture they imply, (s, kappa, phi) per section
    """

    ack_seq: int
    state: ControllerState
    lengths: np.ndarray
    sections: np.ndarray
    type = MsgType.FEEDBACK
    _S = struct.Struct(">IBBB")

    def payload(self) -> bytes:
        L = np.asarray(self.lengths, dtype=">f8")
        n, m = L.shape
        q = np.asarray(self.sections, dtype=">f8").reshape(n, 3)
        return self._S.pack(self.ack_seq, int(self.state), n, m) + L.tobytes() + q.tobytes()

    @classmethod
    def parse(cls, data: bytes) -> Feedback:
        ack, state, n, m = cls._S.unpack_from(data)
        o = cls._S.size
        if len(data) != o + 8 * (n * m + 3 * n):
            raise ValueError(f"feedback of {n}x{m} needs {o + 8 * (n * m + 3 * n)} bytes, got {len(data)}")
        L = np.frombuffer(data, ">f8", n * m, o).astype(float).reshape(n, m)
        q = np.frombuffer(data, ">f8", 3 * n, o + 8 * n * m).astype(float).reshape(n, 3)
        if not (np.isfinite(L).all() and np.isfinite(q).all()):  # a NaN compares false to every tolerance
            raise ValueError("non-finite measured lengths or posture")
        return cls(ack, ControllerState(state), L, q)


class _NoPayload:
    """A message that is its type alone: an empty payload, and anything else is malformed."""

    def payload(self) -> bytes:
        return b""

    @classmethod
    def parse(cls, data: bytes):
        if data:
            raise ValueError(f"{cls.__name__.lower()} has no payload")
        return cls()


@dataclass(frozen=True)
class Heartbeat(_NoPayload):
    type = MsgType.HEARTBEAT


@dataclass(frozen=True)
class Hold(_NoPayload):
    """Adapter -> controller: stop where you are and disarm the watchdog."""

    type = MsgType.HOLD


@dataclass(frozen=True)
class Fault:
    """Either direction: what went wrong. The controller holds after sending one."""

    code: FaultCode
    message: str
    type = MsgType.FAULT

    def payload(self) -> bytes:
        text = self.message.encode("utf-8")[:MAX_FAULT_TEXT]
        return struct.pack(">HH", int(self.code), len(text)) + text

    @classmethod
    def parse(cls, data: bytes) -> Fault:
        code, size = struct.unpack_from(">HH", data)
        if size > MAX_FAULT_TEXT:
            raise ValueError(f"fault text of {size} bytes exceeds the limit of {MAX_FAULT_TEXT}")
        if len(data) != 4 + size:
            raise ValueError("message length does not match payload")
        return cls(FaultCode(code), data[4:].decode("utf-8", errors="replace"))


Message = Hello | Setpoint | Feedback | Heartbeat | Hold | Fault
_PARSERS = {cls.type: cls for cls in (Hello, Setpoint, Feedback, Heartbeat, Hold, Fault)}


@dataclass(frozen=True)
class Frame:
    msg: Message
    seq: int
    timestamp_ns: int


def encode(msg: Message, seq: int, timestamp_ns: int, *, version: int = VERSION) -> bytes:
    """One frame's bytes. ``version`` is a parameter only so tests can forge other versions."""
    body = _META.pack(version, int(msg.type), seq, timestamp_ns) + msg.payload()
    body += _CRC.pack(zlib.crc32(body))
    return _HEAD.pack(MAGIC, len(body)) + body


class FrameDecoder:
    """Incremental decoder: feed it bytes as they arrive, get whole frames back.

    Raises :class:`ProtocolError` on the first bad frame; a stream is not resynchronised after
    that (garbage could contain a valid-looking frame), the peer is expected to drop the link.
    Sequence numbers must strictly increase.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.last_seq = 0

    def feed(self, data: bytes) -> list[Frame]:
        self._buf += data
        frames = []
        while len(self._buf) >= _HEAD.size:
            magic, length = _HEAD.unpack_from(self._buf)
            if magic != MAGIC:
                raise ProtocolError(FaultCode.BAD_FRAME.name, f"bad magic {bytes(magic)!r}")
            if not MIN_LENGTH <= length <= MAX_LENGTH:
                raise ProtocolError(FaultCode.BAD_FRAME.name,
                                    f"frame length {length} outside [{MIN_LENGTH}, {MAX_LENGTH}]")
            end = _HEAD.size + length
            if len(self._buf) < end:
                break
            body = bytes(self._buf[_HEAD.size:end])
            del self._buf[:end]
            frames.append(self._frame(body))
        return frames

    def close(self) -> None:
        """End of stream: a partial frame left over is a truncated frame."""
        if self._buf:
            n = len(self._buf)
            self._buf.clear()
            raise ProtocolError(FaultCode.BAD_FRAME.name, f"stream ended inside a frame ({n} bytes left)")

    def _frame(self, body: bytes) -> Frame:
        (crc,) = _CRC.unpack_from(body, len(body) - _CRC.size)
        if zlib.crc32(body[: -_CRC.size]) != crc:
            raise ProtocolError(FaultCode.BAD_CHECKSUM.name, "checksum mismatch")
        version, mtype, seq, ts = _META.unpack_from(body)
        if version != VERSION:
            raise ProtocolError(FaultCode.BAD_VERSION.name, f"version {version}, expected {VERSION}")
        if mtype not in _PARSERS:
            raise ProtocolError(FaultCode.BAD_PAYLOAD.name, f"unknown message type {mtype}")
        if seq <= self.last_seq:
            raise ProtocolError(FaultCode.OUT_OF_ORDER.name, f"sequence {seq} after {self.last_seq}")
        try:
            msg = _PARSERS[mtype].parse(body[_META.size: -_CRC.size])
        except (ValueError, struct.error, UnicodeDecodeError) as exc:
            raise ProtocolError(FaultCode.BAD_PAYLOAD.name, f"{MsgType(mtype).name}: {exc}") from exc
        self.last_seq = seq
        return Frame(msg, seq, ts)
