"""Robot files (``scenes/robots/*.yaml``)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from trunkplan.formats import robot_to_mapping

from ..deps import CatalogDep
from ..schemas import RobotSummary

router = APIRouter(prefix="/v1/robots", tags=["robots"])


@router.get("", response_model=list[RobotSummary])
def list_robots(catalog: CatalogDep) -> list[RobotSummary]:
    out = []
    for name in catalog.robot_names():
        robot = catalog.robot(name)
        out.append(RobotSummary(name=robot.name, sections=robot.n, description=robot.description))
    return out


@router.get("/{name}", response_model=dict[str, Any], responses={404: {"description": "unknown robot"}})
def get_robot(name: str, catalog: CatalogDep) -> dict[str, Any]:
    """The robot as a ``trunkplan-robot/1`` document."""
    return robot_to_mapping(catalog.robot(name))
