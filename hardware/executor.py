"""Stream a time-parameterized trajectory to a controller and watch it being followed.

:class:`Executor` samples the trajectory's actuator lengths at ``rate_hz``, refuses it whole
when any setpoint would break a limit, checks the start posture, then sends one setpoint per
control period on a fixed deadline grid (late periods are skipped, never bunched, so timing
does not drift and nothing stale is sent), reads feedback, and ends with a status and code:

========== ======================== =====================================================
status     code                     when
========== ======================== =====================================================
SUCCEEDED  OK                       every setpoint sent and the final posture reached
FAILED     INVALID_TRAJECTORY       the trajectory does not fit the robot
FAILED     LIMIT_VIOLATION          a setpoint would break a limit; nothing was sent
FAILED     START_STATE_MISMATCH     the controller is not at the first waypoint
FAILED     PATH_TOLERANCE_VIOLATED  feedback strayed from the setpoints
FAILED     TIMED_OUT                duration monitor: longer than expected × 1.2 + 0.5 s
FAILED     COMMUNICATION_FAILURE    link lost, or no feedback (controller stalled)
FAILED     CONTROLLER_FAULT         the controller reported a fault (watchdog, limit, ...)
FAILED     HANDSHAKE_FAILED         (callers opening a controller) it drives another robot
FAILED     ROBOT_MISMATCH           the plan is for another robot (robot hash) than the controller's
FAILED     INTERNAL_ERROR           a bug in trunkplan; the controller was told to hold
CANCELED   CANCELED                 :meth:`Executor.cancel`; the controller holds
========== ======================== =====================================================
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from enum import StrEnum

import numpy as np
from trunkplan.formats import InputError, PlanResult, short_hash
from trunkplan.kinematics import Section, forward

from .controller import Controller, FeedbackSample
from .errors import ConnectionLost, ControllerError, ControllerFault, LimitViolation
from .model import OctArmModel
from .protocol import ControllerState
from .realtime import lower_switch_interval, realtime_priority, short_collections
from .tolerances import (
    ACK_TIMEOUT_MIN,
    DURATION_MARGIN,
    DURATION_SCALE,
    FEEDBACK_TIMEOUT_MIN,
    FEEDBACK_TIMEOUT_PERIODS,
    GOAL_TOLERANCE,
    PATH_TOLERANCE,
    REALTIME_PRIORITY,
    SPIN,
    START_POSITION_TOLERANCE,
    START_TOLERANCE,
    SWITCH_INTERVAL,
)
from .trajectory import (
    Setpoints,
    TooManySetpoints,
    Trajectory,
    sample_setpoints,
    trajectory_from_plan,
    trajectory_from_waypoints,
)

log = logging.getLogger(__name__)


class Status(StrEnum):
    PENDING = "PENDING"
    RUNNING = "RUNNING"
    SUCCEEDED = "SUCCEEDED"
    FAILED = "FAILED"
    CANCELED = "CANCELED"


class Code(StrEnum):
    OK = "OK"
    CANCELED = "CANCELED"
    INVALID_TRAJECTORY = "INVALID_TRAJECTORY"
    LIMIT_VIOLATION = "LIMIT_VIOLATION"
    START_STATE_MISMATCH = "START_STATE_MISMATCH"
    PATH_TOLERANCE_VIOLATED = "PATH_TOLERANCE_VIOLATED"
    TIMED_OUT = "TIMED_OUT"
    COMMUNICATION_FAILURE = "COMMUNICATION_FAILURE"
    CONTROLLER_FAULT = "CONTROLLER_FAULT"
    HANDSHAKE_FAILED = "HANDSHAKE_FAILED"
    ROBOT_MISMATCH = "ROBOT_MISMATCH"
    INTERNAL_ERROR = "INTERNAL_ERROR"


def rate_problem(rate_hz, hello) -> str | None:
    """Why setpoints at ``rate_hz`` cannot stream to a controller whose handshake was ``hello``
    (None: they can; ``hello`` None: the watchdog is not known yet and not checked)."""
    if not (isinstance(rate_hz, int | float) and 1.0 <= rate_hz <= 2000.0):
        return f"rate_hz: expected 1..2000 Hz, got {rate_hz!r}"
    watchdog = float(getattr(hello, "watchdog_s", 0.0) or 0.0)
    if watchdog > 0 and 1.0 / rate_hz > watchdog / 2:  # it would fault WATCHDOG at the first late setpoint
        return (f"rate_hz: {rate_hz:g} Hz sends a setpoint every {1e3 / rate_hz:.0f} ms, and the controller's "
                f"watchdog is {watchdog * 1e3:.0f} ms: at least {math.ceil(2 / watchdog)} Hz")
    return None


def start_mismatch(model: OctArmModel, fb: FeedbackSample, lengths: np.ndarray, sections: np.ndarray, what: str,
                   length_tolerance: float = START_TOLERANCE,
                   position_tolerance: float = START_POSITION_TOLERANCE) -> str | None:
    """Why the measured posture ``fb`` is not at ``what`` (actuator ``lengths`` (n, m), ``sections``
    (n, 3)), or None: every actuator length within ``length_tolerance`` and every section end
    within ``position_tolerance`` [m]. NaN-safe: only a measured match passes."""
    err = np.abs(fb.lengths - lengths)
    i, j = np.unravel_index(int(np.argmax(np.nan_to_num(err, nan=np.inf))), err.shape)
    if not err[i, j] <= length_tolerance:
        return (f"controller posture is {err[i, j] * 1e3:.1f} mm from {what} at {model._actuator_name(i, j)} "
                f"(start tolerance {length_tolerance * 1e3:.1f} mm)")
    dead = model.robot.dead_lengths
    ends = [forward([Section(*map(float, q)) for q in np.asarray(x, dtype=float)], dead).boundaries
            for x in (fb.sections, sections)]
    gap = np.linalg.norm(ends[0] - ends[1], axis=1)
    k = int(np.argmax(np.nan_to_num(gap, nan=np.inf)))
    if not gap[k] <= position_tolerance:
        where = "the tip" if k == len(gap) - 1 else f"the end of section {k + 1}"
        return (f"controller posture is {gap[k] * 1e3:.1f} mm from {what} at {where} (start position tolerance "
                f"{position_tolerance * 1e3:.1f} mm; its actuator lengths are within {err.max() * 1e3:.1f} mm)")
    return None


def stall_timeouts(rate_hz: float, hello, feedback_timeout: float | None = None) -> tuple[float, float]:
    """(feedback timeout, ack timeout) [s] of a stream at ``rate_hz`` to a controller whose
    handshake was ``hello``: no feedback for the first means the controller stalled; a setpoint
    not acknowledged by feedback received the second after it was sent means it applies nothing.
    ``feedback_timeout`` overrides the first (ExecutionConfig.feedback_timeout)."""
    fb_period = 1.0 / hello.rate_hz if hello is not None and hello.rate_hz > 0 else 0.0
    fb_timeout = feedback_timeout or max(FEEDBACK_TIMEOUT_PERIODS / rate_hz, 3 * fb_period, FEEDBACK_TIMEOUT_MIN)
    return fb_timeout, max(ACK_TIMEOUT_MIN, 5 * fb_timeout)


@dataclass(frozen=True)
class ExecutionConfig:
    """Tolerances and timing of an execution (defaults in :mod:`hardware.tolerances`).

    start_tolerance, path_tolerance, goal_tolerance : float — max actuator length error [m]
    start_position_tolerance : float — max distance of a section end (the tip among them) from the
        first waypoint's at the start [m]
    duration_scale, duration_margin : abort after expected × scale + margin [s]
    feedback_timeout : float or None — no feedback this long is a stall [s]; None: the larger
        of 10 control periods, 3 controller feedback periods and 200 ms
    start_feedback_timeout : float — wait this long for the first feedback [s]
    progress_interval : float — time between progress events [s]
    spin : float — poll (instead of sleep) this long before each deadline [s]; at most period / 4
    switch_interval : float or None — Python thread switch interval while streaming [s]
        (see :data:`hardware.tolerances.SWITCH_INTERVAL`); None leaves the interpreter's setting alone
    realtime_priority : int or None — run the streaming thread under SCHED_FIFO at this priority
        (1..99) where the OS allows it (Linux, root or CAP_SYS_NICE), else carry on at normal
        priority and say so in ``timing.realtime`` (see :data:`hardware.tolerances.REALTIME_PRIORITY`);
        None: never try
    """

    start_tolerance: float = START_TOLERANCE
    start_position_tolerance: float = START_POSITION_TOLERANCE
    path_tolerance: float = PATH_TOLERANCE
    goal_tolerance: float = GOAL_TOLERANCE
    duration_scale: float = DURATION_SCALE
    duration_margin: float = DURATION_MARGIN
    feedback_timeout: float | None = None
    start_feedback_timeout: float = 0.5
    progress_interval: float = 0.05
    spin: float = SPIN
    switch_interval: float | None = SWITCH_INTERVAL
    realtime_priority: int | None = REALTIME_PRIORITY


@dataclass
class ExecutionRecord:
    """The outcome of one execution (also the ``--json`` output of ``trunkplan execute``)."""

    status: Status = Status.PENDING
    code: Code | None = None
    detail: str = ""
    rate_hz: float = 0.0
    setpoints_sent: int = 0
    setpoints_planned: int = 0
    max_tracking_error: float = 0.0
    final_error: float | None = None
    expected_duration: float = 0.0
    duration: float = 0.0
    missed_deadlines: int = 0
    controller: str = ""
    timing: dict = field(default_factory=dict)
    send_times: list[float] = field(default_factory=list, repr=False)
    #: each send's time after its slot on the deadline grid (t0 + slot / rate) [s]
    send_lateness: list[float] = field(default_factory=list, repr=False)

    def to_dict(self) -> dict:
        d = asdict(self)
        del d["send_times"], d["send_lateness"]
        # from the copy, not read again: another thread may end the execution meanwhile (its status
        # is written last, so a copy with the final status has its code and detail too)
        d["status"] = str(d["status"])
        d["code"] = None if d["code"] is None else str(d["code"])
        return d


class _Stop(Exception):
    """Internal: end the execution with this status, code and detail."""

    def __init__(self, status: Status, code: Code, detail: str) -> None:
        super().__init__(detail)
        self.status, self.code, self.detail = status, code, detail


Event = Mapping[str, object]


class Executor:
    """Runs trajectories on one controller, one at a time.

    controller : Controller — open
    model : OctArmModel, optional — default the controller's
    config : ExecutionConfig, optional

    recorder : callable, optional — ``recorder(kind, t, sections, lengths, pressures,
        tracking_error, seq)`` is called for every setpoint sent (``kind="setpoint"``, from the
        streaming thread) and every feedback frame received while streaming (``"feedback"``, from
        the controller's receiving thread); ``t`` is seconds since streaming started, the arrays
        are numpy (sections (n, 3), lengths (n, m) or flat, pressures [kPa] or None). It must not
        block (the service's queues a row for the execution log); its errors are logged, never raised.

    :meth:`execute` blocks; :meth:`start` runs it in a thread. Events passed to ``on_event``
    (from the executing thread; keep the callback short) are dicts with ``type`` one of
    ``status`` (status, code, detail), ``progress`` (t, fraction, setpoints_sent, tracking_error)
    and ``final`` (record).
    """

    def __init__(self, controller: Controller, model: OctArmModel | None = None,
                 config: ExecutionConfig | None = None, recorder: Callable[..., None] | None = None) -> None:
        self.controller = controller
        self.recorder = recorder
        self._commanded: dict[int, int] = {}
        self._sp_lengths: np.ndarray | None = None
        self._sp_sections: np.ndarray | None = None
        self.model = model or controller.model
        self.config = config or ExecutionConfig()
        self.record = ExecutionRecord()
        self.setpoints: Setpoints | None = None  # what it streams, once the trajectory passed its checks
        self._cancel = threading.Event()
        self._cancel_reason: str | None = None
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._done = threading.Event()
        self._on_event: Callable[[Event], None] | None = None
        self._t0: float | None = None
        self._latency_mark = 0
        self._realtime: bool | None = None

    @property
    def status(self) -> Status:
        return self.record.status

    # --- public API ---------------------------------------------------------------------------
    def start(self, trajectory, rate_hz: float = 100.0, on_event: Callable[[Event], None] | None = None
              ) -> threading.Thread:
        """Run :meth:`execute` in a daemon thread; returns it."""
        self._thread = threading.Thread(target=self.execute, args=(trajectory, rate_hz, on_event),
                                        name="executor", daemon=True)
        self._thread.start()
        return self._thread

    def cancel(self, reason: str | None = None) -> None:
        """Stop within one control period; the controller is told to hold. ``reason`` (e.g. "the
        service is stopping: SIGTERM") goes into the record's detail. Safe from a signal handler."""
        if reason and not self._cancel.is_set():
            self._cancel_reason = reason
        self._cancel.set()
        self._wake.set()

    @property
    def done(self) -> bool:
        """Whether the execution has ended (its record is final)."""
        return self._done.is_set()

    def wait(self, timeout: float | None = None) -> ExecutionRecord:
        """Block until the execution ends (or ``timeout``); returns the record."""
        self._done.wait(timeout)
        return self.record

    def execute(self, trajectory: Trajectory | Sequence[Mapping], rate_hz: float = 100.0,
                on_event: Callable[[Event], None] | None = None) -> ExecutionRecord:
        """Stream ``trajectory`` at ``rate_hz``; returns the final :class:`ExecutionRecord`."""
        if self.record.status != Status.PENDING:
            raise RuntimeError("executor: one execution per Executor; make a new one")
        self._on_event = on_event
        rec = self.record
        rec.rate_hz = float(rate_hz) if isinstance(rate_hz, int | float) else 0.0
        rec.controller = self.controller.url
        self.controller.add_listener(self._wake.set)
        self._latency_mark = len(self.controller.latencies)
        restore = lower_switch_interval(self.config.switch_interval)
        try:
            # Real-time priority until the final event is out: dropping it first would let a busy
            # machine delay the report of a failure by a scheduler slice or more.
            with (short_collections(),
                  realtime_priority(self.config.realtime_priority, self.controller.receiver_threads()) as rt):
                self._realtime = rt
                self._run(trajectory, rate_hz)
        finally:
            self.controller.remove_listener(self._wake.set)
            restore()
        return rec

    def _run(self, trajectory, rate_hz: float) -> None:
        try:
            times, lengths, pressures = self._prepare(trajectory, rate_hz)
            self._check_start(lengths[0])
            self._set_status(Status.RUNNING, None, "streaming")
            self._stream(times, lengths, pressures, rate_hz)
            self._finish(Status.SUCCEEDED, Code.OK, "trajectory executed")
        except _Stop as stop:
            if stop.code not in (Code.INVALID_TRAJECTORY, Code.LIMIT_VIOLATION):  # those sent nothing
                self._hold()
            self._finish(stop.status, stop.code, stop.detail)
        except Exception as exc:  # never leave a trunk moving because of a bug here
            log.exception("executor: unexpected error")
            self._hold()
            self._finish(Status.FAILED, Code.INTERNAL_ERROR, f"internal error: {exc!r}")

    # --- phases -------------------------------------------------------------------------------
    def _prepare(self, trajectory, rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample and check everything before anything moves."""
        why = rate_problem(rate_hz, getattr(self.controller, "controller_hello", None))
        if why is not None:
            raise _Stop(Status.FAILED, Code.INVALID_TRAJECTORY, why)
        try:
            if isinstance(trajectory, PlanResult):
                traj = trajectory_from_plan(trajectory)
            elif isinstance(trajectory, Trajectory):
                traj = trajectory
            else:
                traj = trajectory_from_waypoints(trajectory)
        except InputError as exc:
            raise _Stop(Status.FAILED, Code.INVALID_TRAJECTORY, str(exc)) from exc
        self._check_robot(traj)
        m = self.model
        if traj.sections.shape[1] != m.n:
            raise _Stop(Status.FAILED, Code.INVALID_TRAJECTORY,
                        f"trajectory: waypoints have {traj.sections.shape[1]} sections, robot "
                        f"{m.robot.name!r} has {m.n}")
        try:
            m.check_sections(traj.sections, "waypoint")
            wp_lengths = m.lengths_from_sections(traj.sections)
            m.check_lengths(wp_lengths, "waypoint")
            m.check_pressures(m.pressures_from_lengths(wp_lengths), "waypoint")
            m.check_speeds(traj.t, wp_lengths, "waypoint")
            sp = sample_setpoints(m, traj, rate_hz)
            # Interpolated setpoints stay inside convex length and pressure limits; curvature is
            # not convex in lengths, so check what will actually be sent.
            sp_sections = m.sections_from_lengths(sp.lengths)
            m.check_sections(sp_sections, "setpoint")
        except TooManySetpoints as exc:
            raise _Stop(Status.FAILED, Code.INVALID_TRAJECTORY, str(exc)) from exc
        except (LimitViolation, ValueError) as exc:
            raise _Stop(Status.FAILED, Code.LIMIT_VIOLATION, f"refused before start: {exc}") from exc
        self.setpoints = sp
        self._sp_sections = sp_sections
        self.record.expected_duration = traj.duration
        self.record.setpoints_planned = len(sp)
        return sp.t, sp.lengths, sp.pressures

    def _check_robot(self, traj: Trajectory) -> None:
        """A plan's trajectory runs only on the robot it was planned for (same robot hash)."""
        if traj.robot_hash is None:
            return
        ctl = self.controller
        hello = ctl.controller_hello
        theirs = hello.robot_hash if hello is not None else ctl.robot_hash
        name = hello.robot if hello is not None else ctl.robot.name
        if traj.robot_hash != theirs:
            raise _Stop(Status.FAILED, Code.ROBOT_MISMATCH,
                        f"the plan is for robot {traj.robot_name!r} (robot hash {short_hash(traj.robot_hash)}), "
                        f"the controller {ctl.url} drives {name!r} (robot hash {short_hash(theirs)})")

    def _check_start(self, first: np.ndarray) -> None:
        ctl = self.controller
        try:
            if ctl.fault is not None:  # a fault of an earlier execution: the controller holds; start over
                ctl.reset()
            fb = ctl.wait_feedback(time.monotonic(), self.config.start_feedback_timeout)
        except ControllerError as exc:
            raise _Stop(Status.FAILED, Code.COMMUNICATION_FAILURE, str(exc)) from exc
        if fb is None:
            raise _Stop(Status.FAILED, Code.COMMUNICATION_FAILURE,
                        f"no feedback from {ctl.url} within {self.config.start_feedback_timeout} s")
        why = start_mismatch(self.model, fb, first, self._sp_sections[0], "the first waypoint",
                             self.config.start_tolerance, self.config.start_position_tolerance)
        if why is not None:
            raise _Stop(Status.FAILED, Code.START_STATE_MISMATCH, why)

    def _stream(self, times: np.ndarray, lengths: np.ndarray, pressures: np.ndarray, rate_hz: float) -> None:
        ctl, cfg, rec = self.controller, self.config, self.record
        period = 1.0 / rate_hz
        spin = min(cfg.spin, period / 4)
        fb_timeout, ack_timeout = stall_timeouts(rate_hz, ctl.controller_hello, cfg.feedback_timeout)
        limit = rec.expected_duration * cfg.duration_scale + cfg.duration_margin
        last = len(times) - 1
        commanded: dict[int, int] = self._commanded  # seq -> sample index, for tracking error
        final_seq: int | None = None
        next_progress = 0.0
        t0 = self._t0 = time.monotonic()
        k = 0
        recorder = self.recorder
        if recorder is not None:
            self._sp_lengths = lengths
            ctl.add_feedback_listener(self._record_feedback)
        try:
            self._stream_loop(times, lengths, pressures, period, spin, fb_timeout, ack_timeout, limit, last, commanded,
                              final_seq, next_progress, t0, k, recorder)
        finally:
            if recorder is not None:
                ctl.remove_feedback_listener(self._record_feedback)

    def _stream_loop(self, times, lengths, pressures, period, spin, fb_timeout, ack_timeout, limit, last, commanded,
                     final_seq, next_progress, t0, k, recorder) -> None:
        ctl, cfg, rec = self.controller, self.config, self.record
        unacked: deque[tuple[int, float]] = deque()  # (seq, sent at) not yet acknowledged, oldest first
        before = time.monotonic()
        while True:
            # Supervise before waiting, so the deadline itself only costs a send.
            now = time.monotonic()
            gap, before = now - before, now
            fb = ctl.latest_feedback()
            if fb is None or now - fb.received > fb_timeout:
                age = "never" if fb is None else f"{(now - fb.received) * 1e3:.0f} ms ago"
                # this loop itself not running for longer (the process paused or starved: its feedback
                # reader did not run either) is said: the controller may well have been fine
                why = (f"this process did not run for {gap * 1e3:.0f} ms (paused or starved), and neither "
                       "did its feedback reader" if gap > fb_timeout else "controller stalled")
                raise _Stop(Status.FAILED, Code.COMMUNICATION_FAILURE,
                            f"no feedback from {ctl.url} (last {age}, timeout {fb_timeout * 1e3:.0f} ms): {why}")
            while unacked and unacked[0][0] <= fb.ack_seq:  # applied (an ack covers every earlier seq)
                unacked.popleft()
            if unacked and fb.received > unacked[0][1] + ack_timeout:  # fresh feedback, and it still has not
                waited = (fb.received - unacked[0][1]) * 1e3
                raise _Stop(Status.FAILED, Code.COMMUNICATION_FAILURE,
                            f"{ctl.url} sends feedback but applies no setpoint (setpoint #{unacked[0][0]} sent "
                            f"{waited:.0f} ms before that feedback, which acknowledges "
                            f"{'none' if not fb.ack_seq else f'#{fb.ack_seq}'}; timeout {ack_timeout * 1e3:.0f} ms)")
            if fb.state == ControllerState.FAULTED:
                self._raise_link_failures()  # the FAULT message's own code and text, when one came
                raise _Stop(Status.FAILED, Code.CONTROLLER_FAULT, f"{ctl.url} reports FAULTED")
            error = self._tracking_error(fb, commanded, lengths)
            if error is not None:
                rec.max_tracking_error = max(rec.max_tracking_error, error)
                if not error <= cfg.path_tolerance:
                    raise _Stop(Status.FAILED, Code.PATH_TOLERANCE_VIOLATED,
                                f"tracking error {error * 1e3:.1f} mm above {cfg.path_tolerance * 1e3:.1f} mm "
                                f"at t = {now - t0:.3f} s")
            if now - t0 > limit:
                raise _Stop(Status.FAILED, Code.TIMED_OUT,
                            f"running {now - t0:.2f} s, over the limit {limit:.2f} s (expected "
                            f"{rec.expected_duration:.2f} s × {cfg.duration_scale} + {cfg.duration_margin} s)")
            if final_seq is not None and fb.ack_seq >= final_seq:
                rec.final_error = float(np.max(np.abs(fb.lengths - lengths[last])))
                if rec.final_error <= cfg.goal_tolerance:
                    self._hold()
                    return
            if now >= next_progress and k:
                next_progress = now + cfg.progress_interval
                idx = min(k - 1, last)
                self._emit({"type": "progress", "t": float(times[idx] - times[0]),
                            "fraction": float(idx / last) if last else 1.0,
                            "setpoints_sent": rec.setpoints_sent, "tracking_error": error})

            deadline = t0 + k * period
            while self._wait_until(deadline, spin):  # woken early: a fault or link loss ends it now
                self._raise_link_failures()
            now = time.monotonic()
            if self._cancel.is_set():
                why = f" ({self._cancel_reason})" if self._cancel_reason else ""
                raise _Stop(Status.CANCELED, Code.CANCELED, f"canceled at t = {now - t0:.3f} s{why}")
            self._raise_link_failures()
            late = int((now - deadline) / period)
            if late:  # missed whole periods: skip them (sending their setpoints now would be stale)
                k += late
                rec.missed_deadlines += late
            idx = min(k, last)
            try:
                seq = ctl.send_setpoint(pressures[idx])
            except ControllerError as exc:
                self._raise_link_failures()
                raise _Stop(Status.FAILED, Code.COMMUNICATION_FAILURE, str(exc)) from exc
            sent = time.monotonic()
            rec.send_times.append(sent)
            rec.send_lateness.append(sent - (t0 + k * period))
            rec.setpoints_sent += 1
            commanded[seq] = idx
            unacked.append((seq, sent))
            if recorder is not None:
                self._record("setpoint", sent - t0, self._sp_sections[idx], lengths[idx], pressures[idx], None, seq)
            if idx == last and final_seq is None:
                final_seq = seq
            k += 1

    # --- helpers ------------------------------------------------------------------------------
    def _record(self, *row) -> None:
        try:
            self.recorder(*row)
        except Exception:  # the log must never stop a moving trunk
            log.exception("executor: recorder failed")

    def _record_feedback(self, fb: FeedbackSample) -> None:
        """Controller feedback listener (receiving thread): one log row per frame."""
        t0, lengths = self._t0, self._sp_lengths
        if t0 is None or lengths is None:
            return
        try:
            idx = self._commanded.get(fb.ack_seq)
            err = None if idx is None else float(np.max(np.abs(fb.lengths - lengths[idx])))
            self.recorder("feedback", fb.received - t0, fb.sections, fb.lengths, None, err, fb.seq)
        except Exception:  # never break the receiving thread
            log.exception("executor: recorder failed")

    def _wait_until(self, deadline: float, spin: float) -> bool:
        """Sleep until ``deadline`` (monotonic s); True when woken early by a listener.

        The OS wakes a sleeping thread up to a millisecond late on a busy machine, so the
        last ``spin`` seconds are spent polling (yielding the GIL), which keeps send jitter
        to tens of microseconds. Cancel and link loss end the wait at once.
        """
        remaining = deadline - spin - time.monotonic()
        if remaining > 0 and self._wake.wait(remaining):
            self._wake.clear()
            return not self._cancel.is_set()
        while time.monotonic() < deadline and not self._cancel.is_set():
            time.sleep(0)
        return False

    def _raise_link_failures(self) -> None:
        try:
            self.controller.raise_if_failed()
        except ConnectionLost as exc:
            raise _Stop(Status.FAILED, Code.COMMUNICATION_FAILURE, str(exc)) from exc
        except ControllerFault as exc:
            raise _Stop(Status.FAILED, Code.CONTROLLER_FAULT, str(exc)) from exc

    @staticmethod
    def _tracking_error(fb: FeedbackSample, commanded: dict[int, int], lengths: np.ndarray) -> float | None:
        idx = commanded.get(fb.ack_seq)
        if idx is None:
            return None
        for seq in [s for s in commanded if s < fb.ack_seq]:
            del commanded[seq]
        return float(np.max(np.abs(fb.lengths - lengths[idx])))

    def _hold(self) -> None:
        with contextlib.suppress(ControllerError):
            self.controller.hold()

    def _set_status(self, status: Status, code: Code | None, detail: str) -> None:
        # the status last: a reader that sees it final (a GET of the execution) sees its code and detail
        self.record.code, self.record.detail = code, detail
        self.record.status = status
        self._emit({"type": "status", "status": str(status), "code": None if code is None else str(code),
                    "detail": detail})

    def _finish(self, status: Status, code: Code, detail: str) -> None:
        rec = self.record
        if self._t0 is not None:
            rec.duration = time.monotonic() - self._t0
        rec.timing = self._timing()
        self._set_status(status, code, detail)
        self._emit({"type": "final", "record": rec.to_dict()})
        self._done.set()

    def _timing(self) -> dict:
        """Send-interval deviation from the period, each send's lateness after its slot, and
        setpoint -> feedback latency [ms]."""
        out: dict = {"period_ms": 1e3 / self.record.rate_hz if self.record.rate_hz else None,
                     "realtime": self._realtime}
        sends = np.asarray(self.record.send_times)
        if sends.size > 2 and self.record.rate_hz:
            dev = np.abs(np.diff(sends) - 1.0 / self.record.rate_hz) * 1e3
            out.update(jitter_p50_ms=float(np.percentile(dev, 50)), jitter_p99_ms=float(np.percentile(dev, 99)),
                       jitter_max_ms=float(dev.max()))
        late = np.asarray(self.record.send_lateness) * 1e3  # after each send's slot on the deadline grid
        if late.size:
            out.update(lateness_p50_ms=float(np.percentile(late, 50)), lateness_p99_ms=float(np.percentile(late, 99)),
                       lateness_max_ms=float(late.max()))
        lat = np.asarray(list(self.controller.latencies)[self._latency_mark:]) * 1e3
        if lat.size:
            out.update(latency_p50_ms=float(np.percentile(lat, 50)), latency_p99_ms=float(np.percentile(lat, 99)),
                       latency_max_ms=float(lat.max()))
        return out

    def _emit(self, event: Event) -> None:
        if self._on_event is None:
            return
        try:
            self._on_event(event)
        except Exception:  # a broken listener must not stop a moving trunk mid-way
            log.exception("executor: on_event callback failed")
