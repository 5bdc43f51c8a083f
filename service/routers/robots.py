"""Robot files (``scenes/robots/*.yaml``)."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import APIRouter
from trunkplan.formats import robot_to_mapping

from ..deps import CatalogDep
from ..errors import Problem
from ..schemas import RobotSummary

router = APIRouter(prefix="/v1/robots", tags=["robots"])
log = logging.getLogger("trunkplan.service")


@router.get("", response_model=list[RobotSummary])
def list_robots(catalog: CatalogDep) -> list[RobotSummary]:
    """Every robot file of the robots folder (invalid ones are left out and logged, as invalid scenes
    are: one broken file does not hide the others; ``GET /v1/robots/{name}`` says what is wrong)."""
    out = []
    for name in catalog.robot_names():
        try:
            robot = catalog.robot(name)
        except Problem as p:
            log.warning("robots: %s left out of the listing: %s", name, p.detail)
            continue
        out.append(RobotSummary(name=robot.name, sections=robot.n, description=robot.description))
    return out


@router.get("/{name}", response_model=dict[str, Any], responses={404: {"description": "unknown robot"}})
def get_robot(name: str, catalog: CatalogDep) -> dict[str, Any]:
    """The robot as a ``trunkplan-robot/1`` document."""
    return robot_to_mapping(catalog.robot(name))
