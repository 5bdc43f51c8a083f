"""Request and response schemas of the HTTP API (pydantic), apart from the domain types."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator
from trunkplan.formats import PlanStatus
from trunkplan.formats.common import PLAN_ID_MAX

# strict: JSON booleans and numeric strings are not numbers here
# strict: JSON booleans and numeric strings are not numbers here. Magnitudes are bounded far
# beyond any trunk (km, rad, 1/µm) so that arithmetic on them cannot overflow.
Finite = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-1e6, le=1e6)]
Length = Annotated[float, Field(strict=True, ge=0, le=1e3, allow_inf_nan=False)]
PositiveLength = Annotated[float, Field(strict=True, gt=0, le=1e3, allow_inf_nan=False)]
Curvature = Annotated[float, Field(strict=True, ge=0, le=1e6, allow_inf_nan=False)]
Coordinate = Annotated[float, Field(strict=True, ge=-1e3, le=1e3, allow_inf_nan=False)]
Point = Annotated[list[Coordinate], Field(min_length=3, max_length=3, description="[x, y, z] in metres")]
Matrix4 = Annotated[list[list[float]], Field(description="4×4 homogeneous transform, row major")]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SectionModel(Strict):
    """One section: arc length s [m], curvature kappa [1/m], bending direction phi [rad]."""

    s: Length
    kappa: Curvature
    phi: Finite = 0.0

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"s": 0.38, "kappa": 1.2, "phi": 0.5}]})


class PlannerStatus(BaseModel):
    """Where plans run and the state of that backend (the Ray entries only with ``kind: ray``)."""

    kind: Literal["local", "ray"]
    state: Literal["running", "recovering", "stopped"]
    pending: int
    capacity: int
    workers: int | None = None
    address: str | None = None
    actors: int | None = None
    ready: int | None = None
    retried: int | None = None
    timed_out: int | None = None
    lost: int | None = None
    replaced: int | None = None
    detail: str | None = None


class Health(BaseModel):
    status: Literal["ok", "degraded"] = "ok"
    version: str
    planner: PlannerStatus | None = None


class Ready(BaseModel):
    status: Literal["ready"] = "ready"
    workers: int = Field(description="planning worker processes, all warm")
    warm_s: float | None = Field(description="seconds from start-up until every worker was warm")


class ForwardRequest(Strict):
    sections: list[SectionModel] = Field(min_length=1, max_length=32)
    dead_lengths: list[Length] | None = Field(None, max_length=32)
    points_per_section: int = Field(16, ge=1, le=512, strict=True)

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "sections": [{"s": 0.38, "kappa": 1.0, "phi": 0.0}, {"s": 0.33, "kappa": 2.0, "phi": 1.57},
                     {"s": 0.28, "kappa": 0.0, "phi": 0.0}],
        "dead_lengths": [0.03, 0.025, 0.02], "points_per_section": 8}]})

    @field_validator("dead_lengths")
    @classmethod
    def _one_dead_length_a_section(cls, v, info: ValidationInfo):
        return _same_count(v, info.data.get("sections"), "sections")


class ForwardResponse(BaseModel):
    tip: list[float]
    bending_ends: list[list[float]]
    boundaries: list[list[float]]
    frames: list[Matrix4]
    backbone: list[list[float]]
    backbone_section: list[int] = Field(description="0-based section of each backbone point")


class InverseRequest(Strict):
    endpoints: list[Point] = Field(min_length=1, max_length=32)
    dead_lengths: list[Length] | None = Field(None, max_length=32)
    convention: Literal["bending_ends", "boundaries"] = "bending_ends"
    phi_hints: list[Finite | None] | None = Field(None, max_length=32)

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "endpoints": [[0.05, 0.0, 0.37], [0.12, 0.05, 0.68], [0.1, 0.05, 0.95]], "convention": "bending_ends"}]})

    @field_validator("dead_lengths", "phi_hints")
    @classmethod
    def _one_a_section(cls, v, info: ValidationInfo):
        return _same_count(v, info.data.get("endpoints"), "endpoints")


def _same_count(values, per, of: str):
    """Per-section lists must have one entry a section (a request error, not a kinematics one)."""
    if values is not None and per is not None and len(values) != len(per):
        raise ValueError(f"expected {len(per)} values (one per entry of {of}), got {len(values)}")
    return values


class SectionsResponse(BaseModel):
    sections: list[SectionModel]


class EndpointsRequest(Strict):
    tip: Point
    links: list[PositiveLength] = Field(min_length=3, max_length=3, description="chord lengths l1, l2, l3 [m]")
    r1: Finite = Field(description="|p2| [m], within eq. (4)")
    theta1: Finite = Field(description="dihedral angle of triangle O p2 p3 [rad]")
    theta2: Finite = Field(description="dihedral angle of triangle O p1 p2 [rad]")
    dead_lengths: list[Length] | None = Field(None, min_length=3, max_length=3)

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "tip": [0.1, 0.05, 0.8], "links": [0.36, 0.31, 0.27], "r1": 0.626, "theta1": -3.0, "theta2": -3.0,
        "dead_lengths": [0.03, 0.025, 0.02]}]})


class EndpointsResponse(BaseModel):
    endpoints: list[list[float]] = Field(description="section boundaries p1, p2, p3 [m]")
    r1_bounds: list[float] = Field(description="[low, high] of r1 from eq. (4) [m]")
    sections: list[SectionModel]


class RobotSummary(BaseModel):
    name: str
    sections: int
    description: str = ""


class SceneSummary(BaseModel):
    name: str
    robot: str
    obstacles: int
    queries: list[str]
    description: str = ""


class SceneStored(SceneSummary):
    created: bool
    new_revision: bool = Field(description="false when the upload was the latest revision's content again: "
                                           "nothing was stored, and ``revision`` is that revision")
    revision: int = Field(description="the revision this upload became (1 for a new name), or the latest "
                                      "revision when it held this content already")
    hash: str = Field(description="the scene's content hash, as plan documents carry it")


class SceneRevisionModel(BaseModel):
    revision: int
    hash: str = Field(description="the scene's content hash, as plan documents carry it")
    created_at: str = Field(description="ISO 8601 UTC")
    source: str = Field(description="shipped (from the scenes folder) or api (PUT)")


class PlanSummary(BaseModel):
    id: str
    created_at: str = Field(description="ISO 8601 UTC")
    status: str
    robot_hash: str
    scene: dict[str, Any] | None = Field(None, description="{name, revision, hash}; null for an inline scene")
    client: str | None = None


class PlanPage(BaseModel):
    items: list[PlanSummary]
    next_cursor: str | None = Field(None, description="pass as ?cursor= for the next page; null on the last")


# ---------------------------------------------------------------- plans
class PlanGoal(BaseModel):
    """One goal form (ARCHITECTURE.md §4): tip + tolerance (+ direction, angle_tolerance), path + tolerance,
    redundancy or section_end."""

    model_config = ConfigDict(extra="allow")


class PlanRequest(Strict):
    scene: str | dict[str, Any] = Field(description="a scene name from the scenes folder, or an inline scene document")
    query: str | None = Field(None, description="run this query of the scene (the fields below then override it)")
    mode: Literal["posture", "self_motion", "goal", "follow"] | None = None
    links: Literal["free", "fixed"] | None = None
    start: Literal["current"] | dict[str, Any] | None = Field(
        None, description="{sections: [{s, kappa, phi}, ...]}, or \"current\": the controller's measured posture")
    goal: dict[str, Any] | None = Field(None, description="tip+tolerance (optionally with a unit direction [dx, dy, "
                                        "dz] and angle_tolerance [rad]), path+tolerance, redundancy or section_end")
    planner: str | None = None
    time_limit: Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)] | None = None
    seed: Annotated[int, Field(strict=True, ge=0, le=2**31 - 1)] | None = None
    attempts: int = Field(1, ge=1, le=8, strict=True, description="parallel attempts; the best result is returned")
    first: bool = Field(False, strict=True, description="with attempts > 1: return the first successful attempt and "
                        "stop the others (the fastest answer), not the best of all")
    budget: Annotated[float, Field(strict=True, gt=0, le=10.0, allow_inf_nan=False)] | None = Field(
        None, description="seconds the posture refinement may take (posture queries; default 0.1): it returns "
        "the best posture found when the budget is spent")
    objective: Literal["clearance", "bending", "length"] | None = None

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"scene": "fig1-hold-tip", "query": "bend-section-2-around-obstacle", "seed": 1},
        {"scene": "fig1-hold-tip", "mode": "posture", "goal": {"tip": [0.15, 0.0, 1.0], "tolerance": 0.001}},
        {"scene": "cluttered-shelf", "mode": "posture", "links": "free",
         "goal": {"tip": [0.46, 0.02, 0.68], "direction": [1.0, 0.0, 0.0], "angle_tolerance": 0.05}},
    ]})


class WaypointModel(BaseModel):
    t: float
    tip: list[float]
    sections: list[SectionModel]
    redundancy: dict[str, float]


class Metrics(BaseModel):
    planning_time: float | None = None
    min_clearance: float | None = None
    path_length: float | None = None
    max_tip_error: float | None = None
    duration: float | None = None
    angle_error: float | None = Field(None, description="direction goals: angle between the final tip tangent "
                                                        "and the goal's direction [rad]")


class SceneRefModel(BaseModel):
    """The scene a plan was made in: name, revision (1 for files) and content hash (SHA-256 hex)."""

    name: str
    revision: int
    hash: str


class PlanResponse(BaseModel):
    """A plan document (ARCHITECTURE.md §5): self-contained, with the robot it is for."""

    id: str
    status: PlanStatus
    detail: str
    mode: str
    planner: str
    robot: dict[str, Any] = Field(description="the full robot definition (trunkplan-robot/1) planned for")
    robot_hash: str = Field(description="SHA-256 hex of the robot definition's canonical JSON")
    scene: SceneRefModel | None = None
    links: list[float]
    trajectory: list[WaypointModel]
    metrics: Metrics


# ---------------------------------------------------------------- executions and controller
class ExecutionRequest(Strict):
    plan_id: str | None = Field(None, min_length=1, max_length=PLAN_ID_MAX, description="a plan stored by this service")
    plan: dict[str, Any] | None = Field(None, description="or a whole plan document (e.g. from `trunkplan plan`)")
    rate_hz: float = Field(100.0, ge=1.0, le=1000.0, strict=True, allow_inf_nan=False)


class ExecutionModel(BaseModel):
    id: str
    plan_id: str
    status: Literal["PENDING", "RUNNING", "SUCCEEDED", "FAILED", "CANCELED"]
    code: str | None = None
    detail: str = ""
    rate_hz: float
    setpoints_sent: int = 0
    setpoints_planned: int = 0
    max_tracking_error: float = 0.0
    expected_duration: float = 0.0
    duration: float = 0.0
    controller: str | None = Field(None, description="the controller it ran on")
    owner: str | None = Field(None, description="address of the service process that ran it")
    started_at: str | None = Field(None, description="ISO 8601 UTC")
    ended_at: str | None = Field(None, description="ISO 8601 UTC; null while running")
    streaming_started_at: float | None = Field(None, description="Unix time [s] the first setpoint was due: the "
                                               "origin of the log's `t`")


class ExecutionPage(BaseModel):
    items: list[ExecutionModel]
    next_cursor: str | None = Field(None, description="pass as ?cursor= for the next page; null on the last")


class ControllerModel(BaseModel):
    url: str
    robot: str
    robot_hash: str = Field(description="SHA-256 hex of the controller's robot definition")
    embedded: bool
    connected: bool
    state: str | None = None
    fault: str | None = None
    sections: list[SectionModel] | None = Field(None, description="posture implied by the latest feedback")
    feedback_age_s: float | None = None
    execution: str | None = Field(None, description="id of the running execution, if any")
    owned: bool = Field(True, description="this process holds the controller's lease (executions start here)")
    owner: str | None = Field(None, description="address of the process holding the controller's lease")


class ProblemModel(BaseModel):
    """RFC 9457 problem details, with trunkplan's machine ``code`` and the offending ``field``."""

    model_config = ConfigDict(extra="allow")

    type: str
    title: str
    status: int
    detail: str
    code: str
    field: str | None = None
