"""Liveness."""

from importlib.metadata import PackageNotFoundError, version

from fastapi import APIRouter

from ..schemas import Health

router = APIRouter(prefix="/v1", tags=["health"])

try:
    VERSION = version("trunkplan")
except PackageNotFoundError:  # running from a source tree
    VERSION = "0+unknown"


@router.get("/health", response_model=Health)
def health() -> Health:
    return Health(version=VERSION)
