"""Robot files (``trunkplan-robot/1``, ARCHITECTURE.md §4) -> :class:`kinematics.Robot`.

A robot is named (``octarm-vi`` -> ``<robots folder>/octarm-vi.yaml``), given as a path, or given
inline as a mapping inside a scene. The schema is validated with pydantic; the domain
type stays the plain :class:`kinematics.Robot`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator
from trunkplan import locations
from trunkplan.kinematics import ActuatorSpec, Robot, SectionSpec

from .files import Finite, NonNegative, Positive, SceneError, Strict, raise_validation, read_yaml

ROBOT_FORMAT = "trunkplan-robot/1"

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


class SectionFile(Strict):
    name: str | None = None
    length: tuple[NonNegative, NonNegative] = Field(description="arc-length limits s_min, s_max [m]")
    max_curvature: NonNegative
    radius: Positive
    dead_length: NonNegative = 0.0

    @model_validator(mode="after")
    def _consistent(self) -> SectionFile:
        lo, hi = self.length
        if lo > hi:
            raise ValueError(f"length: expected s_min <= s_max, got [{lo}, {hi}]")
        if hi <= 0:
            raise ValueError("length: s_max must be > 0")
        if self.radius * self.max_curvature >= 1.0:
            # a tube thicker than its bend radius folds into itself: no physical trunk does that
            raise ValueError(
                f"radius * max_curvature = {self.radius * self.max_curvature:.3g}: the tube radius must be "
                "smaller than the tightest bend radius 1/max_curvature"
            )
        return self


class ActuatorsFile(Strict):
    angles_deg: list[Finite] = Field(min_length=3)
    ring_radius: list[Positive] | Positive
    pressure_kpa: tuple[Finite, Finite]
    speed: Positive
    acceleration: Positive
    calibration: dict[str, Any] | None = None

    @field_validator("pressure_kpa")
    @classmethod
    def _ordered(cls, v: tuple[float, float]) -> tuple[float, float]:
        if v[0] >= v[1]:
            raise ValueError(f"expected [low, high] with low < high, got {list(v)}")
        return v


class RobotFile(Strict):
    format: Literal["trunkplan-robot/1"]
    name: str
    description: str = ""
    assumptions: list[str] | str | None = None
    sections: list[SectionFile] = Field(min_length=1)
    actuators: ActuatorsFile | None = None

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not _NAME.match(v):
            raise ValueError(f"expected letters, digits, '-', '_' or '.', got {v!r}")
        return v


def robot_from_mapping(data: Any, source: str | Path | None = None, prefix: str = "") -> Robot:
    """Validate a ``trunkplan-robot/1`` mapping and build the :class:`kinematics.Robot`.

    Parameters
    ----------
    data : mapping — the parsed YAML
    source : str or Path, optional — named in error messages
    prefix : str — field path of the mapping inside a larger file (``"robot"`` for inline robots)
    """
    if not isinstance(data, Mapping):
        raise SceneError(source, prefix or None, f"expected a robot mapping, got {type(data).__name__}")
    try:
        model = RobotFile.model_validate(dict(data))
    except ValidationError as exc:
        raise_validation(exc, source, prefix)
    sections = tuple(
        SectionSpec(
            name=sec.name or f"section{i + 1}",
            s_min=sec.length[0],
            s_max=sec.length[1],
            kappa_max=sec.max_curvature,
            radius=sec.radius,
            dead_length=sec.dead_length,
        )
        for i, sec in enumerate(model.sections)
    )
    actuators = None
    if model.actuators is not None:
        a = model.actuators
        rings = a.ring_radius if isinstance(a.ring_radius, list) else [a.ring_radius] * len(sections)
        if len(rings) != len(sections):
            path = (prefix + "." if prefix else "") + "actuators.ring_radius"
            raise SceneError(source, path, f"expected {len(sections)} radii (one a section), got {len(rings)}")
        if any(r >= sec.radius for r, sec in zip(rings, sections, strict=True)):
            path = (prefix + "." if prefix else "") + "actuators.ring_radius"
            raise SceneError(source, path, "each actuator ring must lie inside its section's tube radius")
        actuators = ActuatorSpec(
            angles_deg=tuple(a.angles_deg),
            ring_radius=tuple(rings),
            pressure_kpa=tuple(a.pressure_kpa),
            speed=a.speed,
            acceleration=a.acceleration,
            calibration=a.calibration,
        )
    extra = {"assumptions": model.assumptions} if model.assumptions is not None else {}
    if source is not None:
        extra["source"] = str(source)
    return Robot(model.name, sections, actuators, model.description, extra)


def robot_names(robots_dir: str | Path | None = None) -> list[str]:
    """Names of the robot files in ``robots_dir`` (default :func:`trunkplan.locations.robots_dir`)."""
    d = Path(robots_dir) if robots_dir is not None else locations.robots_dir()
    return sorted(p.stem for p in d.glob("*.yaml")) if d.is_dir() else []


def load_robot(path_or_name: str | Path, robots_dir: str | Path | None = None) -> Robot:
    """Load a robot by file path or by name.

    Parameters
    ----------
    path_or_name : str or Path — a ``.yaml`` path, or a name looked up as ``robots_dir/NAME.yaml``
    robots_dir : str or Path, optional — where names are looked up (default :func:`trunkplan.locations.robots_dir`)

    Raises
    ------
    SceneError
        Unknown robot name, unreadable or malformed file, or a schema violation.
    """
    p = Path(path_or_name)
    if p.suffix in (".yaml", ".yml") or p.is_file():
        path = p
    else:
        name = str(path_or_name)
        d = Path(robots_dir) if robots_dir is not None else locations.robots_dir()
        path = d / f"{name}.yaml"
        if not _NAME.match(name) or not path.is_file():
            known = ", ".join(robot_names(d)) or "none"
            raise SceneError(d, "robot", f"unknown robot {name!r} (known: {known})")
    data = read_yaml(path)
    robot = robot_from_mapping(data, path)
    if p.suffix not in (".yaml", ".yml") and robot.name != p.name:
        raise SceneError(path, "name", f"file is named {p.name!r} but declares robot {robot.name!r}")
    return robot


def robot_to_mapping(robot: Robot) -> dict[str, Any]:
    """Inverse of :func:`robot_from_mapping` (for inline robots in exported scenes)."""
    out: dict[str, Any] = {"format": ROBOT_FORMAT, "name": robot.name}
    if robot.description:
        out["description"] = robot.description
    out["sections"] = [
        {"name": s.name, "length": [s.s_min, s.s_max], "max_curvature": s.kappa_max, "radius": s.radius,
         "dead_length": s.dead_length}
        for s in robot.sections
    ]
    a = robot.actuators
    if a is not None:
        out["actuators"] = {"angles_deg": list(a.angles_deg), "ring_radius": list(a.ring_radius),
                            "pressure_kpa": list(a.pressure_kpa), "speed": a.speed, "acceleration": a.acceleration}
        if a.calibration is not None:
            out["actuators"]["calibration"] = dict(a.calibration)
    return out

