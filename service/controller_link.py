"""The service's one controller: opened in the lifespan, one execution at a time.

With no ``TRUNKPLAN_CONTROLLER`` the simulated OctArm controller runs embedded (its real
TCP server on a free loopback port), so a fresh machine runs the whole system.

Executions are records in the store (:mod:`trunkplan.store`): created when streaming starts,
finished (after the execution log is flushed) when the executor ends; every setpoint and
feedback frame goes to the store's execution log through the executor's ``recorder``. Only
the executions running in this process are kept in memory (for their live events and
cancel). Several processes sharing one database take a lease on the controller
(:class:`~trunkplan.store.LeaseKeeper`); only the owner connects to it, and an execution
posted to another process is refused with 409 ``CONTROLLER_OWNED_ELSEWHERE`` naming the
owner's address.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

from trunkplan.formats import PlanResult, plan_from_dict, robot_hash, robot_label
from trunkplan.kinematics import Robot
from trunkplan.store import Conflict, ExecutionRecord, LeaseKeeper, NotFound, Store
from trunkplan.store.base import TERMINAL, iso

from .errors import Problem, quoted
from .records import recorder_for

log = logging.getLogger("trunkplan.service")
SUMMARY = ("setpoints_sent", "setpoints_planned", "max_tracking_error", "expected_duration", "duration")


@dataclass
class Execution:
    """One execution: running here (``executor`` set), or a stored record only (``executor`` None)."""

    id: str
    plan_id: str
    rate_hz: float
    executor: Any = None
    stored: ExecutionRecord | None = None
    events: list[dict] = field(default_factory=list)
    subscribers: list[tuple[asyncio.AbstractEventLoop, asyncio.Queue]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def done(self) -> bool:
        if self.executor is None:
            return self.stored is not None and self.stored.status in TERMINAL
        return self.executor.status in ("SUCCEEDED", "FAILED", "CANCELED")

    def view(self) -> dict:
        r = self.stored
        where = {} if r is None else {"controller": r.controller, "owner": r.owner, "started_at": iso(r.started_at),
                                      "ended_at": None if r.ended_at is None else iso(r.ended_at),
                                      "streaming_started_at": (r.summary or {}).get("streaming_started_at")}
        if self.executor is None:
            summary = r.summary or {}
            return {"id": self.id, "plan_id": self.plan_id, "status": r.status, "code": r.code,
                    "detail": r.detail or "", "rate_hz": r.rate_hz or self.rate_hz,
                    **{k: summary[k] for k in SUMMARY if summary.get(k) is not None}, **where}
        rec = self.executor.record.to_dict()  # one snapshot: status, code and detail of the same moment
        return {"id": self.id, "plan_id": self.plan_id, "status": rec["status"],
                **{k: rec.get(k) for k in ("code", "detail", *SUMMARY)},
                "rate_hz": self.rate_hz, "detail": rec.get("detail") or "", **where}

    @classmethod
    def from_record(cls, r: ExecutionRecord) -> Execution:
        """A stored execution (ended, or running in another process): its events are its final state."""
        ex = cls(r.id, r.plan_id, r.rate_hz or 0.0, stored=r)
        ex.events.append({"type": "status", "status": r.status, "code": r.code, "detail": r.detail or ""})
        if r.status in TERMINAL:
            ex.events.append({"type": "final", "record": {**(r.summary or {}), "status": r.status, "code": r.code,
                                                          "detail": r.detail or ""}})
        return ex

    # events come from the executor's thread; subscribers live on the event loop
    def publish(self, event: dict) -> None:
        event = _jsonable(event)
        with self.lock:
            self.events.append(event)
            subs = list(self.subscribers)
        for loop, queue in subs:
            loop.call_soon_threadsafe(queue.put_nowait, event)

    def subscribe(self) -> tuple[list[dict], asyncio.Queue]:
        queue: asyncio.Queue = asyncio.Queue()
        with self.lock:
            past = list(self.events)
            self.subscribers.append((asyncio.get_running_loop(), queue))
        return past, queue

    def unsubscribe(self, queue: asyncio.Queue) -> None:
        with self.lock:
            self.subscribers = [(lp, q) for lp, q in self.subscribers if q is not queue]


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "to_dict"):
        return _jsonable(value.to_dict())
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, str | int | float | bool) or value is None:
        return value
    return str(value)


RECONNECT_MIN_S = 0.25  #: first reconnect delay; doubles up to RECONNECT_MAX_S while the controller is away
RECONNECT_MAX_S = 2.0
STALE_FEEDBACK_S = 0.5  #: feedback older than this is not reported as the controller's state
RETRY_AFTER_S = 2
HEARTBEAT_S = 1.0  #: an idle link sends a HEARTBEAT this often
END_RETRY_MAX_S = 10.0  #: an execution's end the database refused is tried again this often, at most


def unavailable(detail: str) -> Problem:
    """The one "controller unavailable" answer of every route: 503 with Retry-After."""
    return Problem(503, "CONTROLLER_UNAVAILABLE", detail, headers={"Retry-After": str(RETRY_AFTER_S)})


def _short(exc: Exception) -> str:
    text = str(exc)
    # the hardware layer names the URL and says "cannot connect"; say each once
    for prefix in ("controller ",):
        if text.startswith(prefix) and ": " in text:
            text = text.split(": ", 1)[1]
    return text[:300]


class ControllerLink:
    """Owns the controller connection (and the embedded simulator when there is one)."""

    def __init__(self, robot: Robot, url: str | None, store: Store, address: str = "", lease_ttl_s: float = 10.0,
                 history: int = 16, simulator: str = "thread", gate=None):
        self.robot = robot
        self.simulator = simulator  # the embedded simulator: "thread" (in this process) or "process"
        self.robot_hash = robot_hash(robot)
        self.requested_url = url
        self.sim = None
        self.controller = None
        self.url = url or ""
        self.store, self.address, self.lease_ttl_s = store, address, lease_ttl_s
        self.lease: LeaseKeeper | None = None
        self.live: OrderedDict[str, Execution] = OrderedDict()   # executions of this process
        self.current: Execution | None = None
        #: set while a live session (routers/live.py) holds the controller; its LiveSession once it runs
        self.live_session = None
        self.history = history
        #: limits.StreamingGate: large request bodies being parsed are done before streaming starts
        self.gate = gate
        self._lock = threading.Lock()
        self._watch: threading.Thread | None = None
        self._stop = threading.Event()
        self._last_feedback: float | None = None  # monotonic arrival of the last feedback seen on any link
        self._last_error: str | None = None
        self.reconnects = 0
        #: executions whose end could not be stored yet (the database failed): id -> (execution, end)
        self._unstored: dict[str, tuple[Execution, dict]] = {}
        #: why the service is stopping (:meth:`stop_motion`): no execution or live session starts then
        self.stopping: str | None = None

    @property
    def streaming(self) -> bool:
        """An execution or a live session is streaming to the controller (or about to)."""
        return (self.current is not None and not self.current.done) or self.live_session is not None

    @property
    def embedded(self) -> bool:
        return self.requested_url is None

    def open(self) -> None:
        """Connect (raises when the controller is unreachable); from then on a background thread
        keeps reconnecting, with back-off, whenever the link is down and no execution runs."""
        self._start_watch()
        with self._lock:
            try:
                self._reopen()
            except Exception as exc:
                self._last_error = _short(exc)
                raise

    def _start_watch(self) -> None:
        if self._watch is None:
            self._watch = threading.Thread(target=self._reconnect_loop, name="controller-link", daemon=True)
            self._watch.start()

    def _reconnect_loop(self) -> None:
        delay = RECONNECT_MIN_S
        last_beat = 0.0
        while not self._stop.wait(delay if not self._connected() else RECONNECT_MIN_S):
            if not self.embedded and not self.owned:
                continue  # another process owns the controller: it is that process's to connect to
            if self._connected():
                self._note_feedback()
                delay = RECONNECT_MIN_S
                now = time.monotonic()
                if now - last_beat >= HEARTBEAT_S and (self.current is None or self.current.done):
                    last_beat = now  # an idle link says it is alive (the controller drops silent clients)
                    with contextlib.suppress(Exception):
                        self.controller.heartbeat()
                continue
            with self._lock:
                if self._stop.is_set() or (self.current is not None and not self.current.done):
                    continue  # never during an execution: it reports its own failure
                if not self.embedded and not self.owned:
                    continue  # (the lease can go while this waited for the lock)
                try:
                    self._reopen()
                    self.reconnects += 1
                    delay = RECONNECT_MIN_S
                except Exception as exc:
                    self._last_error = _short(exc)
                    delay = min(RECONNECT_MAX_S, delay * 2)

    def _note_feedback(self) -> None:
        c = self.controller
        fb = c.latest_feedback() if c is not None else None
        if fb is not None:
            self._last_feedback = max(self._last_feedback or 0.0, fb.received)

    def _reopen(self) -> None:
        if self.controller is not None:
            self._note_feedback()
            self.controller.close()
            self.controller = None
        from trunkplan.hardware.controller import controller_from_url

        if self.embedded and self.sim is not None and not getattr(self.sim, "alive", True):
            self.sim.stop()  # the simulator's process died (killed): start another one
            self.sim = None
        if self.embedded and self.sim is None:
            from trunkplan.hardware.sim import SimulatorProcess, SimulatorThread
            from trunkplan.hardware.tolerances import REALTIME_PRIORITY

            kind = SimulatorProcess if self.simulator == "process" else SimulatorThread
            # real-time where allowed, as a controller's loop is: live sessions stream against it
            self.sim = kind(self.robot, realtime_priority=REALTIME_PRIORITY).start()
            self.url = self.sim.url
        self.controller = controller_from_url(self.url, self.robot).open()
        self._last_error = None

    def start_up(self) -> None:
        """Lifespan start: the embedded simulator and connection, the lease (shared databases),
        then the connection to an external controller if this process owns it."""
        error = None
        if self.embedded:
            try:
                self.open()
            except Exception as exc:
                error = exc
        key = self.url or self.requested_url or f"embedded@{self.address}"
        self.lease = LeaseKeeper(self.store, key, self.address, self.lease_ttl_s, on_change=self._lease_changed).start()
        if not self.embedded and self.owned:
            self.open()
        if error is not None:
            raise error

    @property
    def owned(self) -> bool:
        return self.lease is None or self.lease.owned

    def _lease_changed(self, owned: bool) -> None:
        if owned:
            if not self.embedded and not self._stop.is_set():
                self._start_watch()  # taken over: connect in the background (as the first owner did at start)
            return
        held = self.lease.lease if self.lease is not None else None
        if held is None or held.owner == self.lease.owner:
            # the database is unreachable: the lease is no longer provably ours, but nobody has been
            # seen to take it. The stream goes on (a controller takes one client at a time: it would
            # refuse another process, BUSY); no new execution starts until the lease is renewed.
            log.warning("controller %s: the lease could not be renewed (database unreachable); a running "
                        "stream goes on, new executions wait", self.url)
            return
        ex = self.current
        if ex is not None and not ex.done:
            log.error("controller %s: lease lost during execution %s; canceling it", self.url, ex.id)
            ex.executor.cancel("the controller's lease was taken by another trunkplan process")
        session = self.live_session
        if hasattr(session, "stop"):
            log.error("controller %s: lease lost during a live session; stopping it", self.url)
            session.stop("stopped: the controller's lease was taken by another trunkplan process")
        if ex is not None and not ex.done:
            ex.executor.wait(2.0)  # the hold is sent before the link goes
        deadline = time.monotonic() + 2.0
        while hasattr(self.live_session, "stop") and time.monotonic() < deadline:
            time.sleep(0.01)  # the live streamer's hold, too, goes out before the link
        # The new owner connects to the controller, which takes one client at a time: this process
        # lets go of it (a process frozen past the lease kept its connection and heartbeat, and
        # neither could execute), and does not reconnect while it does not own the lease.
        with self._lock:
            if self.controller is not None and not self.embedded:
                log.warning("controller %s: owned by %s now; closing this process's connection", self.url,
                            held.address)
                self._note_feedback()
                self.controller.close()
                self.controller = None

    def _refuse_not_owner(self, field: str) -> None:
        try:
            holder = self.lease.holder() if self.lease is not None else None
        except Exception:
            holder = None
        where = holder.address if holder is not None else None
        raise Problem(409, "CONTROLLER_OWNED_ELSEWHERE",
                      f"{field}: controller {self.requested_url or self.url} is owned by another trunkplan process"
                      f"{' at ' + where if where else ' (lease changing hands; retry shortly)'}; post the "
                      "execution there", field=field, extra={"owner": where},
                      headers=None if where else {"Retry-After": "2"})

    def stop_motion(self, reason: str) -> None:
        """The service is stopping: cancel a running execution and stop a live session now (the
        controller holds within a control period), before connections are drained; no new one
        starts. Only sets events (``serve`` calls it from the event loop right after the signal)."""
        self.stopping = reason
        ex = self.current
        if ex is not None and not ex.done and ex.executor is not None:
            ex.executor.cancel(reason)
        session = self.live_session
        if hasattr(session, "stop"):
            session.stop(f"stopped: {reason}")

    def motion_ended(self) -> bool:
        """No execution streams and no live session holds the controller."""
        return (self.current is None or self.current.done) and self.live_session is None

    def close(self) -> None:
        self._stop.set()
        if self._watch is not None and self._watch is not threading.current_thread():
            self._watch.join(5.0)
        ex = self.current
        if ex is not None and not ex.done:
            ex.executor.cancel()
            ex.executor.wait(1.0)
        thread = getattr(ex.executor, "_thread", None) if ex is not None else None
        if thread is not None and thread is not threading.current_thread():
            thread.join(5.0)  # its final event is handled (stored, or queued in _unstored) before the last try
        for eid, (ex, end) in list(self._unstored.items()):  # a last try before the process ends
            if self._store_end(ex, end, last_try=True):
                self._unstored.pop(eid, None)
        if self.lease is not None:
            self.lease.stop(release=True)
        if self.controller is not None:
            self.controller.close()
        if self.sim is not None:
            self.sim.stop()
            self.sim = None

    def _connected(self) -> bool:
        return self.controller is not None and self.controller.lost is None

    def _ensure_connected(self) -> None:
        """Reconnect between executions (never during one)."""
        if self._connected():
            if self.controller.fault is not None:
                self.controller.reset()
            return
        try:
            self._reopen()
        except Exception as exc:
            self._last_error = _short(exc)
            raise unavailable(f"controller {self.url} is unavailable: {self._last_error}") from None

    def start(self, plan: dict | PlanResult, rate_hz: float, field: str = "plan_id") -> Execution:
        """Execute a plan document (one the service made, or one posted whole, already validated).

        Refused (409) when it has no trajectory, or when it was planned for a robot whose robot
        hash differs from the controller's robot.
        """
        from trunkplan.hardware.trajectory import trajectory_from_plan

        doc = self.check(plan, field, rate_hz)
        trajectory = trajectory_from_plan(doc)
        return self._start(doc, trajectory, rate_hz, field)

    def check(self, plan: dict | PlanResult, field: str = "plan_id", rate_hz: float | None = None) -> PlanResult:
        """The refusals before anything is stored: no trajectory, or another robot (409); a
        ``rate_hz`` too slow for the controller's watchdog (as far as its handshake is known) or
        that would sample the trajectory into too many setpoints (422 naming ``rate_hz``)."""
        from trunkplan.hardware.trajectory import TooManySetpoints, setpoint_count

        doc = plan if isinstance(plan, PlanResult) else plan_from_dict(plan, "plan")
        if not doc.success or not doc.trajectory:
            raise Problem(409, "NO_TRAJECTORY", f"{field}: plan {doc.id} has status {doc.status} and no "
                          "trajectory to execute", field=field)
        if doc.robot_hash != self.robot_hash:
            raise Problem(409, "ROBOT_MISMATCH", f"{field}: the plan is for robot "
                          f"{robot_label(doc.robot, doc.robot_hash)}, the controller drives "
                          f"{robot_label(self.robot, self.robot_hash)}", field=field,
                          extra={"plan_robot_hash": doc.robot_hash, "controller_robot_hash": self.robot_hash})
        if rate_hz is not None:
            self._check_rate(rate_hz)
            try:
                actuators = len(self.robot.sections) * len(self.robot.actuators.angles_deg) \
                    if self.robot.actuators is not None else 9
                setpoint_count([w.t for w in doc.trajectory], rate_hz, actuators)
            except TooManySetpoints as exc:
                raise Problem(422, "INVALID_REQUEST", str(exc), field="rate_hz") from None
        return doc

    def _check_rate(self, rate_hz: float) -> None:
        from trunkplan.hardware.executor import rate_problem

        hello = getattr(self.controller, "controller_hello", None) if self.controller is not None else None
        why = rate_problem(rate_hz, hello)
        if why is not None:
            raise Problem(422, "INVALID_REQUEST", why, field="rate_hz")

    def _start(self, doc: PlanResult, trajectory, rate_hz: float, field: str) -> Execution:
        from trunkplan.hardware.executor import Executor

        if not self.owned:
            self._refuse_not_owner(field)
        self.refuse_if_stopping()
        with self._lock:
            if self.current is not None and not self.current.done:
                raise Problem(409, "CONTROLLER_BUSY", f"execution {self.current.id} is running on {self.url}; "
                              "cancel it or wait", extra={"execution_id": self.current.id})
            if self.live_session is not None:
                raise Problem(409, "CONTROLLER_BUSY", f"a live session (/v1/live) is running on {self.url}")
            self._ensure_connected()
            self._check_rate(rate_hz)  # the watchdog of the controller just connected to
            eid = uuid.uuid4().hex
            stored = self.store.create_execution(plan_id=doc.id, controller=self.url, robot_hash=self.robot_hash,
                                                 rate_hz=rate_hz, owner=self.address, execution_id=eid)
            ex = Execution(eid, doc.id, rate_hz, Executor(self.controller, recorder=recorder_for(self.store, eid)),
                           stored=stored)
            self.live[ex.id] = ex
            while len(self.live) > self.history:
                oldest = next(iter(self.live))
                if not self.live[oldest].done:
                    break
                self.live.pop(oldest, None)
            self.current = ex
        if self.gate is not None:  # current is set: a large body arriving now waits for the end
            self.gate.wait_quiet()
        ex.executor.start(trajectory, rate_hz, on_event=lambda event: self._on_event(ex, event))
        if self.stopping:  # a stop signal came in meanwhile: it saw no execution to cancel
            ex.executor.cancel(self.stopping)
        return ex

    def refuse_if_stopping(self) -> None:
        if self.stopping:
            raise Problem(503, "SERVICE_STOPPING", f"the service is stopping ({self.stopping}); nothing new is "
                          "streamed to the controller", headers={"Retry-After": "5"})

    def _on_event(self, ex: Execution, event: dict) -> None:
        """Executor thread: the final event is published once the log and the record are stored."""
        if event.get("type") == "status" and event.get("status") == "RUNNING":
            rec = ex.executor.record
            try:   # the wall-clock origin of the log's times (streaming starts right after this), and
                # what is planned (a record read from the store before the end shows it)
                ex.stored = self.store.update_execution(ex.id, detail="streaming", summary={
                    "streaming_started_at": time.time(), "setpoints_planned": rec.setpoints_planned,
                    "expected_duration": rec.expected_duration})
            except Exception:
                log.exception("execution %s: storing its start failed", ex.id)
        if event.get("type") == "final":
            rec = ex.executor.record
            end = {"status": str(rec.status), "code": None if rec.code is None else str(rec.code),
                   "detail": rec.detail,
                   "summary": {**(ex.stored.summary if ex.stored is not None else {}), **_jsonable(rec.to_dict())}}
            if not self._store_end(ex, end):  # the database is away: keep trying, as the log writer does
                self._unstored[ex.id] = (ex, end)
                threading.Thread(target=self._retry_end, args=(ex.id,), name="trunkplan-execution-end",
                                 daemon=True).start()
        ex.publish(event)

    def _store_end(self, ex: Execution, end: dict, last_try: bool = False) -> bool:
        """Store an execution's end after its log; False when the database failed (retry later).
        A log the database has not taken yet defers the end too, so a stored final status means a
        complete log, except on the ``last_try`` as the service stops: the end is stored then,
        saying that the log is incomplete."""
        try:
            if not self.store.flush_log(2.0):
                if not last_try:
                    log.error("execution %s: its log is not stored yet (the database is failing); its end waits",
                              ex.id)
                    return False
                end = {**end, "detail": f"{end['detail']} (the log is incomplete: the database did not take its "
                                        "last rows before the service stopped)"}
            ex.stored = self.store.finish_execution(ex.id, **end)
        except Conflict as exc:   # another process recovered it (this one lost the lease)
            log.error("execution %s: %s", ex.id, exc)
        except Exception as exc:
            log.error("execution %s: storing its end (%s) failed, will retry: %s", ex.id, end["status"], exc)
            return False
        return True

    def _retry_end(self, execution_id: str) -> None:
        delay = 0.5
        while execution_id in self._unstored and not self._stop.wait(delay):
            ex, end = self._unstored[execution_id]
            if self._store_end(ex, end):
                self._unstored.pop(execution_id, None)
                log.warning("execution %s: its end (%s) is stored now", execution_id, end["status"])
                return
            delay = min(2 * delay, END_RETRY_MAX_S)

    def get(self, execution_id: str) -> Execution:
        ex = self.live.get(execution_id)
        if ex is not None and not ex.done:
            return ex
        if ex is not None and execution_id not in self._unstored:  # ended: still stored? (retention may
            try:                                                   # have removed it: 404 as elsewhere)
                self.store.get_execution(execution_id)
                return ex
            except NotFound:
                with self._lock:
                    self.live.pop(execution_id, None)
        elif ex is not None:
            return ex  # its end is not stored yet: the process's record is the only one
        try:
            return Execution.from_record(self.store.get_execution(execution_id))
        except NotFound:
            raise Problem(404, "NOT_FOUND", f"execution_id: no execution {quoted(execution_id)}",
                          field="execution_id") from None

    def status(self) -> dict:
        fb = self.controller.latest_feedback() if self.controller is not None else None
        fault = self.controller.fault if self.controller is not None else None
        lost = self.controller.lost if self.controller is not None else None
        running = self.current.id if self.current is not None and not self.current.done else None
        connected = self._connected()
        self._note_feedback()
        now = time.monotonic()
        reason = str(fault or lost) if (fault or lost) else (None if connected else self._last_error)
        out = {"url": self.url, "robot": self.robot.name, "robot_hash": self.robot_hash, "embedded": self.embedded,
               "connected": connected, "state": None, "fault": reason, "sections": None,
               "feedback_age_s": None if self._last_feedback is None else max(0.0, now - self._last_feedback),
               "execution": running, "owned": self.owned,
               "owner": self.lease.lease.address if self.lease is not None and self.lease.lease is not None else None}
        # state and posture only from a live link's fresh feedback: never the last words of a lost one
        if connected and fb is not None and now - fb.received <= STALE_FEEDBACK_S:
            out["state"] = str(getattr(fb.state, "name", fb.state))
            out["sections"] = [{"s": float(s), "kappa": float(k), "phi": float(p)} for s, k, p in fb.sections]
        return out
