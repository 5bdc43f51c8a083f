"""Planning off the event loop: a bounded process pool and admission control (plans are kept in the store).

python-fcl holds the GIL, so plans run in worker processes (spawned, so no threads or
locks are inherited from the server). Each worker caches scenes (stored revisions by name,
revision and hash; inline scenes by digest) and their collision checkers, so repeated plans
in one scene pay for the fcl set-up once. A stored scene arrives with its content (from the
store): workers never re-read scene files, which may have changed since.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import threading
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from .errors import Problem

# ---------------------------------------------------------------- worker side
_scenes: dict[tuple, Any] = {}


def _warm() -> None:
    """Worker initializer: import the heavy modules once, and keep nanobind's exit-time
    "leaked ..." report (harmless, from OMPL's bindings) off the server's stderr."""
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


def _scene_in_worker(ref: dict):
    from trunkplan.planner.scene import load_scene, scene_from_mapping

    if ref["kind"] == "stored":
        key = ("stored", ref["name"], ref["revision"], ref["hash"])
        if key not in _scenes:
            import dataclasses

            scene = scene_from_mapping(ref["data"], ref["base_dir"], f"{ref['name']}.yaml",
                                       robots_dir=ref["robots_dir"])
            _scenes[key] = dataclasses.replace(scene, revision=ref["revision"])
    elif ref["kind"] == "file":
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
    query = scene.query(query_name) if query_name else query_from_mapping(query_doc, scene.robot, "request")
    if overrides:
        query = dataclasses.replace(query, **overrides)
    checker = checker_for(scene)  # the planner's checker cache: built once a scene
    # this worker owns the forks of the plan's parallel attempts; leaving the block reaps them
    with AttemptPool() as pool:
        result = plan(scene, query, seed=seed, attempts=attempts, objective=objective, checker=checker, pool=pool)
    return result.to_dict()


# ---------------------------------------------------------------- server side
class PlanPool:
    """At most ``workers`` plans run and ``queue`` wait; beyond that, 503 with Retry-After."""

    def __init__(self, workers: int, queue: int, retry_after_s: int):
        self.workers, self.capacity, self.retry_after = workers, workers + queue, retry_after_s
        self._executor: ProcessPoolExecutor | None = None
        self._pending = 0
        self._lock = threading.Lock()

    def start(self) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._executor = ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_warm)

    def shutdown(self) -> None:
        if self._executor is not None:
            # waiting lets workers exit cleanly (a running plan ends within its time limit)
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    @property
    def pending(self) -> int:
        return self._pending

    def status(self) -> dict:
        """The health document's ``planner`` entry."""
        return {"kind": "local", "state": "running" if self._executor is not None else "stopped",
                "workers": self.workers, "pending": self._pending, "capacity": self.capacity}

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
