"""Plan documents (ARCHITECTURE.md §5): the planner's result, written and read in this one place.

A plan document is self-contained: it carries the full robot definition it was planned for
(``robot``, a ``trunkplan-robot/1`` mapping), that definition's ``robot_hash`` and the scene's
identity (``scene: {name, revision, hash}``), so it can be executed, viewed or checked with no
robot file at hand. :meth:`PlanResult.to_dict` writes it, :func:`plan_from_dict` (and
:func:`load_plan`) read it, under one set of rules for every reader:

- unknown keys are errors, numbers are finite (JSON has no infinity: unknown metrics are ``null``);
- ``robot`` is validated as a robot file and ``robot_hash`` must be its hash;
- every waypoint has ``t`` and one ``{s, kappa, phi}`` a section of the robot (``tip`` and
  ``redundancy`` as the planner writes them, optional for hand-made trajectories);
- times never decrease (a waypoint that does not move may share the previous one's time);
- a ``SUCCESS`` plan has at least one waypoint.
"""

from __future__ import annotations

import json
import math
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from trunkplan.kinematics import Robot

from .common import kind_of, read_json
from .errors import InputError, join_field
from .robot import robot_from_mapping, robot_hash, robot_to_mapping, short_hash
from .status import PlanStatus

if TYPE_CHECKING:
    from ._plan_schema import PlanFile, WaypointFile

METRICS = ("planning_time", "min_clearance", "path_length", "max_tip_error", "duration", "angle_error")

#: the schema's names, importable from here as before (PEP 562): importing this module does not import pydantic
_SCHEMA_NAMES = frozenset({"WaypointFile", "SceneRefFile", "MetricsFile", "PlanFile"})


def __getattr__(name: str):
    if name in _SCHEMA_NAMES:
        from . import _plan_schema

        return getattr(_plan_schema, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass
class Waypoint:
    """One time-stamped posture: t [s], tip (3,) [m], sections (s, κ, φ), redundancy by name."""

    t: float
    tip: list[float] | None
    sections: list[dict[str, float]]
    redundancy: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"t": self.t}
        if self.tip is not None:
            out["tip"] = self.tip
        out["sections"] = self.sections
        out["redundancy"] = self.redundancy
        return out


@dataclass(frozen=True)
class SceneRef:
    """Which scene a plan was made in: its name, revision and content hash (:func:`formats.scene_hash`)."""

    name: str
    revision: int
    hash: str

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "revision": self.revision, "hash": self.hash}


@dataclass
class PlanResult:
    """A plan document: outcome of :func:`planner.plan`, ``to_dict`` is the wire format of ARCHITECTURE.md §5.

    robot : kinematics.Robot — the robot planned for (written out in full, with its hash)
    scene : SceneRef or None — the scene planned in (None only for hand-made documents)
    cost : objective cost, used to pick the best of several attempts; not serialized
    """

    status: PlanStatus
    detail: str
    mode: str
    planner: str
    robot: Robot
    links: list[float] = field(default_factory=list)
    trajectory: list[Waypoint] = field(default_factory=list)
    metrics: dict[str, float | None] = field(default_factory=dict)
    id: str = field(default_factory=lambda: uuid.uuid4().hex)
    cost: float | None = None
    scene: SceneRef | None = None

    def __post_init__(self) -> None:
        self.status = PlanStatus(self.status)  # ValueError for an unknown status: a bug in the caller
        if not isinstance(self.robot, Robot):
            raise TypeError(f"robot: expected a kinematics.Robot, got {type(self.robot).__name__}")
        for k in METRICS:
            self.metrics.setdefault(k, None)

    @property
    def success(self) -> bool:
        return self.status == PlanStatus.SUCCESS

    @property
    def robot_hash(self) -> str:
        return robot_hash(self.robot)

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "status": str(self.status),
            "detail": self.detail,
            "mode": self.mode,
            "planner": self.planner,
            "robot": robot_to_mapping(self.robot),
            "robot_hash": self.robot_hash,
            "scene": None if self.scene is None else self.scene.to_dict(),
            "links": self.links,
            "trajectory": [w.to_dict() for w in self.trajectory],
            # JSON has no infinity: a scene without obstacles has min_clearance null
            "metrics": {k: _finite_or_none(self.metrics[k]) for k in METRICS},
        }

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    @classmethod
    def from_dict(cls, data: Any, source: str | Path = "plan") -> PlanResult:
        return plan_from_dict(data, source)

    # --- arrays for the consumers ---------------------------------------------------------------
    def times(self) -> np.ndarray:
        """Waypoint times, shape (K,) [s]."""
        return np.array([w.t for w in self.trajectory], dtype=float)

    def sections_array(self) -> np.ndarray:
        """Waypoint postures, shape (K, n, 3): (s, kappa, phi) per section."""
        return np.array([[[q["s"], q["kappa"], q["phi"]] for q in w.sections] for w in self.trajectory], dtype=float)

    def require_trajectory(self, source: str | Path = "plan") -> None:
        """Raise InputError unless this is a SUCCESS plan with waypoints (what execute and view need)."""
        if not self.success:
            raise InputError(source, "status", f"the plan's status is {self.status}"
                             f"{': ' + self.detail if self.detail else ''}; only a SUCCESS plan has a trajectory")


PlanDocument = PlanResult


def _finite_or_none(v):
    return v if v is None or math.isfinite(v) else None


