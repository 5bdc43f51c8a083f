"""The planning result (ARCHITECTURE.md §5): one type, one JSON form for the CLI and the HTTP API."""

from __future__ import annotations

import json
import math
import uuid
from dataclasses import dataclass, field
from typing import Any

STATUSES = (
    "SUCCESS",
    "PLANNING_FAILED",
    "TIMED_OUT",
    "START_STATE_IN_COLLISION",
    "START_STATE_INVALID",
    "GOAL_IN_COLLISION",
    "NO_IK_SOLUTION",
    "INVALID_GOAL",
)

METRICS = ("planning_time", "min_clearance", "path_length", "max_tip_error", "duration")


@dataclass
class Waypoint:
    """One time-stamped posture: t [s], tip (3,) [m], sections (s, κ, φ), redundancy by name."""

    t: float
    tip: list[float]
    sections: list[dict[str, float]]
    redundancy: dict[str, float]

    def to_dict(self) -> dict[str, Any]:
        return {"t": self.t, "tip": self.tip, "sections": self.sections, "redundancy": self.redundancy}


@dataclass
class PlanResult:
    """Outcome of :func:`planner.plan`; ``to_json`` is the wire format of ARCHITECTURE.md §5."""

    status: str
    detail: str
    mode: str
    planner: str
    robot: str
    links: list[float] = field(default_factory=list)
    trajectory: list[Waypoint] = field(default_factory=list)
    metrics: dict[str, float | None] = field(default_factory=dict)
    id: str = field(default_factory=lambda: uuid.uuid4().hex)
    cost: float | None = None  # objective cost, used to pick the best of several attempts; not serialized

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status: expected one of {STATUSES}, got {self.status!r}")
        for k in METRICS:
            self.metrics.setdefault(k, None)

    @property
    def success(self) -> bool:
        return self.status == "SUCCESS"

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "status": self.status,
            "detail": self.detail,
            "mode": self.mode,
            "planner": self.planner,
            "robot": self.robot,
            "links": self.links,
            "trajectory": [w.to_dict() for w in self.trajectory],
            # JSON has no infinity: a scene without obstacles has min_clearance null
            "metrics": {k: _finite_or_none(self.metrics[k]) for k in METRICS},
        }

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)


def _finite_or_none(v):
    return v if v is None or math.isfinite(v) else None


def redundancy_dict(radii, dihedrals) -> dict[str, float]:
    """``{r1, …, r_{n−2}, theta1, …, theta_{n−1}}``; for three sections the paper's r1, θ1, θ2."""
    out = {f"r{i + 1}": float(r) for i, r in enumerate(radii)}
    out.update({f"theta{i + 1}": float(t) for i, t in enumerate(dihedrals)})
    return out
