"""Warm planning workers before the service says it is ready (``GET /v1/health/ready``).

A cold worker's first plan pays for its imports (OMPL, fcl, numba, toppra), for loading the
numba kernels and for building the scene's trunk checker: seconds, where a warm plan takes
tens of milliseconds. So every worker, in its initializer (:func:`warm_worker`), imports
what a plan needs, loads the scenes of the service's scenes folder into its scene cache,
builds their checkers and runs one short plan. :class:`Readiness` then sends probe jobs
until every worker of the pool has answered: only then is the pool ready.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from concurrent.futures import Executor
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


def probe(delay: float) -> int:
    """A probe job: answers with the worker's pid once it is initialized (and so warm)."""
    time.sleep(delay)
    return os.getpid()


def warm_catalog(catalog) -> None:
    """In the server: load the folder's scenes into the catalog's cache (a plan request validates
    its scene there first). Invalid scene files are skipped."""
    for name in catalog.scene_names()[:MAX_WARM_SCENES]:
        try:
            catalog.scene(name)
        except Exception as exc:  # noqa: BLE001 — the request that names it gets the error
            log.debug("warm-up of scene %s skipped: %s", name, exc)


class Readiness:
    """Sends probe jobs to a process pool until ``workers`` distinct workers have answered.

    Each worker runs its initializer (the warm-up) before it takes a job, so a worker that
    answers is warm. Probes sleep a little so that one quick worker cannot take them all.
    """

    def __init__(self, executor: Executor, workers: int, timeout: float = 300.0, before=None) -> None:
        self._executor, self._workers, self._timeout, self._before = executor, workers, timeout, before
        self._event = threading.Event()
        self.started = time.monotonic()
        self.warm_s: float | None = None
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name="trunkplan-warm-up", daemon=True)
        self._thread.start()

    @property
    def ready(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._event.wait(timeout)

    def _run(self) -> None:
        seen: set[int] = set()
        deadline = time.monotonic() + self._timeout
        try:
            if self._before is not None:
                self._before()
            while len(seen) < self._workers and time.monotonic() < deadline:
                futures = [self._executor.submit(probe, 0.05) for _ in range(self._workers)]
                seen.update(f.result(timeout=max(1.0, deadline - time.monotonic())) for f in futures)
        except Exception as exc:  # noqa: BLE001 — a pool shut down during warm-up: never ready
            self.error = str(exc) or type(exc).__name__
            return
        self.warm_s = time.monotonic() - self.started
        self._event.set()
        log.info("planning pool warm after %.2f s (%d workers)", self.warm_s, len(seen))
