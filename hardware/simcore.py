"""The simulated OctArm controller's logic, sans I/O: plant, session and watchdog.

The asyncio TCP server (:mod:`trunkplan.hardware.sim`) and the in-process backend
(:mod:`hardware.inprocess`) both drive this one class, so they behave identically.

Plant: each actuator length follows its pressure-implied target with first-order dynamics,
``dl/dt = (l_target − l) / tau``, integrated exactly over each tick. The string encoders read
the lengths; the posture in feedback is the kinematic inverse of those readings.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from trunkplan.formats import robot_hash, short_hash
from trunkplan.kinematics import Robot

from .errors import LimitViolation, ProtocolError
from .model import OctArmModel
from .protocol import (
    ControllerState,
    Fault,
    FaultCode,
    Feedback,
    FrameDecoder,
    Heartbeat,
    Hello,
    Hold,
    Message,
    Setpoint,
    encode,
)
from .tolerances import SIM_RATE_HZ, SIM_TAU, WATCHDOG


@dataclass
class SimStats:
    """What the simulated controller saw, for tests and benchmarks."""

    sessions: int = 0
    setpoints_received: int = 0
    setpoints_applied: int = 0
    holds: list[float] = field(default_factory=list)  # monotonic times of HOLD messages
    faults: list[tuple[str, str]] = field(default_factory=list)  # (code, message) sent


def default_start(robot: Robot) -> np.ndarray:
    """Straight trunk, every section at the middle of its length range; shape (n, 3)."""
    return np.array([[(sec.s_min + sec.s_max) / 2, 0.0, 0.0] for sec in robot.sections])


class SimCore:
    """One simulated controller.

    robot : kinematics.Robot — with actuators
    start : array-like, shape (n, 3), optional — initial posture (default :func:`default_start`)
    rate_hz : float — control and feedback rate
    watchdog_s : float — no setpoint this long while tracking -> hold and fault WATCHDOG
    tau : float — actuator time constant [s]
    """

    def __init__(self, robot: Robot, start=None, *, rate_hz: float = SIM_RATE_HZ, watchdog_s: float = WATCHDOG,
                 tau: float = SIM_TAU) -> None:
        self.model = OctArmModel(robot)
        self.robot = robot
        self.robot_hash = robot_hash(robot)
        self.rate_hz, self.watchdog_s, self.tau = float(rate_hz), float(watchdog_s), float(tau)
        posture = default_start(robot) if start is None else np.asarray(start, dtype=float).reshape(robot.n, 3)
        self.model.check_sections(posture, "start posture")
        self.lengths = self.model.lengths_from_sections(posture)
        self.target = self.lengths.copy()
        self._phi_hint = posture[:, 2].copy()
        self._sections_key: bytes | None = None  # lengths and hint of _sections_value (see _sections)
        self._sections_value = posture
        self.state = ControllerState.IDLE
        self.stats = SimStats()
        self._lock = threading.Lock()
        self._seq = 0
        self._last_tick: float | None = None
        self._last_setpoint = 0.0
        self.frames_received = 0  #: whole frames decoded (the session's frame timeout: is one still unfinished?)
        self._ack = 0
        self._session = False
        self._handshaken = False
        self._decoder = FrameDecoder()

    # --- session ------------------------------------------------------------------------------
    def connect(self) -> None:
        """A client connected: fresh decoder, handshake required."""
        with self._lock:
            self._session, self._handshaken = True, False
            self._decoder = FrameDecoder()
            self._ack = 0
            self.stats.sessions += 1

    def disconnect(self) -> None:
        """The client left: hold, so a lost adapter never leaves the trunk moving."""
        with self._lock:
            self._session = self._handshaken = False
            self._hold()

    def timeout_reply(self, text: str) -> bytes:
        """FAULT HANDSHAKE for a client that did not say HELLO in time."""
        with self._lock:
            return self._frame(Fault(FaultCode.HANDSHAKE, text))

    def busy_reply(self) -> bytes:
        """Bytes to send a second client before closing it."""
        with self._lock:
            return self._frame(Fault(FaultCode.BUSY, "another client is connected"))

    def receive(self, data: bytes, now: float) -> tuple[list[bytes], bool]:
        """Bytes from the client -> (frames to send back, close the link?)."""
        with self._lock:
            try:
                frames = self._decoder.feed(data)
            except ProtocolError as exc:
                return [self._fault(FaultCode[exc.code], exc.message)], True
            out: list[bytes] = []
            self.frames_received += len(frames)
            began, applied = time.monotonic(), self.stats.setpoints_applied
            try:
                for frame in frames:
                    replies, close = self._handle(frame.msg, frame.seq, now)
                    out += replies
                    if close:
                        return out, True
                return out, False
            finally:
                if self.stats.setpoints_applied != applied:
                    # a read of many setpoints (a backlog at 2000 Hz) takes a while to check: the
                    # watchdog counts from when the last of them was handled, not from the read
                    self._last_setpoint = now + (time.monotonic() - began)

    def end_of_stream(self) -> list[bytes]:
        """The client closed its side (or stalled inside a frame): a partial frame left over is a
        truncated frame, answered FAULT BAD_FRAME."""
        with self._lock:
            try:
                self._decoder.close()
            except ProtocolError as exc:
                return [self._fault(FaultCode[exc.code], exc.message)]
            return []

    @property
    def handshaken(self) -> bool:
        return self._handshaken

    @property
    def partial_frame(self) -> bool:
        """Bytes of an unfinished frame are waiting."""
        return bool(self._decoder._buf)

    def _handle(self, msg: Message, seq: int, now: float) -> tuple[list[bytes], bool]:
        if isinstance(msg, Hello):
            m = self.model
            if (msg.robot_hash, msg.n_sections, msg.n_actuators) != (self.robot_hash, m.n, m.m):
                text = (f"this controller drives {self.robot.name!r} (robot hash {short_hash(self.robot_hash)}, "
                        f"{m.n}x{m.m} actuators), not {msg.robot!r} (robot hash {short_hash(msg.robot_hash)}, "
                        f"{msg.n_sections}x{msg.n_actuators})")
                return [self._fault(FaultCode.HANDSHAKE, text)], True
            self._handshaken = True
            if self.state == ControllerState.FAULTED:
                self.state = ControllerState.HOLDING
            return [self._frame(Hello(self.robot.name, m.n, m.m, self.rate_hz, self.watchdog_s,
                                      self.robot_hash))], False
        if not self._handshaken:
            return [self._fault(FaultCode.UNEXPECTED, f"{msg.type.name} before HELLO")], True
        if isinstance(msg, Setpoint):
            return self._setpoint(msg, seq, now), False
        if isinstance(msg, Hold):
            self.stats.holds.append(now)
            if self.state != ControllerState.FAULTED:
                self._hold()
            return [], False
        if isinstance(msg, Heartbeat):
            return [self._frame(Heartbeat())], False
        if isinstance(msg, Fault):  # the adapter gave up: stop
            self._hold()
            return [], False
        return [self._fault(FaultCode.UNEXPECTED, f"{msg.type.name} is not sent to a controller")], True

    def _setpoint(self, msg: Setpoint, seq: int, now: float) -> list[bytes]:
        self.stats.setpoints_received += 1
        if self.state == ControllerState.FAULTED:
            return [self._frame(Fault(FaultCode.FAULTED, "holding after a fault; send HELLO to resume"))]
        m = self.model
        p = msg.pressures
        try:
            if p.shape != (m.n, m.m):
                raise LimitViolation(f"setpoint: expected {m.n}x{m.m} pressures, got {p.shape[0]}x{p.shape[1]}")
            m.check_pressures(p, "setpoint")
            target = m.lengths_from_pressures(p)
            m.check_lengths(target, "setpoint")
            m.check_sections(m.sections_from_lengths(target, self._phi_hint), "setpoint")
        except LimitViolation as exc:
            return [self._fault(FaultCode.LIMIT, f"seq {seq}: {exc}")]
        self.target = target
        self.state = ControllerState.TRACKING
        self._last_setpoint = now
        self._ack = seq
        self.stats.setpoints_applied += 1
        return []

    # --- control loop -------------------------------------------------------------------------
    def tick(self, now: float) -> list[bytes]:
        """Advance the plant to ``now``, run the watchdog; returns frames (feedback, faults)."""
        with self._lock:
            dt = 0.0 if self._last_tick is None else max(0.0, now - self._last_tick)
            self._last_tick = now
            self.lengths = self.target + (self.lengths - self.target) * math.exp(-dt / self.tau)
            out = []
            if self.state == ControllerState.TRACKING and now - self._last_setpoint > self.watchdog_s:
                late = (now - self._last_setpoint) * 1e3
                out.append(self._fault(FaultCode.WATCHDOG, f"no setpoint for {late:.0f} ms; holding"))
            if self._handshaken:
                sections = self._sections()
                self._phi_hint = sections[:, 2]
                out.append(self._frame(Feedback(self._ack, self.state, self.lengths, sections)))
            return out

    def _sections(self) -> np.ndarray:
        """The actuator model's inverse of the current lengths (lock held), remembered for the last
        lengths and hint: a holding plant's lengths stop changing, and the inverse (most of a tick's
        cost, ~15 % of a core at 500 Hz) need not be recomputed for the same feedback."""
        key = self.lengths.tobytes() + np.asarray(self._phi_hint, dtype=float).tobytes()
        if key != self._sections_key:
            self._sections_key = key
            self._sections_value = self.model.sections_from_lengths(self.lengths, self._phi_hint)
        return self._sections_value.copy()

    def posture(self) -> np.ndarray:
        """Current posture, shape (n, 3)."""
        with self._lock:
            return self.model.sections_from_lengths(self.lengths, self._phi_hint)

    # --- helpers (lock held) ------------------------------------------------------------------
    def _hold(self) -> None:
        self.target = self.lengths.copy()
        if self.state != ControllerState.FAULTED:
            self.state = ControllerState.HOLDING

    def _fault(self, code: FaultCode, message: str) -> bytes:
        self._hold()
        self.state = ControllerState.FAULTED
        self.stats.faults.append((code.name, message))
        return self._frame(Fault(code, message))

    def _frame(self, msg: Message) -> bytes:
        self._seq += 1
        return encode(msg, self._seq, time.monotonic_ns())
