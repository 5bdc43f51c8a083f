"""Robot files (``trunkplan-robot/1``, ARCHITECTURE.md §4) <-> :class:`kinematics.Robot`, and robot identity.

A robot is named (``octarm-vi`` -> ``<robots folder>/octarm-vi.yaml``), given as a path, or
given inline as a mapping (inside a scene, or the ``robot`` of a plan document). One schema,
validated with pydantic, for every reader; the domain type stays the plain
:class:`kinematics.Robot`.

**Identity.** :func:`robot_definition` is the normalized mapping of a robot (every default
filled in, ``ring_radius`` one number a section, numbers as floats); :func:`robot_hash` is the
SHA-256 hex of its canonical JSON (sorted keys, no whitespace, floats as Python's repr). Two
files that describe the same robot (key order, ``ring_radius: 0.02`` vs ``[0.02, 0.02]``,
``1`` vs ``1.0``) have the same hash; any changed number changes it.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from trunkplan import locations
from trunkplan.kinematics import ActuatorSpec, Robot, SectionSpec

from .common import MAX_NAME, read_yaml, sha256_hex
from .errors import InputError, join_field

ROBOT_FORMAT = "trunkplan-robot/1"
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
MAX_SECTIONS = 64  #: sections of one robot
MAX_ACTUATORS = 16  #: actuators of one section
MAX_PRESSURE_KPA = 1e5  #: |pressure| [kPa] (1 GPa: no pneumatic or hydraulic trunk comes near)
MAX_SPEED = 100.0  #: actuator speed [m/s]
MAX_ACCELERATION = 1e4  #: actuator acceleration [m/s^2]
#: The slowest actuator limits [m/s, m/s^2]: below, a plan's duration runs past what a plan
#: document holds (a speed of 1e-300 timed a path to 1e299 s, which no reader accepted).
MIN_SPEED = 1e-4
MIN_ACCELERATION = 1e-4


def is_robot_name(name: str) -> bool:
    """A robot name (never a path): letters, digits, ``_ - .``, at most :data:`MAX_NAME` characters, no ``..``."""
    return isinstance(name, str) and len(name) <= MAX_NAME and ".." not in name and bool(NAME.match(name))


#: the schema's names, importable from here as before (PEP 562): importing this module does not import pydantic
_SCHEMA_NAMES = frozenset({"SectionFile", "PerActuator", "CalibrationFile", "ActuatorsFile", "RobotFile", "Pressure",
                           "Gain"})


def __getattr__(name: str):
    if name in _SCHEMA_NAMES:
        from . import _robot_schema

        return getattr(_robot_schema, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _per_actuator(value, n: int, m: int, source, where: str) -> list:
    """Check a calibration value's shape against n sections x m actuators; returns it as floats."""
    if isinstance(value, int | float):
        return float(value)
    if all(isinstance(v, int | float) for v in value):
        if len(value) != n:
            raise InputError(source, where, f"expected a number, {n} numbers (one a section) or {n} lists of {m} "
                             f"(one an actuator), got {len(value)} numbers")
        return [float(v) for v in value]
    if len(value) != n or any(not isinstance(row, list) or len(row) != m for row in value):
        raise InputError(source, where, f"expected a number, {n} numbers (one a section) or {n} lists of {m} "
                         "(one an actuator)")
    return [[float(v) for v in row] for row in value]


def _floats(x) -> Any:
    if isinstance(x, list):
        return [_floats(v) for v in x]
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) else x


def _gains_positive(gain) -> bool:
    flat = gain if isinstance(gain, list) else [gain]
    return all(_gains_positive(g) if isinstance(g, list) else g > 0 for g in flat)


def robot_from_mapping(data: Any, source: str | Path | None = None, prefix: str = "") -> Robot:
    """Validate a ``trunkplan-robot/1`` mapping and build the :class:`kinematics.Robot`.

    Parameters
    ----------
    data : mapping — the parsed YAML or JSON
    source : str or Path, optional — named in error messages
    prefix : str — field path of the mapping inside a larger document (``"robot"`` for inline robots)

    Raises
    ------
    InputError
        Naming ``source``, the dotted field and the problem.
    """
    from ._robot_schema import RobotFile
    from .schema import validate

    model: RobotFile = validate(RobotFile, data, source, prefix, "robot mapping")
    sections = tuple(
        SectionSpec(
            name=sec.name or f"section{i + 1}",
            s_min=float(sec.length[0]),
            s_max=float(sec.length[1]),
            kappa_max=float(sec.max_curvature),
            radius=float(sec.radius),
            dead_length=float(sec.dead_length),
        )
        for i, sec in enumerate(model.sections)
    )
    actuators = None
    if model.actuators is not None:
        a = model.actuators
        rings = a.ring_radius if isinstance(a.ring_radius, list) else [a.ring_radius] * len(sections)
        where = join_field(prefix, "actuators.ring_radius")
        if len(rings) != len(sections):
            raise InputError(source, where, f"expected {len(sections)} radii (one a section), got {len(rings)}")
        if any(r >= sec.radius for r, sec in zip(rings, sections, strict=True)):
            raise InputError(source, where, "each actuator ring must lie inside its section's tube radius")
        calibration = None
        if a.calibration is not None:
            n, m = len(sections), len(a.angles_deg)
            c = a.calibration
            at = join_field(prefix, "actuators.calibration")
            gain = _per_actuator(c.gain_kpa_per_m, n, m, source, f"{at}.gain_kpa_per_m")
            offset = _per_actuator(c.offset_kpa, n, m, source, f"{at}.offset_kpa")
            if not _gains_positive(gain):
                raise InputError(source, f"{at}.gain_kpa_per_m", "expected positive gains (pressure extends)")
            calibration = {"model": c.model, "gain_kpa_per_m": gain, "offset_kpa": offset}
        actuators = ActuatorSpec(
            angles_deg=tuple(float(v) for v in a.angles_deg),
            ring_radius=tuple(float(r) for r in rings),
            pressure_kpa=(float(a.pressure_kpa[0]), float(a.pressure_kpa[1])),
            speed=float(a.speed),
            acceleration=float(a.acceleration),
            calibration=calibration,
        )
    extra: dict[str, Any] = {}
    if model.assumptions is not None:
        extra["assumptions"] = [model.assumptions] if isinstance(model.assumptions, str) else list(model.assumptions)
    if source is not None:
        extra["source"] = str(source)
    return Robot(model.name, sections, actuators, model.description, extra)


