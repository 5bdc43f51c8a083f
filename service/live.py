"""A live session (README, "Live mode"): the replanning engine, a controller and obstacle reports.

:class:`LiveSession` joins :class:`trunkplan.planner.live.LivePlanner` (where to go) and
:class:`trunkplan.hardware.stream.Streamer` (setpoints at the control rate) on one open
controller. Obstacle reports come from the query's script (a feeder thread plays it at
``tracker_hz``, as a tracker would report) or from :meth:`LiveSession.report` (the WebSocket).
The planner replans as soon as a report arrives (and at least at ``tracker_hz`` without one), from
the controller's latest measured posture; the streamer keeps the trunk moving meanwhile.

The result (:meth:`LiveSession.run`) is the ``trunkplan live --json`` document: ``status``,
``detail``, ``replans``, ``replan_rate_hz``, ``reaction_latency_p50`` / ``_p99`` [s] (a report's
arrival → the first setpoint sent after the replan that used it or a newer one),
``min_clearance`` and ``max_tip_error`` [m] recomputed from the ``log`` (measured postures and the
obstacles' true positions at ≥ 20 Hz).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np
from trunkplan.hardware.errors import ControllerError, LimitViolation
from trunkplan.hardware.executor import rate_problem, start_mismatch
from trunkplan.hardware.realtime import make_thread_realtime, realtime_priority, short_collections
from trunkplan.hardware.stream import Streamer
from trunkplan.hardware.tolerances import REALTIME_PRIORITY
from trunkplan.planner.live import LivePlanner, evaluate_log, scripts_of

#: Rate at which the script is reported, as a tracker would [Hz].
TRACKER_HZ = 30.0
#: The log's rate [Hz]: every control period at or below it, else every ``rate / LOG_HZ``-th one
#: (100 Hz → every 4th: 25 Hz; 1000 Hz → every 40th)
LOG_HZ = 25.0


def log_every(rate_hz: float) -> int:
    """Control periods a log row: the log stays at :data:`LOG_HZ` (or the control rate, if lower)."""
    return max(1, round(float(rate_hz) / LOG_HZ))
#: SCHED_FIFO priority of the planning thread: just below the streamer's.
PLANNER_PRIORITY = REALTIME_PRIORITY - 1
#: The trunk has settled when the measured lengths are this close to the command [m].
SETTLE_TOL = 0.002
#: Feedback older than this is not taken as where the trunk is at the start [s].
FRESH_FEEDBACK_S = 0.2
#: A session's time limit, at most [s] (the WebSocket's and `trunkplan live`'s).
MAX_LIVE_S = 3600.0


class LiveSession:
    """One live run of a ``mode: live`` query on an open controller.

    scene, query : planner.scene.Scene, Query
    controller : hardware Controller — open, at (or near) the query's start
    scripted : play the query's ``moving`` block (False: reports come through :meth:`report`)
    speed : overrides every scripted obstacle's speed [m/s]
    time_limit : [s], default the query's
    planner : the engine (default a :class:`LivePlanner`; the benchmark passes its baseline)
    """

    def __init__(self, scene, query, controller, *, rate_hz: float = 100.0, scripted: bool = True,
                 speed: float | None = None, time_limit: float | None = None, tracker_hz: float = TRACKER_HZ,
                 seed: int = 0, planner=None) -> None:
        self.scene, self.query, self.controller = scene, query, controller
        self.planner = planner if planner is not None else LivePlanner(scene, query, seed=seed)
        self.scripted = scripted
        self.scripts = scripts_of(scene, query, speed) if scripted else []
        self.time_limit = float(time_limit if time_limit is not None else query.time_limit)
        self.tracker_hz = float(tracker_hz)
        self.rate_hz = float(rate_hz)
        self.names = [o.name for o in scene.obstacles]
        self._truth = {n: np.asarray(scene.obstacle(n).position, dtype=float) for n in self.planner.tracks}
        self._lock = threading.Lock()
        self._queue: list[tuple[int, str, np.ndarray, float]] = []
        self._arrivals: dict[int, float] = {}
        self._seq = 0
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.stop_reason: str | None = None
        self.t0: float | None = None
        self.state = "PENDING"
        self.replans = 0
        self.holds = 0
        self.last: dict = {}

    # -- reports -------------------------------------------------------------------------------------
    def report(self, name: str, position) -> None:
        """Obstacle ``name``'s centre is now at ``position`` [m]. KeyError (unknown name), ValueError (not finite)."""
        if name not in self.names:
            raise KeyError(f"no obstacle {name!r} in scene {self.scene.name!r} (obstacles: {', '.join(self.names)})")
        p = np.asarray(position, dtype=float).reshape(3)
        if not np.all(np.isfinite(p)):
            raise ValueError(f"position of {name!r} must be 3 finite numbers")
        now = time.monotonic()
        with self._lock:
            self._seq += 1
            self._queue.append((self._seq, name, p, now))
            self._arrivals[self._seq] = now
            self._truth[name] = p
        self._wake.set()

    def stop(self, reason: str | None = None) -> None:
        """End the run (from any thread); ``reason`` is the final detail (default: "stopped by the client")."""
        if reason and not self._stop.is_set():
            self.stop_reason = reason
        self._stop.set()
        self._wake.set()

    def obstacles(self) -> dict:
        """The moving obstacles' latest true positions {name: [x, y, z]} (what the log records)."""
        with self._lock:
            return {n: [float(v) for v in p] for n, p in self._truth.items()}

    def _feed(self) -> None:
        make_thread_realtime(PLANNER_PRIORITY)  # it takes the GIL 30 times a second (see run)
        period = 1.0 / self.tracker_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            t = time.monotonic() - self.t0
            for sc in self.scripts:
                self.report(sc.name, sc.at(t))
            if t > max(sc.duration for sc in self.scripts) + period:
                return
            next_t += period
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    # -- the run -------------------------------------------------------------------------------------
    def run(self, on_status: Callable[[dict], None] | None = None, status_every: float = 0.1) -> dict:
        """Run until the scripted obstacles have stopped and the trunk has settled, :meth:`stop`, a
        controller failure or the time limit; returns the result document."""
        with short_collections():  # a full collection would stall the streamer past the watchdog
            return self._run(on_status, status_every)

    def _run(self, on_status, status_every: float) -> dict:
        ctl = self.controller
        streamer = Streamer(ctl, self.rate_hz, log_every(self.rate_hz), on_log=self.obstacles)
        status, detail = "SUCCEEDED", ""
        replan_times: list[float] = []
        why = rate_problem(self.rate_hz, getattr(ctl, "controller_hello", None))
        if why is not None:  # it would fault the controller's watchdog at the first late setpoint
            return self._document("FAILED", why, streamer, replan_times)
        try:
            why = self._start_mismatch(streamer)
            if why is not None:
                return self._document("START_STATE_MISMATCH", why, streamer, replan_times)
            streamer.start()
        except (ControllerError, LimitViolation) as exc:
            return self._document("FAILED", str(exc), streamer, replan_times)
        self.t0 = streamer.t0
        self.state = "RUNNING"
        if hasattr(self.planner, "stop_trunk"):  # a planner that stops the trunk before it plans (baseline)
            self.planner.stop_trunk = lambda: streamer.stop_here(0)
        feeder = None
        if self.scripts:
            feeder = threading.Thread(target=self._feed, name="live-feeder", daemon=True)
            feeder.start()
        # The planner runs under SCHED_FIFO just below the streamer (where the OS allows it): preempted
        # by other processes while it holds the GIL, it would stall the streamer (priority inversion).
        rt = realtime_priority(PLANNER_PRIORITY, ctl.receiver_threads())
        rt.__enter__()
        end_script = max((sc.duration for sc in self.scripts), default=0.0 if self.scripted else math.inf)
        last_status = 0.0
        held = False
        period = 1.0 / self.tracker_hz
        try:
            while True:
                self._wake.wait(period)
                self._wake.clear()
                now = time.monotonic()
                t = now - self.t0
                if streamer.error is not None:
                    status, detail = "FAILED", f"controller: {streamer.error}"
                    break
                if self._stop.is_set():
                    status, detail = "STOPPED", self.stop_reason or "stopped by the client"
                    break
                if t > self.time_limit:
                    status, detail = "TIME_LIMIT", f"time limit {self.time_limit:g} s reached " + (
                        "(the client reports the obstacles: a session ends at its stop or at the time limit)"
                        if end_script == math.inf else
                        f"before the obstacles' scripts ended (at {end_script:g} s)" if t < end_script else
                        "before the trunk settled")
                    break
                with self._lock:
                    batch, self._queue = self._queue, []
                for _seq, name, p, arrived in batch:
                    self.planner.update_obstacle(name, p, arrived - self.t0)
                tag = batch[-1][0] if batch else 0
                fb = ctl.latest_feedback()
                if fb is None:
                    continue
                r = self.planner.replan(fb.sections)
                self.replans += 1
                replan_times.append(r.seconds)
                if r.kind == "move":
                    try:
                        streamer.set_path(r.path, tag)
                        held = False
                    except LimitViolation as exc:  # the engine checks limits; the actuator model is stricter
                        r.kind, r.detail = "hold", f"target refused by the actuator model: {exc}"
                if r.kind == "hold":
                    if not held:
                        streamer.stop_here(tag)
                        self.holds += 1
                        held = True
                    else:
                        streamer.keep(tag)
                    detail = r.detail
                elif r.kind == "stay":
                    streamer.keep(tag)
                    held = False
                self.state = "HOLDING" if r.kind == "hold" else "RUNNING"
                self.last = {"t": t, "kind": r.kind, "clearance": r.clearance, "detail": r.detail}
                if on_status is not None and now - last_status >= status_every:
                    last_status = now
                    on_status({"type": "status", "state": self.state, "t": t, "replans": self.replans,
                               "decision": r.kind, "predicted_clearance": _finite(r.clearance), "detail": r.detail})
                if t >= end_script and r.kind != "move" and streamer.settled(SETTLE_TOL):
                    break
        finally:
            rt.__exit__(None, None, None)
            self._stop.set()
            streamer.stop()
            if feeder is not None:
                feeder.join(timeout=1.0)
        if status == "SUCCEEDED" and self.holds:
            status = "NO_SAFE_POSTURE"
            detail = f"held {self.holds} time(s) with no safe posture; last: {detail}"
        elif status == "SUCCEEDED":
            detail = "obstacles stopped and the trunk settled"
        if streamer.faults and status != "FAILED":
            detail += f" ({len(streamer.faults)} controller watchdog fault(s) recovered: {streamer.faults[0]})"
        self.state = status
        return self._document(status, detail, streamer, replan_times)

    def _start_mismatch(self, streamer: Streamer) -> str | None:
        """Why the trunk is not at the query's start (as the executor's START_STATE_MISMATCH): the
        engine plans from that start and holds its tip, so from anywhere else its first move would be
        an unchecked transit. The service starts every session from the measured posture."""
        ctl = self.controller
        fb = ctl.wait_feedback(time.monotonic() - FRESH_FEEDBACK_S, 1.0)
        if fb is None:
            raise ControllerError(f"no feedback from {ctl.url} within 1 s")
        start = np.array([[x.s, x.kappa, x.phi] for x in self.query.start], dtype=float)
        return start_mismatch(streamer.model, fb, streamer.model.lengths_from_sections(start), start,
                              "the query's start")

    def _latencies(self, streamer: Streamer) -> np.ndarray:
        tags = np.array(sorted(streamer.first_sent))
        sent = np.array([streamer.first_sent[t] for t in tags])
        out = []
        for seq, arrived in self._arrivals.items():
            k = np.searchsorted(tags, seq)
            if k < len(tags):
                out.append(sent[k] - arrived)
        return np.array(out)

    def _document(self, status: str, detail: str, streamer: Streamer, replan_times: list[float]) -> dict:
        log = streamer.log
        duration = log[-1]["t"] if log else 0.0
        lat = self._latencies(streamer) if streamer.first_sent else np.zeros(0)
        clear, err = evaluate_log(self.scene, log, self.planner.tip0 if self.planner.hold_tip else None,
                               self.planner.goal)
        # what the log shows comes first: a session that touched an obstacle, or whose tip strayed
        # from where it had to be, did not succeed whatever ended it (only a failed link says more)
        if clear < 0 and status != "FAILED":
            status, detail = "COLLISION", (f"the measured trunk touched an obstacle (clearance {clear * 1e3:.1f} mm); "
                                           f"{status}: {detail}")
        elif status == "SUCCEEDED" and math.isfinite(err) and err > self.planner.tolerance:
            where = "from the held tip" if self.planner.hold_tip else "from the goal at the end"
            status, detail = "TIP_TOLERANCE_VIOLATED", (f"the measured tip was {err * 1e3:.1f} mm {where} (tolerance "
                                                        f"{self.planner.tolerance * 1e3:.1f} mm)")
        if streamer.refused:
            detail += (f" ({streamer.refused} command(s) that would break a limit were not sent; the trunk held: "
                       f"{streamer.last_refusal})")
        return {
            "status": status, "detail": detail, "scene": self.scene.name, "query": self.query.name,
            "hold": self.query.hold, "goal": None if self.planner.hold_tip else [float(v) for v in self.planner.goal],
            "tolerance": self.planner.tolerance, "controller": self.controller.url, "duration": duration,
            "replans": self.replans, "replan_rate_hz": self.replans / duration if duration > 0 else 0.0,
            "replan_time_p50": _pct(replan_times, 50), "replan_time_p99": _pct(replan_times, 99),
            "reaction_latency_p50": _pct(lat, 50), "reaction_latency_p99": _pct(lat, 99),
            "obstacle_updates": len(self._arrivals), "holds": self.holds,
            "min_clearance": _finite(clear), "max_tip_error": _finite(err),
            "setpoints_sent": streamer.sent, "missed_deadlines": streamer.missed, "refused_setpoints": streamer.refused,
            "controller_faults": list(streamer.faults),
            "log_rate_hz": (len(log) - 1) / duration if duration > 0 and len(log) > 1 else 0.0,
            "log": log,
        }


def _pct(values, q: float) -> float | None:
    v = np.asarray(values, dtype=float)
    return float(np.percentile(v, q)) if v.size else None


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None