def _waypoints(models: list[WaypointFile], n: int | None, source, prefix: str) -> list[Waypoint]:
    out = []
    prev = None
    for k, w in enumerate(models):
        where = join_field(prefix, f"[{k}]")
        if n is not None and len(w.sections) != n:
            raise InputError(source, f"{where}.sections", f"expected {n} sections (the robot has {n}), "
                             f"got {len(w.sections)}")
        if n is None and out and len(w.sections) != len(out[0].sections):
            raise InputError(source, f"{where}.sections", f"expected {len(out[0].sections)} sections like the "
                             f"first waypoint, got {len(w.sections)}")
        if prev is not None and w.t < prev:
            raise InputError(source, f"{where}.t", f"times must not decrease, got {prev} then {w.t}")
        prev = w.t
        out.append(Waypoint(float(w.t), None if w.tip is None else [float(v) for v in w.tip],
                            [{"s": float(q.s), "kappa": float(q.kappa), "phi": float(q.phi)} for q in w.sections],
                            {k2: float(v) for k2, v in w.redundancy.items()}))
    return out


def waypoints_from_list(data: Any, source: str | Path = "trajectory", prefix: str = "", n: int | None = None,
                        ) -> list[Waypoint]:
    """Validate a list of waypoints under the plan document's rules (``n``: sections required)."""
    if not isinstance(data, list) or not data:
        raise InputError(source, prefix or None, "expected a non-empty list of waypoints "
                         f"{{t, sections: [{{s, kappa, phi}}, ...]}}, got {kind_of(data)}"
                         f"{'' if not isinstance(data, list) else ' (empty)'}")
    from ._plan_schema import WaypointFile
    from .schema import validate

    models = [validate(WaypointFile, wp, source, join_field(prefix, f"[{k}]"), "waypoint mapping")
              for k, wp in enumerate(data)]
    return _waypoints(models, n, source, prefix)


def plan_from_dict(data: Any, source: str | Path = "plan") -> PlanResult:
    """Validate a plan document (ARCHITECTURE.md §5) and build the :class:`PlanResult`. Raises InputError."""
    from ._plan_schema import PlanFile
    from .schema import validate

    model: PlanFile = validate(PlanFile, data, source, "", "plan document (a JSON object)")
    robot = robot_from_mapping(model.robot, source, "robot")
    digest = robot_hash(robot)
    if model.robot_hash != digest:
        raise InputError(source, "robot_hash", f"{short_hash(model.robot_hash)}… is not the hash of the plan's robot "
                         f"{robot.name!r} ({short_hash(digest)}…): the document was altered")
    trajectory = _waypoints(model.trajectory, robot.n, source, "trajectory")
    if model.links and len(model.links) != robot.n:
        raise InputError(source, "links", f"expected {robot.n} chord lengths (one a section of robot "
                         f"{robot.name!r}), got {len(model.links)}")
    _tips_match(model.trajectory, robot, source)
    if model.status == PlanStatus.SUCCESS and not trajectory:
        raise InputError(source, "trajectory", "a SUCCESS plan needs at least one waypoint")
    scene = None if model.scene is None else SceneRef(model.scene.name, model.scene.revision, model.scene.hash)
    metrics = model.metrics.model_dump()
    return PlanResult(model.status, model.detail, model.mode, model.planner, robot, [float(v) for v in model.links],
                      trajectory, metrics, model.id, None, scene)


#: How far a waypoint's ``tip`` may be from the tip of its sections [m] (written to 1e-9 m and
#: better: anything more is a hand edit that would show one tip and move the trunk to another)
TIP_MATCH = 1e-6


def _tips_match(waypoints, robot: Robot, source) -> None:
    """A waypoint's optional ``tip`` is the tip of its sections (forward kinematics of them all at once)."""
    rows = [(i, w) for i, w in enumerate(waypoints) if w.tip is not None]
    if not rows:
        return
    import numpy as np
    from trunkplan.kinematics import frames_from_sections

    q = np.array([[[x.s, x.kappa, x.phi] for x in w.sections] for _, w in rows], dtype=float)
    tips = frames_from_sections(q[..., 0], q[..., 1], q[..., 2], robot.dead_lengths)[:, -1, :3, 3]
    off = np.linalg.norm(tips - np.array([w.tip for _, w in rows], dtype=float), axis=1)
    bad = np.flatnonzero(~(off <= TIP_MATCH))
    if bad.size:
        i = rows[int(bad[0])][0]
        raise InputError(source, f"trajectory[{i}].tip", f"{off[bad[0]] * 1e3:.3g} mm from the tip of the waypoint's "
                         "sections: the document was altered (or give no tip)")


def check_plan_for(plan: PlanResult, robot: Robot, source: str | Path = "plan") -> PlanResult:
    """``plan`` when it is for ``robot`` (same robot hash) and has waypoints; else InputError (the
    rule of every reader of a plan in a scene: the viewer, pictures, ``trunkplan check``)."""
    from .robot import robot_label

    if plan.robot_hash != robot_hash(robot):
        raise InputError(source, "robot_hash", f"the plan is for {robot_label(plan.robot, plan.robot_hash)}, the "
                         f"scene's robot is {robot_label(robot)}")
    if not plan.trajectory:
        raise InputError(source, "trajectory", f"empty (status {plan.status}"
                         f"{': ' + plan.detail if plan.detail else ''})")
    return plan


def load_plan(path: str | Path) -> PlanResult:
    """Read a plan document file (JSON). Raises InputError naming the file and the field."""
    return plan_from_dict(read_json(path, "plan file"), str(path))


def redundancy_dict(radii, dihedrals) -> dict[str, float]:
    """``{r1, …, r_{n−2}, theta1, …, theta_{n−1}}``; for three sections the paper's r1, θ1, θ2."""
    out = {f"r{i + 1}": float(r) for i, r in enumerate(radii)}
    out.update({f"theta{i + 1}": float(t) for i, t in enumerate(dihedrals)})
    return out
