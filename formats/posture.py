"""Posture lists: one posture is a list of sections base first, each ``{s, kappa, phi}`` (``phi``
defaults to 0) or ``[s, kappa, phi]``; ``{"sections": [...]}`` wraps one. Several postures are a
list of those, ``{"postures": [...]}``, or a plan document (each trajectory waypoint).

Every section is validated by the same schema as a scene's ``start`` sections (s ≥ 0,
kappa ≥ 0, finite numbers, no unknown keys).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ._scene_schema import SectionState
from .common import kind_of, parse_json, read_json
from .errors import InputError, join_field
from .schema import validate


def _is_section(x) -> bool:
    """Whether ``x`` is meant as one section (a mapping with s or kappa, or a list of scalars), so
    that a list of them is one posture; a bad one (``[0.33, "x", 0]``, four numbers) is then
    reported at its own index, not read as a posture of numbers."""
    if isinstance(x, dict):
        return "s" in x or "kappa" in x
    return isinstance(x, list) and not any(isinstance(v, list | dict) for v in x)


def posture_from_json(data: Any, source: str | Path = "posture", prefix: str = "", n: int | None = None,
                      ) -> np.ndarray:
    """One posture -> array (n, 3) of (s, kappa, phi). Raises InputError naming source and field."""
    if isinstance(data, dict) and set(data) == {"sections"}:
        data, prefix = data["sections"], join_field(prefix, "sections")
    if not isinstance(data, list) or not data:
        raise InputError(source, prefix or None, "expected a non-empty list of sections {s, kappa, phi} or "
                         f"[s, kappa, phi], got {kind_of(data)}")
    if n is not None and len(data) != n:
        raise InputError(source, prefix or None, f"expected {n} sections (the robot has {n}), got {len(data)}")
    out = np.empty((len(data), 3))
    for i, sec in enumerate(data):
        where = join_field(prefix, f"[{i}]")
        if isinstance(sec, list):
            if len(sec) != 3:
                raise InputError(source, where, f"expected [s, kappa, phi], got {len(sec)} numbers")
            sec = dict(zip(("s", "kappa", "phi"), sec, strict=True))
        q = validate(SectionState, sec, source, where, "section {s, kappa, phi}")
        out[i] = (q.s, q.kappa, q.phi)
    return out


def postures_from_json(data: Any, source: str | Path = "postures", n: int | None = None,
                       robot=None) -> list[np.ndarray]:
    """One or several postures, or a plan document's waypoints -> list of arrays (n, 3).

    robot : kinematics.Robot, optional — a plan document must be for it (robot hash) and have waypoints
    """
    if isinstance(data, dict) and "trajectory" in data:
        from .plan import check_plan_for, plan_from_dict

        plan = plan_from_dict(data, source)
        if robot is not None:
            check_plan_for(plan, robot, source)
        if n is not None and plan.robot.n != n:
            raise InputError(source, "robot", f"the plan's robot {plan.robot.name!r} has {plan.robot.n} sections, "
                             f"expected {n}")
        return list(plan.sections_array())
    if isinstance(data, dict) and set(data) == {"postures"}:
        return _many(data["postures"], source, "postures", n)
    if isinstance(data, dict) and set(data) == {"sections"}:
        return [posture_from_json(data, source, "", n)]
    if isinstance(data, list) and data and all(_is_section(x) for x in data):
        return [posture_from_json(data, source, "", n)]
    if isinstance(data, list) and data:
        return _many(data, source, "", n)
    raise InputError(source, None, "expected a posture (a list of sections), a list of postures, "
                     "{\"sections\": …}, {\"postures\": …} or a plan document")


#: Postures of one list at most (each is checked one at a time: ~0.5 ms apiece)
MAX_POSTURES = 10_000


def _many(items, source, prefix: str, n: int | None) -> list[np.ndarray]:
    if not isinstance(items, list) or not items:
        raise InputError(source, prefix or None, "expected a non-empty list of postures")
    if len(items) > MAX_POSTURES:
        raise InputError(source, prefix or None, f"{len(items)} postures, over the limit of {MAX_POSTURES} a list")
    return [posture_from_json(p, source, join_field(prefix, f"[{i}]"), n) for i, p in enumerate(items)]


def read_posture_text(text: str, option: str = "--posture") -> tuple[Any, str]:
    """Parse JSON given as text or as the path of a JSON file -> (data, source)."""
    stripped = text.strip()
    if stripped.startswith(("[", "{")):
        return parse_json(stripped, option), option
    return read_json(Path(stripped), "posture file"), stripped
