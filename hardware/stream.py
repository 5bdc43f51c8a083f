"""Streaming mode of the adapter (live mode): setpoints at the control rate towards a target that
changes while the trunk moves.

:class:`Streamer` sends one setpoint per control period on a fixed deadline grid, as the
:class:`~hardware.executor.Executor` does, but instead of a whole trajectory fixed in advance it
follows a *target path* (postures, converted to actuator lengths) that :meth:`Streamer.set_path`
replaces at any time: the command moves along the path's polyline in actuator-length space at
most at the robot's actuator speed, so a new target never makes a jump. :meth:`Streamer.stop_here`
makes the measured posture the target (the trunk holds, still commanded, so the watchdog stays
quiet). Every ``log_every`` periods it records the measured posture with whatever ``on_log``
returns (the obstacles' positions).

Each :meth:`set_path` carries a tag; :attr:`Streamer.first_sent` maps a tag to the monotonic time
of the first setpoint sent after it arrived (reaction latency).

It supervises the controller as the executor does: no feedback within the feedback timeout (a
stalled controller), feedback that says ``FAULTED`` with no fault message, or setpoints that fresh
feedback does not acknowledge within the ack timeout (a controller that applies nothing) end the
stream with :attr:`Streamer.error` set, and the trunk is told to hold. A command that would break a
pressure, actuator-length or section limit is never sent: the trunk holds at the last valid one
(:attr:`Streamer.refused` counts them).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from .controller import Controller
from .errors import ControllerError, ControllerFault, LimitViolation, WatchdogTimeout
from .executor import stall_timeouts
from .protocol import ControllerState
from .realtime import lower_switch_interval, make_thread_realtime
from .tolerances import REALTIME_PRIORITY, SWITCH_INTERVAL

#: Controller watchdog faults a stream recovers from (re-handshake) before it gives up [-].
MAX_FAULTS = 3

#: Share of the actuator speed limit the streamer uses [-] (the rest absorbs rounding).
SPEED_SHARE = 0.9


class Streamer:
    """Stream setpoints towards a changing target path.

    controller : Controller — open
    rate_hz : control rate [Hz]
    log_every : record the measured posture every this many periods
    on_log : called with no arguments at each log row; its return value is stored as ``obstacles``
    realtime_priority : SCHED_FIFO priority of the streaming thread where the OS allows it (None: never)
    """

    def __init__(self, controller: Controller, rate_hz: float = 100.0, log_every: int = 4,
                 on_log: Callable[[], dict] | None = None, realtime_priority: int | None = REALTIME_PRIORITY) -> None:
        self.controller = controller
        self.model = controller.model
        self.rate_hz = float(rate_hz)
        self.log_every = int(log_every)
        self.on_log = on_log
        self.realtime_priority = realtime_priority
        self.log: list[dict] = []
        self.first_sent: dict[int, float] = {}
        self.sent = 0
        self.missed = 0
        self.error: str | None = None
        self.faults: list[str] = []  # controller watchdog faults recovered from
        self.refused = 0  # commands not sent because they would break a limit (the trunk held instead)
        self.last_refusal: str | None = None
        self._unacked: deque[tuple[int, float]] = deque()  # (seq, sent at) not yet acknowledged
        self.t0: float | None = None
        self._lock = threading.Lock()
        self._pending: tuple[np.ndarray, int] | None = None
        self._path: np.ndarray | None = None  # (k, n, m) lengths
        self._k = 0
        self._cmd: np.ndarray | None = None
        self._tag_waiting: list[int] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- control -----------------------------------------------------------------------------------
    def start(self, timeout: float = 1.0) -> None:
        """Take the measured posture as the first command and start streaming (raises ControllerError,
        and LimitViolation when the measured posture itself is outside the limits)."""
        self.fb_timeout, self.ack_timeout = stall_timeouts(self.rate_hz, self.controller.controller_hello)
        # fresh feedback only: the last words of a stalled controller are not where the trunk is
        fb = self.controller.wait_feedback(time.monotonic() - self.fb_timeout, timeout)
        if fb is None:
            raise ControllerError(f"no feedback from {self.controller.url} within {timeout} s")
        if fb.state == ControllerState.FAULTED and self.controller.fault is None:
            raise ControllerError(f"{self.controller.url} reports FAULTED")
        self._check_command(fb.lengths, "measured posture")
        self._cmd = fb.lengths.copy()
        self._path = self._cmd[None].copy()
        self.t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="live-streamer", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with contextlib.suppress(ControllerError):
            self.controller.hold()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def set_path(self, sections: np.ndarray, tag: int) -> None:
        """Follow the postures (k, n, 3) from the current command on; raises LimitViolation (not taken)."""
        sections = np.asarray(sections, dtype=float)
        self.model.check_sections(sections, "live target")
        lengths = self.model.lengths_from_sections(sections)
        self.model.check_lengths(lengths, "live target")
        self.model.check_pressures(self.model.pressures_from_lengths(lengths), "live target")
        with self._lock:
            self._pending = (lengths, tag)

    def keep(self, tag: int) -> None:
        """The target stands (a replan decided to stay); the next setpoint answers ``tag``."""
        with self._lock:
            self._tag_waiting.append(tag)

    def stop_here(self, tag: int) -> None:
        """Make the measured posture the target: the trunk holds where it is."""
        fb = self.controller.latest_feedback()
        if fb is None:
            return
        with self._lock:
            self._pending = (fb.lengths[None].copy(), tag)

    def settled(self, tol: float = 0.002) -> bool:
        """The command is at the end of its path and the measured lengths are within ``tol`` [m] of it."""
        fb = self.controller.latest_feedback()
        with self._lock:
            at_end = self._pending is None and self._path is not None and self._k >= len(self._path) - 1 \
                and np.allclose(self._cmd, self._path[-1], atol=1e-9)
            cmd = None if self._cmd is None else self._cmd.copy()
        return bool(at_end and fb is not None and cmd is not None and np.max(np.abs(fb.lengths - cmd)) <= tol)

    # -- the loop ----------------------------------------------------------------------------------
    def _check_command(self, lengths: np.ndarray, label: str) -> None:
        """LimitViolation when actuator lengths (n, m) break a length, pressure or section limit
        (curvature is not convex in lengths: a point between two valid ones can break it)."""
        m = self.model
        m.check_lengths(lengths, label)
        m.check_pressures(m.pressures_from_lengths(lengths), label)
        m.check_sections(m.sections_from_lengths(lengths[None]), label)

    def _supervise(self, now: float) -> str | None:
        """Why the stream must end (the controller stalled, reports FAULTED without a fault message,
        or applies nothing), or None."""
        ctl = self.controller
        fb = ctl.latest_feedback()
        if fb is None or now - fb.received > self.fb_timeout:
            age = "never" if fb is None else f"{(now - fb.received) * 1e3:.0f} ms ago"
            return (f"no feedback from {ctl.url} (last {age}, timeout {self.fb_timeout * 1e3:.0f} ms): "
                    "controller stalled")
        if fb.state == ControllerState.FAULTED and ctl.fault is None:  # a fault message would come first
            return f"{ctl.url} reports FAULTED"
        unacked = self._unacked
        while unacked and unacked[0][0] <= fb.ack_seq:
            unacked.popleft()
        if unacked and fb.received > unacked[0][1] + self.ack_timeout:
            return (f"{ctl.url} sends feedback but applies no setpoint (setpoint #{unacked[0][0]} unacknowledged "
                    f"{(fb.received - unacked[0][1]) * 1e3:.0f} ms later; timeout {self.ack_timeout * 1e3:.0f} ms)")
        return None

    def _advance(self, step: float) -> None:
        """Move the command along the path by at most ``step`` [m] per actuator this period."""
        with self._lock:
            if self._pending is not None:
                lengths, tag = self._pending
                self._pending = None
                # a path planned from the measured posture starts behind the command (actuator lag):
                # head for the point after the one nearest the command instead of walking back
                near = np.abs(lengths - self._cmd[None]).reshape(len(lengths), -1).max(axis=1)
                self._path, self._k = lengths, min(int(np.argmin(near)) + 1, len(lengths) - 1)
                self._tag_waiting.append(tag)
            left = step
            while left > 0 and self._k < len(self._path):
                d = self._path[self._k] - self._cmd
                far = float(np.max(np.abs(d)))
                if far <= left:
                    self._cmd = self._path[self._k].copy()
                    left -= far
                    if self._k < len(self._path) - 1:
                        self._k += 1
                    else:
                        break
                else:
                    self._cmd = self._cmd + d * (left / far)
                    left = 0.0

    def _recover(self) -> bool:
        """Handshake again after a controller fault (a few tries: replies to setpoints sent while
        it held may still arrive) and take the measured posture as the command."""
        ctl = self.controller
        for _ in range(5):
            time.sleep(0.02)
            try:
                ctl.reset()
                fb = ctl.wait_feedback(time.monotonic(), 0.5)
            except ControllerError:
                continue
            if fb is not None and ctl.fault is None:
                with self._lock:
                    self._cmd = fb.lengths.copy()
                self._unacked.clear()  # setpoints sent while it held are never applied
                return True
        return False

    def _run(self) -> None:
        ctl, period = self.controller, 1.0 / self.rate_hz
        step = self.model.speed * SPEED_SHARE * period
        restore = lower_switch_interval(SWITCH_INTERVAL)
        make_thread_realtime(self.realtime_priority)
        next_t = time.monotonic()
        i = 0
        try:
            while not self._stop.is_set():
                why = self._supervise(time.monotonic())
                if why is not None:
                    self.error = why
                    return
                before = self._cmd
                self._advance(step)
                try:
                    self._check_command(self._cmd, "live setpoint")
                except LimitViolation as exc:  # hold at the last valid command; the planner replans
                    with self._lock:
                        self._cmd, self._path, self._k = before, before[None].copy(), 0
                    self.refused += 1
                    self.last_refusal = str(exc)
                try:
                    seq = ctl.send_setpoint(self.model.pressures_from_lengths(self._cmd))
                except ControllerFault as exc:
                    # a watchdog fault: the controller held after a gap in the setpoints (a starved
                    # machine); FAULTED: a stale reply from before the last recovery. Say so, handshake
                    # again and carry on from where the trunk is, at most MAX_FAULTS times.
                    stale = getattr(exc, "code", "") == "FAULTED" and bool(self.faults)
                    if not (isinstance(exc, WatchdogTimeout) or stale):
                        self.error = str(exc)
                        return
                    if not stale:
                        self.faults.append(str(exc))
                    if len(self.faults) > MAX_FAULTS or not self._recover():
                        self.error = str(exc)
                        return
                    next_t = time.monotonic()
                    continue
                except (ControllerError, LimitViolation) as exc:
                    self.error = str(exc)
                    return
                now = time.monotonic()
                self._unacked.append((seq, now))
                self.sent += 1
                with self._lock:
                    for tag in self._tag_waiting:
                        self.first_sent.setdefault(tag, now)
                    self._tag_waiting.clear()
                if i % self.log_every == 0:
                    fb = ctl.latest_feedback()
                    if fb is not None:
                        obstacles = self.on_log() if self.on_log is not None else {}
                        self.log.append({"t": now - self.t0,
                                         "sections": [{"s": float(a), "kappa": float(b), "phi": float(c)}
                                                      for a, b, c in fb.sections],
                                         "obstacles": obstacles})
                i += 1
                next_t += period
                wait = next_t - time.monotonic()
                if wait < 0:
                    skipped = int(-wait / period) + 1
                    self.missed += skipped
                    next_t += skipped * period
                    wait = next_t - time.monotonic()
                if wait > 0:
                    self._stop.wait(wait)
        finally:
            restore()
