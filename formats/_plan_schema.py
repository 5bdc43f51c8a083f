"""The pydantic schema of plan documents (:mod:`.plan` writes and reads them; this module is
imported when a plan document or a list of waypoints is validated)."""

from __future__ import annotations

import re
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator

from ._scene_schema import SectionState
from .common import MAX_COORD, PLAN_ID_MAX
from .robot import MAX_SECTIONS
from .schema import Angle, Coord, Duration, Int, Name, Strict, Vec3, no_entries, no_items
from .status import PlanStatus

_HEX = r"^[0-9a-f]{64}$"
#: A plan id is a path segment of the API (``/v1/plans/{id}``): no separator, no dot first.
_PLAN_ID = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.:-]*")


#: A redundancy coordinate's name: r1 … (radii) and theta1 … (dihedrals)
RedundancyKey = Annotated[str, Field(pattern=r"^(r|theta)[1-9][0-9]?$")]


class WaypointFile(Strict):
    t: Duration
    tip: Vec3 | None = None
    sections: list[SectionState] = Field(min_length=1)
    redundancy: dict[RedundancyKey, Angle] = Field(default_factory=no_entries, max_length=2 * MAX_SECTIONS)
    # r1.. [m] and theta1.. [rad]


class SceneRefFile(Strict):
    name: Name
    revision: Int = Field(ge=1)
    hash: str = Field(pattern=_HEX)


class MetricsFile(Strict):
    planning_time: Duration | None = None
    min_clearance: Coord | None = None
    path_length: Annotated[float, Field(strict=True, ge=0, le=1e6, allow_inf_nan=False)] | None = None
    max_tip_error: Coord | None = None
    duration: Duration | None = None
    angle_error: Angle | None = None  # direction goals: final tip tangent vs the direction [rad]


class PlanFile(Strict):
    id: str = Field(min_length=1, max_length=PLAN_ID_MAX)

    @field_validator("id")
    @classmethod
    def _url_safe_id(cls, v: str) -> str:
        if not _PLAN_ID.fullmatch(v):
            raise ValueError("expected letters, digits, '_', '-', '.' or ':' and no '.' first (the id "
                             "names the plan in the API's URLs)")
        return v

    status: PlanStatus
    detail: str = Field("", max_length=16384)  # (a planner's detail is a few hundred characters)
    mode: Literal["posture", "self_motion", "goal", "follow"]
    planner: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_-]{0,63}$")  # an OMPL class name, or posture-search
    robot: dict[str, Any]
    robot_hash: str = Field(pattern=_HEX)
    scene: SceneRefFile | None = None
    links: list[Annotated[float, Field(strict=True, ge=0, le=MAX_COORD, allow_inf_nan=False)]] = Field(
        default_factory=no_items, max_length=MAX_SECTIONS)  # the chord lengths [m]
    trajectory: list[WaypointFile] = Field(default_factory=no_items)
    metrics: MetricsFile = Field(default_factory=MetricsFile)
