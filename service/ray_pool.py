"""The Ray planner backend behind the local pool's interface (``serve --planner ray``).

:class:`RayPlanPool` has :class:`~trunkplan.service.jobs.PlanPool`'s surface — ``start()``,
``shutdown()``, ``pending``, ``workers``, ``capacity``, ``retry_after`` and
``await submit(run_plan, *args, timeout=...)`` — so the service switches backends at one place
(the lifespan in app.py); the cluster's errors become the service's problems:
full queue → 503 SERVER_BUSY with Retry-After, past the time bound → 504 TIMED_OUT,
actor or node lost twice / no actor in time → 503 PLANNER_UNAVAILABLE with Retry-After.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

from trunkplan.cluster import pool as cluster_pool

from .errors import MAX_DETAIL, Problem, scrub_paths
from .jobs import run_plan

log = logging.getLogger("trunkplan.service")


def failure_detail(text: str) -> str:
    """A failed plan's error text as the client reads it: its first line (a remote traceback, should
    one come back as text, stays in the log), without server paths, at most ``MAX_DETAIL`` characters."""
    first = text.strip().splitlines()[0] if text.strip() else "the planner failed"
    return scrub_paths(first)[:MAX_DETAIL]


def _reparse(ref: dict) -> None:
    """Build a failed job's scene in this process, only to raise its InputError with the field (the
    actor's error crosses Ray as text). The success path never parses a mesh here."""
    from trunkplan.planner.scene import scene_from_mapping

    if ref.get("kind") in ("inline", "stored"):
        source = "<inline scene>" if ref["kind"] == "inline" else f"{ref['name']}.yaml"
        scene_from_mapping(ref["data"], ref["base_dir"], source, robots_dir=ref.get("robots_dir"))


class RayPlanPool:
    """Plans on Ray actors (see :mod:`trunkplan.cluster.pool`), with the local pool's interface."""

    def __init__(self, address: str | None = "auto", queue: int = 8, retry_after_s: int = 2,
                 actors: int | None = None, checkers: int = 8, grace_s: float = 10.0):
        from .jobs import ACQUIRE_TIMEOUT_S

        # a queued plan waits for an actor as long as for a local worker
        self.backend = cluster_pool.RayPlanPool(address=address, actors=actors, queue=queue,
                                                retry_after_s=retry_after_s, checkers=checkers, grace_s=grace_s,
                                                max_wait_s=ACQUIRE_TIMEOUT_S)
        self.retry_after = retry_after_s

    def start(self, before_ready=None) -> None:
        """Start the actors; ``before_ready`` (the app process's own warm-up) runs after them."""
        self.backend.start()
        if before_ready is not None:
            before_ready()

    def status(self) -> dict:
        """The health document's ``planner`` entry."""
        return {"kind": "ray", "address": self.backend.address, **self.backend.status()}

    @property
    def backend_problem(self) -> str | None:
        """Why plans cannot run now (GET /v1/health/ready answers 503 with it), else None."""
        status = self.backend.status()
        if status["state"] == "running":
            return None
        return status.get("detail") or ("no planner actor is ready" if status["state"] == "recovering"
                                         else "the Ray planner pool is not running")

    @property
    def health(self) -> str:
        """``degraded`` while the head does not answer or no actor is ready (GET /v1/health)."""
        return "ok" if self.backend.status()["state"] == "running" else "degraded"

    def shutdown(self) -> None:
        self.backend.shutdown()

    @property
    def pending(self) -> int:
        return self.backend.pending

    @property
    def workers(self) -> int:
        return self.backend.workers

    @property
    def capacity(self) -> int:
        return self.backend.capacity

    async def submit(self, fn, *args, timeout: float) -> Any:
        if fn is not run_plan:
            raise TypeError("the Ray planner pool runs trunkplan.service.jobs.run_plan jobs only")
        try:
            return await self.backend.run(cluster_pool.plan_job(*args), timeout=timeout)
        except cluster_pool.PlanFailed as exc:
            if "raised InputError" in str(exc):  # the actor's parse of the scene (a mesh that does not load):
                await asyncio.to_thread(_reparse, args[0])  # the same parse here raises it with its field (422)
            log.error("planning on Ray failed: %s", exc)  # the whole text for the operator; the client's is scrubbed
            raise Problem(exc.status, exc.code, failure_detail(str(exc))) from None
        except cluster_pool.ClusterError as exc:
            headers = {"Retry-After": str(exc.retry_after)} if exc.retry_after is not None else None
            raise Problem(exc.status, exc.code, str(exc), headers=headers) from None
