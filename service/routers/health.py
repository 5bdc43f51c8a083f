"""Liveness, and the planner backend's state."""

from importlib.metadata import PackageNotFoundError, version

from fastapi import APIRouter

from ..deps import PoolDep
from ..schemas import Health, PlannerStatus

router = APIRouter(prefix="/v1", tags=["health"])

try:
    VERSION = version("trunkplan")
except PackageNotFoundError:  # running from a source tree
    VERSION = "0+unknown"


@router.get("/health", response_model=Health)
def health(pool: PoolDep) -> Health:
    """``ok``, or ``degraded`` while the planning pool replaces a dead worker; ``planner`` says which
    planner backend it uses (local or ray) and its state."""
    return Health(version=VERSION, status=getattr(pool, "health", "ok"), planner=PlannerStatus(**pool.status()))
