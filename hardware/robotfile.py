"""A minimal reader of ``trunkplan-robot/1`` files (ARCHITECTURE.md §4) for the hardware commands.

hardware may not import planner, whose loader is the full one; this builds the same
:class:`kinematics.Robot` from the fields hardware needs and names file and field on bad input.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import yaml
from trunkplan.kinematics import ActuatorSpec, Robot, SectionSpec

FORMAT = "trunkplan-robot/1"


class RobotFileError(ValueError):
    """A robot file is missing, unreadable or has a bad field; the message names both."""


def _num(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where}: expected a number, got {value!r}")
    return float(value)


def _nums(value, where: str, count: int | None = None) -> tuple[float, ...]:
    if not isinstance(value, list | tuple) or (count is not None and len(value) != count):
        want = f"a list of {count} numbers" if count else "a list of numbers"
        raise ValueError(f"{where}: expected {want}, got {value!r}")
    return tuple(_num(v, f"{where}[{i}]") for i, v in enumerate(value))


def robot_from_mapping(data: Mapping) -> Robot:
    """Build a :class:`kinematics.Robot` from a parsed ``trunkplan-robot/1`` mapping."""
    if not isinstance(data, Mapping):
        raise ValueError(f"expected a mapping at the top, got {type(data).__name__}")
    if data.get("format") != FORMAT:
        raise ValueError(f"format: expected {FORMAT!r}, got {data.get('format')!r}")
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ValueError(f"name: expected a non-empty string, got {name!r}")
    raw_sections = data.get("sections")
    if not isinstance(raw_sections, list) or not raw_sections:
        raise ValueError(f"sections: expected a non-empty list, got {raw_sections!r}")
    sections = []
    for i, sec in enumerate(raw_sections):
        where = f"sections[{i}]"
        if not isinstance(sec, Mapping):
            raise ValueError(f"{where}: expected a mapping, got {sec!r}")
        for key in ("length", "max_curvature", "radius"):
            if key not in sec:
                raise ValueError(f"{where}.{key}: missing")
        s_min, s_max = _nums(sec["length"], f"{where}.length", 2)
        sections.append(SectionSpec(
            name=str(sec.get("name", f"section{i + 1}")), s_min=s_min, s_max=s_max,
            kappa_max=_num(sec["max_curvature"], f"{where}.max_curvature"),
            radius=_num(sec["radius"], f"{where}.radius"),
            dead_length=_num(sec.get("dead_length", 0.0), f"{where}.dead_length"),
        ))
    actuators = None
    if (act := data.get("actuators")) is not None:
        if not isinstance(act, Mapping):
            raise ValueError(f"actuators: expected a mapping, got {act!r}")
        for key in ("angles_deg", "ring_radius", "pressure_kpa", "speed", "acceleration"):
            if key not in act:
                raise ValueError(f"actuators.{key}: missing")
        actuators = ActuatorSpec(
            angles_deg=_nums(act["angles_deg"], "actuators.angles_deg"),
            ring_radius=_nums(act["ring_radius"], "actuators.ring_radius", len(sections)),
            pressure_kpa=_nums(act["pressure_kpa"], "actuators.pressure_kpa", 2),
            speed=_num(act["speed"], "actuators.speed"),
            acceleration=_num(act["acceleration"], "actuators.acceleration"),
            calibration=act.get("calibration"),
        )
    return Robot(name=name, sections=tuple(sections), actuators=actuators,
                 description=str(data.get("description", "")))


def load_robot(path: str | Path) -> Robot:
    """Read a robot file. Raises :class:`RobotFileError` naming the file and the field."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise RobotFileError(f"{path}: cannot read robot file: {exc.strerror or exc}") from exc
    except yaml.YAMLError as exc:
        raise RobotFileError(f"{path}: not valid YAML: {exc}") from exc
    try:
        robot = robot_from_mapping(data)
        if robot.actuators is not None:
            from .model import OctArmModel  # validates the calibration and layout now, not mid-stream

            OctArmModel(robot)
        return robot
    except ValueError as exc:
        raise RobotFileError(f"{path}: {exc}") from exc
