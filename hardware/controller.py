"""The controller interface: one abstract class, backends chosen by name (after python-can).

:class:`Controller` does the shared work — handshake, limit checks, sequence numbers,
timestamps, frame decoding, feedback bookkeeping, latency — and a backend overrides three
small hooks: ``_open`` (connect and start delivering bytes), ``_send`` (write bytes) and
``_close``. Backends call :meth:`Controller._deliver` with received bytes and
:meth:`Controller._link_down` when the link ends.
"""

from __future__ import annotations

import contextlib
import importlib
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, Self

import numpy as np
from trunkplan.formats import robot_hash, short_hash
from trunkplan.kinematics import Robot

from .errors import ConnectionLost, ControllerError, ControllerFault, HandshakeError, ProtocolError, WatchdogTimeout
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
from .tolerances import CONTROLLER_RATE_HZ, CONTROLLER_WATCHDOG_S, IDLE_AFTER


@dataclass(frozen=True)
class FeedbackSample:
    """One feedback frame as the adapter saw it.

    received : float — adapter's monotonic clock at arrival [s]
    seq, timestamp_ns : the controller's frame sequence number and clock
    ack_seq : last setpoint the controller applied (0: none)
    state : ControllerState
    lengths : ndarray, shape (n, m) — measured actuator lengths [m]
    sections : ndarray, shape (n, 3) — posture they imply
    """

    received: float
    seq: int
    timestamp_ns: int
    ack_seq: int
    state: ControllerState
    lengths: np.ndarray
    sections: np.ndarray


