"""Warm planning workers before the service says it is ready (``GET /v1/health/ready``).

A cold worker's first plan pays for its imports (OMPL, fcl, numba, toppra), for loading the
numba kernels and for building the scene's trunk checker: seconds, where a warm plan takes
tens of milliseconds. So every worker, in its initializer (:func:`warm_worker`), imports
what a plan needs, loads the scenes of the service's scenes folder into its scene cache,
builds their checkers and runs one short plan, before it tells the pool it is ready
(:class:`trunkplan.service.jobs.PlanPool`): only when its first workers all are is the pool ready.
The collision kernels are compiled ahead of time (:mod:`trunkplan.planner.kernels`), so a worker
does not import numba; what the warm-up made is then frozen out of the garbage collector
(``gc.freeze``): a full collection in a later request does not walk the scenes' objects again.
"""

from __future__ import annotations

import atexit
import gc
import logging
from pathlib import Path

log = logging.getLogger("trunkplan.service")

#: At most this many scenes of the folder are warmed in each worker [-].
MAX_WARM_SCENES = 16


def warm_worker(scenes_dir: str | None, robots_dir: str | None) -> None:
    """In a worker: load and check the folder's scenes and plan one short query, so a first request is warm.

    Problems (an invalid scene in the folder, a query that fails) are skipped: warm-up never
    stops a worker from serving.
    """
    from trunkplan.planner.checkers import checker_for
    from trunkplan.planner.plan import AttemptPool, plan

    from .jobs import _scene_in_worker

    if scenes_dir is None:
        return
    planned = False
    for path in sorted(Path(scenes_dir).glob("*.yaml"))[:MAX_WARM_SCENES]:
        try:
            scene = _scene_in_worker({"kind": "file", "path": str(path), "robots_dir": robots_dir})
            checker_for(scene)
            if not planned and scene.queries:
                with AttemptPool() as pool:  # the pipeline, OMPL and toppra's first run
                    plan(scene, scene.queries[0], seed=0, pool=pool)
                planned = True
        except Exception as exc:  # noqa: BLE001 — a bad scene file must not stop the worker
            log.debug("warm-up of %s skipped: %s", path.name, exc)
    # A full collection walks every tracked object: after the warm-up that took ~0.1 s, and the first
    # such collection fell into an early request. Frozen objects are skipped (they live as long as
    # the worker); unfrozen again at exit, so the interpreter's shutdown frees them as before
    # (nanobind reports OMPL objects it never saw freed).
    gc.collect()
    gc.freeze()
    atexit.register(gc.unfreeze)


def warm_catalog(catalog) -> None:
    """In the server: check the folder's scenes as outlines (schema, robot, queries), so the code a
    plan request's admission runs is warm. No mesh is parsed in the server (the workers do that).
    Invalid scene files are skipped."""
    from trunkplan.formats import read_yaml
    from trunkplan.planner.scene import scene_outline

    for name in catalog.scene_names()[:MAX_WARM_SCENES]:
        try:
            path = catalog.scene_path(name)
            scene_outline(read_yaml(path), path.parent, path, robots_dir=catalog.robots_dir)
        except Exception as exc:  # noqa: BLE001 — the request that names it gets the error
            log.debug("warm-up of scene %s skipped: %s", name, exc)
