"""In-process backend ``sim://``: a :class:`SimCore` ticking in a thread, no socket.

Bytes still go through the wire protocol both ways, so this backend exercises the same
encoding, checks and state machine as ``tcp://``; it only skips the kernel. Useful where a
port is unwelcome (unit tests, the service's default), and it can fail on purpose: :meth:`kill`
drops the link as a dead controller would, :meth:`stall` freezes it as a hung one would.
"""

from __future__ import annotations

import threading
import time

from trunkplan.kinematics import Robot

from .controller import Controller
from .realtime import make_thread_realtime
from .simcore import SimCore


class InProcessController(Controller):
    """A simulated controller in this process.

    start, core options : see :class:`SimCore` (``rate_hz``, ``watchdog_s``, ``tau``)
    realtime_priority : int, optional — SCHED_FIFO for the simulator's thread where allowed
    """

    scheme = "sim"

    def __init__(self, robot: Robot, start=None, *, timeout: float = 2.0, realtime_priority: int | None = None,
                 **core_options) -> None:
        super().__init__(robot, timeout=timeout)
        self.realtime_priority = realtime_priority
        self.core = SimCore(robot, start, **core_options)
        self._stop = threading.Event()
        self._stalled = threading.Event()
        self._dead = False
        self._ticker: threading.Thread | None = None
        # Frames get their sequence numbers inside the core; two threads (ticker, sender) hand them
        # over, so creating and delivering must be one step or the adapter sees them out of order.
        self._order_lock = threading.RLock()

    @classmethod
    def from_url(cls, rest: str, robot: Robot, **kw) -> InProcessController:
        cls.address(rest)
        return cls(robot, **kw)

    @staticmethod
    def address(rest: str) -> None:
        """``sim://`` takes no address: ValueError naming ``controller`` for one."""
        if rest:
            raise ValueError(f"controller: sim:// takes no address, got sim://{rest[:80]}")

    def _open(self) -> None:
        self.core.connect()
        self._ticker = threading.Thread(target=self._tick_loop, name="sim-ticker", daemon=True)
        self._ticker.start()

    def _tick_loop(self) -> None:
        make_thread_realtime(self.realtime_priority)
        period = 1.0 / self.core.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            if not self._stalled.is_set():
                with self._order_lock:
                    for data in self.core.tick(time.monotonic()):
                        self._deliver(data)
            next_t += period
            now = time.monotonic()
            next_t = max(next_t, now)
            self._stop.wait(next_t - now)

    def _send(self, data: bytes) -> None:
        if self._dead:
            raise BrokenPipeError("simulated controller is gone")
        if self._stalled.is_set():
            return  # a hung controller reads nothing
        with self._order_lock:
            replies, close = self.core.receive(data, time.monotonic())
            for r in replies:
                self._deliver(r)
        if close:
            self._drop("controller closed the connection")

    def _drop(self, reason: str) -> None:
        self._link_down(reason)  # first, so a concurrent send reports this reason, not its own failure
        self._dead = True
        self._stop.set()
        self.core.disconnect()

    def kill(self) -> None:
        """Fault injection: the controller vanishes (as a killed process does)."""
        self._drop("connection reset by the controller")

    def stall(self) -> None:
        """Fault injection: the controller stops reading and sending, the link stays up."""
        self._stalled.set()

    def _close(self) -> None:
        self._stop.set()
        if self._ticker is not None and self._ticker is not threading.current_thread():
            self._ticker.join(timeout=1.0)
        if not self._dead:
            self._dead = True
            self.core.disconnect()