class Controller(ABC):
    """A connection to one OctArm-class controller. Use as a context manager.

    robot : kinematics.Robot — the robot we mean to drive; the handshake checks the controller agrees
    timeout : float — handshake timeout [s]
    """

    scheme: ClassVar[str] = ""

    def __init__(self, robot: Robot, *, timeout: float = 2.0) -> None:
        self.robot = robot
        self.robot_hash = robot_hash(robot)
        self.model = OctArmModel(robot)
        self.timeout = timeout
        self.controller_hello: Hello | None = None
        self.latencies: deque[float] = deque(maxlen=1_000_000)  # setpoint sent -> first feedback acking it [s]
        self._seq = 0
        self._decoder = FrameDecoder()
        self._cond = threading.Condition()
        self._send_lock = threading.RLock()  # re-entered when a backend delivers replies inside _send
        self._latest: FeedbackSample | None = None
        self._fault: ControllerFault | None = None
        self._lost: ConnectionLost | None = None
        self._sent_at: dict[int, float] = {}
        self._last_ack = 0
        self._listeners: list[Callable[[], None]] = []
        self._feedback_listeners: list[Callable[[FeedbackSample], None]] = []
        self._opened = False
        self._closed = False
        self.lost_at: float | None = None  # monotonic time the link was found broken
        self._active_until = 0.0  # monotonic: until then a receiving thread reads every frame (idle_reads)
        self._wake = threading.Event()  # set when frames are wanted now (a command, a waiter, a listener)

    # --- lifecycle ----------------------------------------------------------------------------
    def open(self) -> Self:
        """Connect and handshake. Raises ConnectionLost or HandshakeError."""
        if self._closed:
            raise ControllerError("controller: closed; make a new one")
        if not self._opened:
            self._opened = True
            try:
                self._open()
                self._handshake()
            except BaseException:
                self.close()
                raise
        return self

    def close(self) -> None:
        """Close the link. Idempotent; a controller that loses its client holds its posture."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            if self._lost is None:
                self._lost = ConnectionLost("controller: closed by the adapter")
            self._cond.notify_all()
        self._close()

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    @classmethod
    def from_url(cls, rest: str, robot: Robot, **options) -> Controller:
        """Build from the part of the URL after ``scheme://``."""
        raise NotImplementedError(f"{cls.__name__}: no URL form")

    @property
    def url(self) -> str:
        return f"{self.scheme}://"

    def reset(self) -> None:
        """Clear a controller fault by handshaking again (the controller holds until then)."""
        with self._cond:
            self._fault = None
        self._handshake()

    # --- commands -----------------------------------------------------------------------------
    def send_setpoint(self, pressures) -> int:
        """Send commanded pressures, shape (n, m) [kPa]; returns the frame's sequence number.

        Raises LimitViolation (nothing sent), ConnectionLost or ControllerFault.
        """
        p = np.asarray(pressures, dtype=float)
        if p.shape != (self.model.n, self.model.m):
            raise ValueError(f"pressures: expected shape ({self.model.n}, {self.model.m}), got {p.shape}")
        self.model.check_pressures(p)
        self.raise_if_failed()
        return self._send_msg(Setpoint(p), track=True)

    def hold(self) -> None:
        """Ask the controller to stop where it is (best effort when the link is already down)."""
        if self._lost is None:
            self._send_msg(Hold())

    def heartbeat(self) -> None:
        self._send_msg(Heartbeat())

    def _want_frames(self, until: float = 0.0) -> None:
        """Frames are wanted as they come, for IDLE_AFTER seconds (or until ``until``) from now."""
        self._active_until = max(self._active_until, until, time.monotonic() + IDLE_AFTER)
        self._wake.set()

    def idle_reads(self) -> bool:
        """Whether a receiving thread may let frames gather (tolerances.IDLE_READ): no command for
        IDLE_AFTER seconds (a heartbeat is none), nobody waiting for or listening to feedback."""
        return not self._feedback_listeners and time.monotonic() > self._active_until and self._lost is None

    def _send_msg(self, msg: Message, *, track: bool = False) -> int:
        if not isinstance(msg, Heartbeat):
            self._want_frames()
        with self._send_lock:
            if self._lost is not None:
                raise self._lost
            self._seq += 1
            seq = self._seq
            now = time.monotonic()
            data = encode(msg, seq, time.monotonic_ns())
            if track:
                with self._cond:
                    self._sent_at[seq] = now
            try:
                self._send(data)
            except OSError as exc:
                self._link_down(f"send failed: {exc}")
                raise self._lost from exc
        return seq

    # --- state --------------------------------------------------------------------------------
    @property
    def fault(self) -> ControllerFault | None:
        return self._fault

    @property
    def lost(self) -> ConnectionLost | None:
        return self._lost

    def raise_if_failed(self) -> None:
        if self._lost is not None:
            raise self._lost
        if self._fault is not None:
            raise self._fault

    def latest_feedback(self) -> FeedbackSample | None:
        return self._latest

    def wait_feedback(self, newer_than: float, timeout: float) -> FeedbackSample | None:
        """The first feedback received after ``newer_than`` (monotonic s), or None on timeout."""
        end = time.monotonic() + timeout
        self._want_frames(end)
        with self._cond:
            while self._latest is None or self._latest.received <= newer_than:
                if self._lost is not None:
                    raise self._lost
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            return self._latest

    def add_listener(self, callback: Callable[[], None]) -> None:
        """Call ``callback()`` (from the receiving thread) when a fault arrives or the link is lost."""
        self._listeners.append(callback)

    def remove_listener(self, callback: Callable[[], None]) -> None:
        if callback in self._listeners:
            self._listeners.remove(callback)

    def add_feedback_listener(self, callback: Callable[[FeedbackSample], None]) -> None:
        """Call ``callback(sample)`` (from the receiving thread, keep it short) for every feedback frame."""
        self._feedback_listeners.append(callback)
        self._want_frames()

    def remove_feedback_listener(self, callback: Callable[[FeedbackSample], None]) -> None:
        if callback in self._feedback_listeners:
            self._feedback_listeners.remove(callback)

    # --- receiving (called by backends) -------------------------------------------------------
    def _deliver(self, data: bytes) -> None:
        now = time.monotonic()
        try:
            frames = self._decoder.feed(data)
        except ProtocolError as exc:
            with contextlib.suppress(ControllerError):
                self._send_msg(Fault(FaultCode[exc.code], exc.message))
            self._link_down(f"controller sent a bad frame: {exc}")
            return
        urgent = False
        shape = (self.model.n, self.model.m)
        for frame in frames:
            exc = None
            if isinstance(frame.msg, Feedback) and frame.msg.lengths.shape != shape:
                got = frame.msg.lengths.shape
                exc = ProtocolError(FaultCode.BAD_PAYLOAD.name, f"FEEDBACK: {got[0]}x{got[1]} actuators, the "
                                    f"handshake agreed {shape[0]}x{shape[1]}")
            elif isinstance(frame.msg, Feedback) and frame.msg.ack_seq > self._seq:
                # an ack of a setpoint never sent: the tracking and ack checks would trust it
                exc = ProtocolError(FaultCode.BAD_PAYLOAD.name, f"FEEDBACK acknowledges #{frame.msg.ack_seq}, "
                                    f"but the last message sent was #{self._seq}")
            if exc is not None:
                with contextlib.suppress(ControllerError):
                    self._send_msg(Fault(FaultCode[exc.code], exc.message))
                self._link_down(f"controller sent a bad frame: {exc}")
                return
            self._on_message(frame.msg, frame.seq, frame.timestamp_ns, now)
            urgent |= isinstance(frame.msg, Fault)
        if urgent:
            self._notify()

    def _on_message(self, msg: Message, seq: int, ts: int, now: float) -> None:
        with self._cond:
            if isinstance(msg, Feedback):
                if msg.ack_seq > self._last_ack:
                    sent = self._sent_at.pop(msg.ack_seq, None)
                    if sent is not None:
                        self.latencies.append(now - sent)
                    for old in [s for s in self._sent_at if s < msg.ack_seq]:
                        del self._sent_at[old]
                    self._last_ack = msg.ack_seq
                self._latest = FeedbackSample(now, seq, ts, msg.ack_seq, msg.state, msg.lengths, msg.sections)
                for callback in list(self._feedback_listeners):
                    callback(self._latest)
            elif isinstance(msg, Hello):
                self.controller_hello = msg
            elif isinstance(msg, Fault) and self._fault is None:  # keep the first: it is the cause
                kind = WatchdogTimeout if msg.code == FaultCode.WATCHDOG else ControllerFault
                self._fault = kind(msg.code.name, msg.message)
            self._cond.notify_all()

    def _link_down(self, reason: str) -> None:
        with self._cond:
            if self._lost is None:
                self._lost = ConnectionLost(f"controller {self.url}: {reason}")
                self.lost_at = time.monotonic()
            self._cond.notify_all()
        self._notify()

    def _notify(self) -> None:
        for callback in list(self._listeners):
            callback()

    def _handshake(self) -> None:
        with self._cond:
            self.controller_hello = None
        m = self.model
        self._send_msg(Hello(self.robot.name, m.n, m.m, robot_hash=self.robot_hash))
        end = time.monotonic() + self.timeout
        with self._cond:
            while self.controller_hello is None:
                # another robot is a HandshakeError; a busy, closing or silent controller is a link
                # that did not come up (ConnectionLost): nothing is known of its robot
                if self._fault is not None:
                    kind = HandshakeError if self._fault.code == FaultCode.HANDSHAKE.name else ConnectionLost
                    raise kind(f"controller {self.url} refused the handshake: {self._fault.message}")
                if self._lost is not None:
                    raise ConnectionLost(f"controller {self.url}: link closed during the handshake: {self._lost}")
                left = end - time.monotonic()
                if left <= 0:
                    raise ConnectionLost(f"controller {self.url}: no handshake reply within {self.timeout} s")
                self._cond.wait(left)
            hello = self.controller_hello
        (rate_lo, rate_hi), (wd_lo, wd_hi) = CONTROLLER_RATE_HZ, CONTROLLER_WATCHDOG_S
        if not rate_lo <= hello.rate_hz <= rate_hi or not wd_lo <= hello.watchdog_s <= wd_hi:  # NaN fails too
            raise HandshakeError(
                f"controller {self.url} announced a control rate of {hello.rate_hz:g} Hz and a watchdog of "
                f"{hello.watchdog_s:g} s; trunkplan streams to a controller with a rate of {rate_lo:g}..{rate_hi:g} Hz "
                f"and a watchdog of {wd_lo:g}..{wd_hi:g} s (its stall checks are built on them)")
        if (hello.robot_hash, hello.n_sections, hello.n_actuators) != (self.robot_hash, m.n, m.m):
            raise HandshakeError(
                f"controller {self.url} drives {hello.robot!r} (robot hash {short_hash(hello.robot_hash)}, "
                f"{hello.n_sections}x{hello.n_actuators} actuators); this adapter is for {self.robot.name!r} "
                f"(robot hash {short_hash(self.robot_hash)}, {m.n}x{m.m})"
            )

    def receiver_threads(self) -> list[int]:
        """Native ids of the threads that deliver received bytes (for real-time priority)."""
        return []

    # --- backend hooks ------------------------------------------------------------------------
    @abstractmethod
    def _open(self) -> None:
        """Connect and start delivering received bytes to :meth:`_deliver`."""

    @abstractmethod
    def _send(self, data: bytes) -> None:
        """Write one frame's bytes; raise OSError when the link is broken."""

    @abstractmethod
    def _close(self) -> None:
        """Release the link; called once."""


