"""Planning off the event loop: a bounded process pool, admission control, a bounded plan store.

python-fcl holds the GIL, so plans run in worker processes (spawned, so no threads or
locks are inherited from the server). Each worker caches scenes (by file and mtime) and
their collision checkers, so repeated plans in one scene pay for the fcl set-up once.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import threading
from collections import OrderedDict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from .errors import Problem

# ---------------------------------------------------------------- worker side
_scenes: dict[tuple, Any] = {}


def _warm(scenes_dir: str | None = None, robots_dir: str | None = None) -> None:
    """Worker initializer: import the heavy modules once, warm the scenes folder's checkers
    (:func:`.warmup.warm_worker`), and keep nanobind's exit-time "leaked ..." report
    (harmless, from OMPL's bindings) off the server's stderr."""
    import atexit

    import ompl  # noqa: F401  (imports are the slow part of a worker's first plan)
    import trunkplan.planner.plan  # noqa: F401
    from trunkplan.formats import load_robot, robot_names
    from trunkplan.planner.collision import TrunkChecker
    from trunkplan.planner.scene import Obstacle

    names = robot_names()
    if names:  # compile (or load from numba's cache) the checker's kernels before the first plan
        ball = Obstacle("warm-up", "sphere", (0.01,), np.array([5.0, 5.0, 5.0]), np.array([0.0, 0.0, 0.0, 1.0]))
        TrunkChecker(load_robot(names[0]), [ball])

    def _quiet_exit() -> None:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 2)

    atexit.register(_quiet_exit)
    from .warmup import warm_worker

    warm_worker(scenes_dir, robots_dir)


def _scene_in_worker(ref: dict):
    from trunkplan.planner.scene import load_scene, scene_from_mapping

    if ref["kind"] == "file":
        path = Path(ref["path"])
        key = ("file", str(path), path.stat().st_mtime_ns)
        if key not in _scenes:
            _scenes[key] = load_scene(path, robots_dir=ref["robots_dir"])
    else:
        key = ("inline", ref["digest"])
        if key not in _scenes:
            _scenes[key] = scene_from_mapping(ref["data"], ref["base_dir"], "<inline scene>",
                                              robots_dir=ref["robots_dir"])
    if len(_scenes) > 32:  # keep the worker's memory bounded
        _scenes.pop(next(iter(_scenes)))
    return _scenes[key]


def run_plan(ref: dict, query_doc: dict | None, query_name: str | None, overrides: dict, seed: int | None,
             attempts: int, objective: str | None) -> dict:
    """Worker entry point: plan and return the ARCHITECTURE.md §5 result dict (never raises for planning failures)."""
    import dataclasses

    from trunkplan.planner.plan import AttemptPool, checker_for, plan
    from trunkplan.planner.scene import query_from_mapping

    scene = _scene_in_worker(ref)
    overrides = dict(overrides)
    budget = overrides.pop("budget", None)  # the posture refinement's, not a query field
    first = overrides.pop("first", False)  # how parallel attempts are picked
    query = scene.query(query_name) if query_name else query_from_mapping(query_doc, scene.robot, "request")
    if overrides:
        query = dataclasses.replace(query, **overrides)
    checker = checker_for(scene)  # the planner's checker cache: built once a scene
    # this worker owns the forks of the plan's parallel attempts; leaving the block reaps them
    with AttemptPool() as pool:
        result = plan(scene, query, seed=seed, attempts=attempts, objective=objective, checker=checker, pool=pool,
                      budget=budget, first=first)
    return result.to_dict()


# ---------------------------------------------------------------- server side
class PlanPool:
    """At most ``workers`` plans run and ``queue`` wait; beyond that, 503 with Retry-After."""

    def __init__(self, workers: int, queue: int, retry_after_s: int, warm: tuple[str, str] | None = None):
        self.workers, self.capacity, self.retry_after = workers, workers + queue, retry_after_s
        self._warm_args = tuple(warm) if warm else (None, None)  # (scenes_dir, robots_dir) each worker warms
        self._warm_up = warm is not None
        self.readiness = None
        self._executor: ProcessPoolExecutor | None = None
        self._pending = 0
        self._lock = threading.Lock()

    def start(self, before_ready=None) -> None:
        """Start the workers; ``before_ready`` (a callable, e.g. the catalog's warm-up) runs in the
        readiness thread before the pool counts as ready."""
        ctx = multiprocessing.get_context("spawn")
        self._executor = ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_warm,
                                             initargs=self._warm_args)
        if not self._warm_up:  # workers start on demand, cold; /v1/health/ready answers 200 at once
            return
        from .warmup import Readiness

        # spawns every worker now; each warms up in its initializer before it answers a probe
        self.readiness = Readiness(self._executor, self.workers, before=before_ready)

    @property
    def ready(self) -> bool:
        """Every worker has started and warmed up (GET /v1/health/ready)."""
        return not self._warm_up or (self.readiness is not None and self.readiness.ready)

    def shutdown(self) -> None:
        if self._executor is not None:
            # waiting lets workers exit cleanly (a running plan ends within its time limit)
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    @property
    def pending(self) -> int:
        return self._pending

    async def submit(self, fn, *args, timeout: float) -> Any:
        with self._lock:
            if self._pending >= self.capacity:
                raise Problem(503, "SERVER_BUSY", f"{self._pending} plans are running or queued (capacity "
                              f"{self.capacity}); retry later", headers={"Retry-After": str(self.retry_after)})
            self._pending += 1
        try:
            if self._executor is None:
                raise Problem(503, "SERVER_BUSY", "the planning pool is not running",
                              headers={"Retry-After": str(self.retry_after)})
            fut = self._executor.submit(fn, *args)
            try:
                return await asyncio.wait_for(asyncio.wrap_future(fut), timeout)
            except TimeoutError:
                fut.cancel()
                raise Problem(504, "TIMED_OUT", f"the plan did not finish within {timeout:.1f} s") from None
        finally:
            with self._lock:
                self._pending -= 1


class PlanStore:
    """The most recent ``size`` plans by id (least recently used dropped first)."""

    def __init__(self, size: int):
        self.size = size
        self._items: OrderedDict[str, dict[str, Any]] = OrderedDict()
        self._lock = threading.Lock()

    def put(self, plan: dict, robot) -> None:
        """Store a result with the robot it was planned for (inline robots have no file)."""
        with self._lock:
            self._items[plan["id"]] = {"plan": plan, "robot": robot}
            self._items.move_to_end(plan["id"])
            while len(self._items) > self.size:
                self._items.popitem(last=False)

    def get(self, plan_id: str) -> dict:
        with self._lock:
            plan = self._items.get(plan_id)
            if plan is None:
                raise Problem(404, "NOT_FOUND", f"plan_id: no stored plan {plan_id!r} (the store keeps the last "
                              f"{self.size})", field="plan_id")
            self._items.move_to_end(plan_id)
            return plan

    def __len__(self) -> int:
        return len(self._items)
