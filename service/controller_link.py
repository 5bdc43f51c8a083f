"""The service's one controller: opened in the lifespan, one execution at a time.

With no ``TRUNKPLAN_CONTROLLER`` the simulated OctArm controller runs embedded (its real
TCP server on a free loopback port), so a fresh machine runs the whole system.
"""

from __future__ import annotations

import asyncio
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

from trunkplan.formats import PlanResult, plan_from_dict, robot_hash, robot_label
from trunkplan.kinematics import Robot

from .errors import Problem


@dataclass
class Execution:
    id: str
    plan_id: str
    rate_hz: float
    executor: Any
    events: list[dict] = field(default_factory=list)
    subscribers: list[tuple[asyncio.AbstractEventLoop, asyncio.Queue]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def done(self) -> bool:
        return self.executor.status in ("SUCCEEDED", "FAILED", "CANCELED")

    def view(self) -> dict:
        rec = self.executor.record.to_dict()
        return {"id": self.id, "plan_id": self.plan_id, "status": str(self.executor.status),
                **{k: rec.get(k) for k in ("code", "detail", "setpoints_sent", "setpoints_planned",
                                           "max_tracking_error", "expected_duration", "duration")},
                "rate_hz": self.rate_hz, "detail": rec.get("detail") or ""}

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


class ControllerLink:
    """Owns the controller connection (and the embedded simulator when there is one)."""

    def __init__(self, robot: Robot, url: str | None, history: int = 64):
        self.robot = robot
        self.robot_hash = robot_hash(robot)
        self.requested_url = url
        self.sim = None
        self.controller = None
        self.url = url or ""
        self.executions: dict[str, Execution] = {}
        self.current: Execution | None = None
        self.live = None  # set while a live session (routers/live.py) holds the controller
        self.history = history
        self._lock = threading.Lock()

    @property
    def embedded(self) -> bool:
        return self.requested_url is None

    def open(self) -> None:
        from trunkplan.hardware.controller import controller_from_url

        if self.embedded and self.sim is None:
            from trunkplan.hardware.sim import SimulatorThread
            from trunkplan.hardware.tolerances import REALTIME_PRIORITY

            # real-time where allowed, as a controller's loop is: live sessions stream against it
            self.sim = SimulatorThread(self.robot, realtime_priority=REALTIME_PRIORITY).start()
            self.url = self.sim.url
        self.controller = controller_from_url(self.url, self.robot).open()

    def close(self) -> None:
        if self.current is not None and not self.current.done:
            self.current.executor.cancel()
            self.current.executor.wait(1.0)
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
            if self.controller is not None:
                self.controller.close()
            self.open()
        except Exception as exc:
            raise Problem(503, "CONTROLLER_UNAVAILABLE", f"controller {self.url}: cannot connect: {exc}",
                          headers={"Retry-After": "2"}) from None

    def start(self, plan: dict | PlanResult, rate_hz: float, field: str = "plan_id") -> Execution:
        """Execute a plan document (one the service made, or one posted whole, already validated).

        Refused (409) when it has no trajectory, or when it was planned for a robot whose robot
        hash differs from the controller's robot.
        """
        from trunkplan.hardware.executor import Executor
        from trunkplan.hardware.trajectory import trajectory_from_plan

        doc = plan if isinstance(plan, PlanResult) else plan_from_dict(plan, "plan")
        if not doc.success or not doc.trajectory:
            raise Problem(409, "NO_TRAJECTORY", f"{field}: plan {doc.id} has status {doc.status} and no "
                          "trajectory to execute", field=field)
        if doc.robot_hash != self.robot_hash:
            raise Problem(409, "ROBOT_MISMATCH", f"{field}: the plan is for robot "
                          f"{robot_label(doc.robot, doc.robot_hash)}, the controller drives "
                          f"{robot_label(self.robot, self.robot_hash)}", field=field,
                          extra={"plan_robot_hash": doc.robot_hash, "controller_robot_hash": self.robot_hash})
        trajectory = trajectory_from_plan(doc)
        with self._lock:
            if self.current is not None and not self.current.done:
                raise Problem(409, "CONTROLLER_BUSY", f"execution {self.current.id} is running on {self.url}; "
                              "cancel it or wait", extra={"execution_id": self.current.id})
            if self.live is not None:
                raise Problem(409, "CONTROLLER_BUSY", f"a live session (/v1/live) is running on {self.url}")
            self._ensure_connected()
            ex = Execution(uuid.uuid4().hex, doc.id, rate_hz, Executor(self.controller))
            self.executions[ex.id] = ex
            while len(self.executions) > self.history:
                oldest = next(iter(self.executions))
                if not self.executions[oldest].done:
                    break
                del self.executions[oldest]
            self.current = ex
        ex.executor.start(trajectory, rate_hz, on_event=ex.publish)
        return ex

    def get(self, execution_id: str) -> Execution:
        ex = self.executions.get(execution_id)
        if ex is None:
            raise Problem(404, "NOT_FOUND", f"execution_id: no execution {execution_id!r}", field="execution_id")
        return ex

    def status(self) -> dict:
        fb = self.controller.latest_feedback() if self.controller is not None else None
        fault = self.controller.fault if self.controller is not None else None
        lost = self.controller.lost if self.controller is not None else None
        running = self.current.id if self.current is not None and not self.current.done else None
        out = {"url": self.url, "robot": self.robot.name, "robot_hash": self.robot_hash, "embedded": self.embedded,
               "connected": self._connected(),
               "state": None, "fault": str(fault or lost) if (fault or lost) else None, "sections": None,
               "feedback_age_s": None, "execution": running}
        if fb is not None:
            out["state"] = str(getattr(fb.state, "name", fb.state))
            out["sections"] = [{"s": float(s), "kappa": float(k), "phi": float(p)} for s, k, p in fb.sections]
            out["feedback_age_s"] = max(0.0, time.monotonic() - fb.received)
        return out
