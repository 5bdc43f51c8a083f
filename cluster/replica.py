"""The planner replica: a Ray actor that keeps warm state between plans.

Warm state: OMPL and the planner imported, the collision checker's numba kernels compiled (or
loaded from numba's cache), and, per scene, the parsed scene and its collision checker in an
LRU of ``checkers`` entries. OMPL objects do not pickle, which is why the state lives in a
long-lived actor and not in stateless tasks. One plan at a time per actor (python-fcl holds
the GIL); the pool (:mod:`trunkplan.cluster.pool`) does the queueing and routing.

This module imports nothing from Ray at import time; :func:`replica_class` applies
``ray.remote`` on first use so that the local code path never needs Ray.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np


def scene_key(ref: dict) -> tuple:
    """The cache key of a scene reference (a file by path and modification time, inline by digest)."""
    if ref["kind"] == "file":
        path = Path(ref["path"])
        return ("file", str(path), path.stat().st_mtime_ns, ref.get("robots_dir"))
    return ("inline", ref["digest"], ref.get("base_dir"), ref.get("robots_dir"))


def warm() -> dict:
    """Import the heavy modules and compile the checker kernels (what a first plan would pay for)."""
    t0 = time.perf_counter()
    import ompl  # noqa: F401
    import trunkplan.planner.plan  # noqa: F401
    from trunkplan.formats import load_robot, robot_names
    from trunkplan.planner.collision import TrunkChecker
    from trunkplan.planner.scene import Obstacle

    names = robot_names()
    if names:
        ball = Obstacle("warm-up", "sphere", (0.01,), np.array([5.0, 5.0, 5.0]), np.array([0.0, 0.0, 0.0, 1.0]))
        TrunkChecker(load_robot(names[0]), [ball])
    return {"warm_s": time.perf_counter() - t0}


class SceneCache:
    """Scenes and their collision checkers, least recently used dropped beyond ``size``."""

    def __init__(self, size: int = 8):
        self.size = size
        self._items: OrderedDict[tuple, tuple[Any, Any]] = OrderedDict()
        self.built = 0
        self.hits = 0

    def get(self, ref: dict):
        from trunkplan.planner.collision import TrunkChecker
        from trunkplan.planner.scene import load_scene, scene_from_mapping

        key = scene_key(ref)
        if key in self._items:
            self.hits += 1
            self._items.move_to_end(key)
            return self._items[key]
        if ref["kind"] == "file":
            scene = load_scene(Path(ref["path"]), robots_dir=ref.get("robots_dir"))
        else:
            scene = scene_from_mapping(ref["data"], ref["base_dir"], "<inline scene>", robots_dir=ref.get("robots_dir"))
        entry = (scene, TrunkChecker(scene.robot, scene.obstacles))
        self.built += 1
        self._items[key] = entry
        while len(self._items) > self.size:
            self._items.popitem(last=False)
        return entry

    def scene_keys(self) -> list[tuple]:
        return list(self._items)


def execute(job: dict, cache: SceneCache) -> dict:
    """Plan one job (see :func:`trunkplan.cluster.pool.plan_job`) and return the result document."""
    from trunkplan.planner.plan import plan, split_overrides
    from trunkplan.planner.scene import query_from_mapping

    scene, checker = cache.get(job["scene"])
    name = job.get("query_name")
    query = scene.query(name) if name else query_from_mapping(job["query"], scene.robot, "request")
    fields, kwargs = split_overrides(job.get("overrides"))  # budget and first are plan()'s, as locally
    if fields:
        query = dataclasses.replace(query, **fields)
    result = plan(scene, query, seed=job.get("seed"), attempts=job.get("attempts", 1),
                  objective=job.get("objective"), checker=checker, **kwargs)
    return result.to_dict()


class PlannerReplica:
    """The actor's class body (wrapped by :func:`replica_class`)."""

    def __init__(self, checkers: int = 8):
        self.cache = SceneCache(checkers)
        self.started = time.time()
        self.warm = warm()
        self.plans = 0

    def info(self) -> dict:
        import ray

        return {"pid": os.getpid(), "node_id": ray.get_runtime_context().get_node_id(), "plans": self.plans,
                "checkers_built": self.cache.built, "cache_hits": self.cache.hits,
                "scenes": [list(map(str, k)) for k in self.cache.scene_keys()], **self.warm}

    def plan(self, job: dict) -> dict:
        self.plans += 1
        return execute(job, self.cache)

    def ping(self) -> int:
        return os.getpid()


_CLASS = None


def replica_class():
    """``ray.remote(PlannerReplica)``, made once."""
    global _CLASS
    if _CLASS is None:
        import ray

        _CLASS = ray.remote(PlannerReplica)
    return _CLASS