#: URL scheme -> (module, class) of each backend: a static table, so nothing registers itself on
#: import and controller.py imports no backend (the backends import it). A backend module is
#: imported only when a URL names its scheme.
BACKENDS: dict[str, tuple[str, str]] = {
    "tcp": ("trunkplan.hardware.tcp", "TcpController"),
    "sim": ("trunkplan.hardware.inprocess", "InProcessController"),
}


def backend(scheme: str) -> type[Controller]:
    """The controller class of a URL scheme (``tcp``, ``sim``); KeyError when unknown."""
    module, name = BACKENDS[scheme]
    return getattr(importlib.import_module(module), name)


def _split(url: str) -> tuple[str, str]:
    scheme, sep, rest = url.partition("://")
    if not sep or scheme not in BACKENDS:
        schemes = " or ".join(sorted(f"{s}://..." for s in BACKENDS))
        raise ValueError(f"controller: expected {schemes}, got {url[:80]!r}")
    return scheme, rest


def check_url(url: str) -> None:
    """ValueError naming ``controller`` unless :func:`controller_from_url` takes ``url`` (no robot needed)."""
    scheme, rest = _split(url)
    backend(scheme).address(rest)


def controller_from_url(url: str, robot: Robot, **options) -> Controller:
    """A controller (not yet open) for ``tcp://HOST:PORT`` or ``sim://`` (in-process simulator)."""
    scheme, rest = _split(url)
    return backend(scheme).from_url(rest, robot, **options)


__all__ = ["BACKENDS", "Controller", "ControllerState", "FeedbackSample", "backend", "check_url",
           "controller_from_url"]
