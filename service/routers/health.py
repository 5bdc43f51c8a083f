"""Liveness and the planner backend's state (``GET /v1/health``), readiness (``GET /v1/health/ready``)."""

from fastapi import APIRouter
from trunkplan import __version__

from ..deps import PoolDep
from ..errors import Problem
from ..schemas import Health, PlannerStatus, Ready

router = APIRouter(prefix="/v1", tags=["health"])

VERSION = __version__  # the one version (an editable install's metadata may be older)


@router.get("/health", response_model=Health)
def health(pool: PoolDep) -> Health:
    """``ok``, or ``degraded`` while the planning pool replaces a dead worker; ``planner`` says which
    planner backend it uses (local or ray) and its state."""
    return Health(version=VERSION, status=getattr(pool, "health", "ok"), planner=PlannerStatus(**pool.status()))


@router.get("/health/ready", response_model=Ready,
            responses={503: {"description": "the planning workers are still warming up; see Retry-After"}})
def ready(pool: PoolDep) -> Ready:
    """200 once every planning worker has warmed up (imports, kernels, the scenes folder's
    checkers), so a first plan is as fast as later ones, while one at least serves; 503 with
    Retry-After before, and when none does (every worker died, or none can start: it says why)."""
    readiness = getattr(pool, "readiness", None)
    serving = getattr(pool, "serving", None)
    if readiness is None:  # a pool without a warm-up of its own (e.g. Ray actors): ready when running
        why = getattr(pool, "backend_problem", None)  # e.g. the Ray head does not answer
        if why:
            raise Problem(503, "NOT_READY", f"no planner serves: {why}; retry shortly", headers={"Retry-After": "1"})
        return Ready(workers=getattr(pool, "workers", 0), warm_s=None)
    if not readiness.ready:
        why = f" ({readiness.error})" if readiness.error else ""
        raise Problem(503, "NOT_READY", f"the planning workers are warming up{why}; retry shortly",
                      headers={"Retry-After": "1"})
    serving = getattr(pool, "serving", None)
    if serving is not None and not serving():  # every worker died, or none could start
        why = getattr(pool, "start_problem", None) or "every planning worker is being replaced"
        raise Problem(503, "NOT_READY", f"no planning worker serves: {why}; retry shortly",
                      headers={"Retry-After": "1"})
    return Ready(workers=pool.workers, warm_s=round(readiness.warm_s, 3))