def robot_to_mapping(robot: Robot) -> dict[str, Any]:
    """The normalized ``trunkplan-robot/1`` mapping of ``robot`` (inverse of :func:`robot_from_mapping`).

    Every default is written out, numbers are floats, ``ring_radius`` is one number a section:
    this is the robot's *definition*, the input of :func:`robot_hash`.
    """
    out: dict[str, Any] = {"format": ROBOT_FORMAT, "name": robot.name, "description": robot.description or ""}
    assumptions = robot.extra.get("assumptions") if robot.extra else None
    if assumptions:
        out["assumptions"] = [assumptions] if isinstance(assumptions, str) else [str(a) for a in assumptions]
    out["sections"] = [
        {"name": s.name, "length": [float(s.s_min), float(s.s_max)], "max_curvature": float(s.kappa_max),
         "radius": float(s.radius), "dead_length": float(s.dead_length)}
        for s in robot.sections
    ]
    a = robot.actuators
    if a is not None:
        out["actuators"] = {"angles_deg": _floats(list(a.angles_deg)), "ring_radius": _floats(list(a.ring_radius)),
                            "pressure_kpa": _floats(list(a.pressure_kpa)), "speed": float(a.speed),
                            "acceleration": float(a.acceleration)}
        if a.calibration is not None:
            cal = dict(a.calibration)
            out["actuators"]["calibration"] = {"model": cal.get("model", "affine"),
                                               **{k: _floats(v) for k, v in cal.items() if k != "model"}}
    return out


robot_definition = robot_to_mapping


def robot_hash(robot: Robot | Mapping) -> str:
    """SHA-256 hex of the canonical JSON of the robot's definition (:func:`robot_to_mapping`).

    ``robot`` may be a :class:`kinematics.Robot` or a ``trunkplan-robot/1`` mapping (validated first).
    """
    if not isinstance(robot, Robot):
        robot = robot_from_mapping(robot)
    return sha256_hex(robot_to_mapping(robot))


def short_hash(digest: str) -> str:
    """The first 12 hex digits, for messages."""
    return digest[:12]


def robot_label(robot: Robot, digest: str | None = None) -> str:
    """``'octarm-vi' (robot hash 3f2a…)`` for messages that must tell two robots apart."""
    return f"{robot.name!r} (robot hash {short_hash(digest or robot_hash(robot))})"


def robot_names(robots_dir: str | Path | None = None) -> list[str]:
    """Names of the robot files in ``robots_dir`` (default :func:`trunkplan.locations.robots_dir`)."""
    d = Path(robots_dir) if robots_dir is not None else locations.robots_dir()
    return sorted(p.stem for p in d.glob("*.yaml")) if d.is_dir() else []


def robot_file(name: str, robots_dir: str | Path | None = None, source: str = "robot", field: str = "") -> Path:
    """The file of the robot called ``name``; an unknown name raises InputError listing the known ones."""
    d = Path(robots_dir) if robots_dir is not None else locations.robots_dir()
    known = ", ".join(robot_names(d)) or "none"
    if not is_robot_name(name):
        shown = name if len(name) <= 40 else name[:37] + "..."
        raise InputError(source, field, f"{shown!r} is not a robot name (letters, digits, '_', '-', '.', at most "
                         f"{MAX_NAME} characters; never a path); known: {known}")
    path = d / f"{name}.yaml"
    if not path.is_file():
        raise InputError(source, field, f"unknown robot {name!r} (known: {known})")
    return path


def load_robot(path_or_name: str | Path, robots_dir: str | Path | None = None) -> Robot:
    """Load a robot by file path or by name.

    Parameters
    ----------
    path_or_name : str or Path — a ``.yaml`` path, or a name looked up as ``robots_dir/NAME.yaml``
    robots_dir : str or Path, optional — where names are looked up (default :func:`trunkplan.locations.robots_dir`)

    Raises
    ------
    InputError
        Unknown robot name, unreadable or malformed file, or a schema violation.
    """
    p = Path(path_or_name)
    path = p if p.suffix in (".yaml", ".yml") or p.is_file() else robot_file(str(path_or_name), robots_dir)
    robot = robot_from_mapping(read_yaml(path), path)
    if p.suffix not in (".yaml", ".yml") and robot.name != p.name:
        raise InputError(path, "name", f"file is named {p.name!r} but declares robot {robot.name!r}")
    return robot
