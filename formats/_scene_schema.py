"""The pydantic schema of scene files (:mod:`.scene` holds the format's constants and reads,
normalizes and hashes scenes; this module is imported when a scene or query is validated)."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator, model_validator

from .common import MAX_LENGTH, MAX_SEED
from .errors import FieldError
from .robot import MAX_NAME, is_robot_name
from .scene import (
    _OPTIONAL,
    _REQUIRED,
    _SIZE_FIELDS,
    CLOUD_RESOLUTION,
    CLOUD_SUFFIXES,
    DEFAULT_TIME_LIMIT,
    DIRECTION_UNIT_TOL,
    GOALS_OF_MODE,
    MAX_MESHES,
    MAX_OBSTACLE_SPEED,
    MAX_OBSTACLES,
    MAX_PATH_POINTS,
    MAX_QUERIES,
    MAX_TIME_LIMIT,
    MAX_TOLERANCE,
)
from .schema import (
    Angle,
    Coord,
    Curvature,
    Finite,
    Int,
    Length,
    Name,
    Positive,
    PositiveLength,
    Strict,
    Text,
    Vec3,
    no_items,
)
from .status import PlanStatus

Tolerance = Annotated[float, Field(strict=True, gt=0, le=MAX_TOLERANCE, allow_inf_nan=False)]  #: [m]


class ObstacleFile(Strict):
    name: Name
    shape: Literal["box", "sphere", "cylinder", "capsule", "mesh", "pointcloud"]
    size: tuple[PositiveLength, PositiveLength, PositiveLength] | None = Field(
        None, description=f"[m] (each <= {MAX_LENGTH:g})")
    radius: PositiveLength | None = None
    length: PositiveLength | None = None
    file: str | None = Field(None, min_length=1, max_length=256)
    scale: PositiveLength | tuple[PositiveLength, PositiveLength, PositiveLength] | None = None
    resolution: Positive | None = None  # pointcloud: voxel size [m]
    position: Vec3 = (0.0, 0.0, 0.0)
    # each part bounded as a coordinate is: a norm of 1e308s overflowed to inf and passed as "no rotation"
    orientation: tuple[Coord, Coord, Coord, Coord] = (0.0, 0.0, 0.0, 1.0)
    color: list[Annotated[float, Field(strict=True, ge=0, le=255, allow_inf_nan=False)]] | None = Field(
        None, max_length=4)

    @model_validator(mode="after")
    def _fields_of_shape(self) -> ObstacleFile:
        need = _REQUIRED[self.shape]
        allowed = need + _OPTIONAL.get(self.shape, ())
        for f in need:
            if getattr(self, f) is None:
                raise ValueError(f"shape {self.shape} needs '{f}'")
        for f in _SIZE_FIELDS:
            if f not in allowed and getattr(self, f) is not None:
                raise ValueError(f"'{f}' does not apply to shape {self.shape} (it takes {', '.join(allowed)})")
        if self.shape == "pointcloud":
            _check_cloud(self)
        if math.sqrt(sum(q * q for q in self.orientation)) < 1e-9:
            raise ValueError(f"orientation: cannot normalize the quaternion {list(self.orientation)} (zero length)")
        return self


def _check_cloud(o: ObstacleFile) -> None:
    lo, hi = CLOUD_RESOLUTION
    if not lo <= o.resolution <= hi:
        raise FieldError("resolution", f"expected a voxel size of {lo:g} … {hi:g} m, got {o.resolution:g}")
    if not o.file.lower().endswith(CLOUD_SUFFIXES):
        raise FieldError("file", f"a point cloud is a {', '.join(CLOUD_SUFFIXES)} file, got {o.file!r}")


class SectionState(Strict):
    """One section of a posture: arc length s [m], curvature kappa [1/m], bending direction phi [rad]."""

    s: Length
    kappa: Curvature
    phi: Angle = 0.0


class StartFile(Strict):
    sections: list[SectionState] = Field(min_length=1, max_length=64)


class RedundancyFile(Strict):
    r1: Length | None = None
    theta1: Angle | None = None
    theta2: Angle | None = None
    radii: list[Length] | None = Field(None, max_length=64)
    dihedrals: list[Angle] | None = Field(None, max_length=64)

    @model_validator(mode="after")
    def _one_form(self) -> RedundancyFile:
        paper = (self.r1, self.theta1, self.theta2)
        general = (self.radii, self.dihedrals)
        if all(v is not None for v in paper) and all(v is None for v in general):
            return self
        if all(v is None for v in paper) and all(v is not None for v in general):
            return self
        raise ValueError("give either {r1, theta1, theta2} (three sections) or {radii, dihedrals}")


class SectionEndFile(Strict):
    section: Int = Field(ge=1, le=64)
    point: Vec3


class GoalFile(Strict):
    tip: Vec3 | None = None
    path: list[Vec3] | None = Field(default=None, min_length=2, max_length=MAX_PATH_POINTS)
    tolerance: Tolerance | None = None
    redundancy: RedundancyFile | None = None
    section_end: SectionEndFile | None = None
    # a tip goal's direction (issue 14 §1): see _check_direction
    direction: Vec3 | None = None
    angle_tolerance: Finite | None = None
    orientation: Any = None  # never valid: read only to explain why

    @model_validator(mode="after")
    def _one_form(self) -> GoalFile:
        _no_orientation(self)
        forms = [k for k in ("tip", "path", "redundancy", "section_end") if getattr(self, k) is not None]
        if len(forms) != 1:
            raise ValueError(f"expected exactly one of tip, path, redundancy, section_end; got {forms or 'none'}")
        if self.tolerance is not None and forms[0] not in ("tip", "path"):
            raise ValueError("tolerance applies to tip and path goals only")
        _check_direction(self, forms[0])
        return self

    @property
    def form(self) -> str:
        return next(k for k in ("tip", "path", "redundancy", "section_end") if getattr(self, k) is not None)


def _no_orientation(g: GoalFile) -> None:
    """A full orientation is rejected with the reason (a torsion-free trunk's roll is not free)."""
    from trunkplan.kinematics.direction import OrientationGoalError, check_direction_goal

    if g.orientation is not None:
        try:
            check_direction_goal(g.direction, g.orientation)
        except OrientationGoalError as exc:
            raise ValueError(str(exc)) from None


def _check_direction(g: GoalFile, form: str) -> None:
    """A direction goal: ``tip`` + unit ``direction`` (+ ``angle_tolerance`` in (0, π/2])."""
    if form != "tip":
        for k in ("direction", "angle_tolerance"):
            if getattr(g, k) is not None:
                raise ValueError(f"{k} applies to tip goals only (modes posture and goal)")
        return
    if g.direction is None:
        if g.angle_tolerance is not None:
            raise ValueError("angle_tolerance applies to a goal with a direction only")
        return
    norm = math.sqrt(sum(v * v for v in g.direction))
    if abs(norm - 1.0) > DIRECTION_UNIT_TOL:
        raise ValueError(f"direction: expected a unit vector (length 1 within {DIRECTION_UNIT_TOL:g}), got "
                         f"{list(g.direction)} of length {norm:.6g}; divide it by its length")
    object.__setattr__(g, "direction", tuple(v / norm for v in g.direction))  # the model is frozen
    if g.angle_tolerance is not None and not 0.0 < g.angle_tolerance <= math.pi / 2:
        raise ValueError(f"angle_tolerance: expected an angle in (0, π/2] rad, got {g.angle_tolerance:g}")


class ExpectFile(Strict):
    status: PlanStatus = PlanStatus.SUCCESS
    max_tip_error: Length | None = None
    min_clearance: Coord | None = None


class MovingFile(Strict):
    """A scripted obstacle: its centre moves from its scene position through ``waypoints`` at ``speed``, then stops."""

    obstacle: str = Field(min_length=1)
    waypoints: list[Vec3] = Field(min_length=1)
    speed: Positive = Field(le=MAX_OBSTACLE_SPEED)


class QueryFile(Strict):
    name: Name
    mode: Literal["posture", "self_motion", "goal", "follow", "live"]
    links: Literal["free", "fixed"] | None = None
    start: StartFile | None = None
    goal: GoalFile | None = None  # required except by a live query with hold
    hold: Literal["tip"] | None = None  # live: keep the tip where the start puts it
    tolerance: Tolerance | None = None  # live with hold: the tip tolerance [m]
    moving: list[MovingFile] = Field(default_factory=no_items, max_length=64)  # live: scripted obstacle motion
    planner: str = Field("RRTConnect", max_length=MAX_NAME)
    time_limit: Annotated[float, Field(strict=True, gt=0, le=MAX_TIME_LIMIT, allow_inf_nan=False)] = DEFAULT_TIME_LIMIT
    seed: Int | None = Field(default=None, ge=0, le=MAX_SEED)
    expect: ExpectFile | None = None

    @model_validator(mode="after")
    def _mode_fits(self) -> QueryFile:
        if self.mode == "live":
            return self._live_fits()
        extra = [k for k in ("hold", "tolerance") if getattr(self, k) is not None] + (["moving"] if self.moving else [])
        if extra:
            raise FieldError(extra[0], f"{', '.join(extra)}: only a live query (mode: live) takes these")
        if self.goal is None:
            raise FieldError("goal", f"mode {self.mode} needs a goal")
        allowed = GOALS_OF_MODE[self.mode]
        if self.goal.form not in allowed:
            raise FieldError("goal", f"mode {self.mode} takes a goal with {' or '.join(allowed)}, got {self.goal.form}")
        if self.mode in ("self_motion", "goal", "follow") and self.start is None:
            raise FieldError("start", f"mode {self.mode} needs a start posture ('start: {{sections: [...]}}')")
        return self

    def _live_fits(self) -> QueryFile:
        if self.start is None:
            raise FieldError("start", "mode live needs a start posture ('start: {sections: [...]}')")
        if (self.hold is None) == (self.goal is None):
            raise FieldError("goal" if self.goal is not None else "hold",
                             "mode live takes either 'hold: tip' or a goal with a tip, not both or neither")
        if self.goal is not None and self.goal.form != "tip":
            raise FieldError("goal", f"mode live takes a goal with tip, got {self.goal.form}")
        if self.tolerance is not None and self.hold is None:
            raise FieldError("tolerance", "with a goal, give goal.tolerance")
        return self


class SceneFile(Strict):
    format: Literal["trunkplan-scene/1"]
    name: Name
    description: Text = ""
    robot: str | dict[str, Any] = Field(description="a robot name from the robots folder, or an inline robot mapping;"
                                        " never a path")
    obstacles: list[ObstacleFile] = Field(default_factory=no_items, max_length=MAX_OBSTACLES)
    queries: list[QueryFile] = Field(default_factory=no_items, max_length=MAX_QUERIES)

    @field_validator("robot")
    @classmethod
    def _robot_name(cls, v):
        if isinstance(v, str) and not is_robot_name(v):
            raise ValueError(f"expected a robot name (letters, digits, '_', '-', '.', at most {MAX_NAME} characters; "
                             "never a path) or an inline robot mapping")
        return v

    @field_validator("obstacles")
    @classmethod
    def _few_meshes(cls, v: list[ObstacleFile]) -> list[ObstacleFile]:
        meshes = sum(o.shape == "mesh" for o in v)
        if meshes > MAX_MESHES:
            raise ValueError(f"{meshes} mesh obstacles, over the limit of {MAX_MESHES}")
        return v

    @field_validator("obstacles")
    @classmethod
    def _unique_obstacles(cls, v: list[ObstacleFile]) -> list[ObstacleFile]:
        _unique([o.name for o in v], "obstacle")
        return v

    @field_validator("queries")
    @classmethod
    def _unique_queries(cls, v: list[QueryFile]) -> list[QueryFile]:
        _unique([q.name for q in v], "query")
        return v


def _unique(names: list[str], what: str) -> None:
    seen = set()
    for n in names:
        if n in seen:
            raise ValueError(f"duplicate {what} name {n!r}")
        seen.add(n)
