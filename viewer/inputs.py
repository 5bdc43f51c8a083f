"""Inputs of ``view`` and ``render``: plan documents (ARCHITECTURE.md §5), postures, and what a scene's queries show.

Files are read by :mod:`trunkplan.formats` (the same rules as every other reader); every problem
raises :class:`trunkplan.formats.InputError` naming the file (or option) and the field.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from trunkplan.formats import (
    InputError,
    PlanResult,
    check_plan_for,
    plan_from_dict,
    posture_from_json,
    read_posture_text,
)
from trunkplan.formats import load_plan as read_plan
from trunkplan.kinematics import Robot, Section, forward, links_from_endpoints

__all__ = ["InputError", "PlanView", "load_plan", "parse_posture", "plan_from_mapping", "sections_from_json"]


@dataclass(frozen=True)
class PlanView:
    """The parts of a plan result that are drawn.

    times : ndarray, shape (w,) [s]
    sections : ndarray, shape (w, n, 3) — (s, kappa, phi) of each waypoint
    tips : ndarray, shape (w, 3) [m] — from forward kinematics (not trusted from the file)
    status, mode, robot, detail : str
    metrics : dict
    """

    times: np.ndarray
    sections: np.ndarray
    tips: np.ndarray
    status: str
    mode: str
    robot: str
    detail: str
    metrics: dict

    def __len__(self) -> int:
        return len(self.times)

    def index_at(self, t: float) -> int:
        """Waypoint at or just before time ``t``."""
        return int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 1))

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])


def sections_from_json(data, where: str, n: int) -> np.ndarray:
    """(n, 3) array from a posture (``[{s, kappa, phi}, …]``, ``[[s, kappa, phi], …]`` or ``{"sections": [...]}``)."""
    return posture_from_json(data, where, "", n)


def load_plan(path: str | Path, robot: Robot) -> PlanView:
    """Read a plan document (ARCHITECTURE.md §5) for ``robot``; raise InputError naming the file and field."""
    return _view(read_plan(path), robot, str(path))


def plan_from_mapping(data, robot: Robot, source: str = "plan") -> PlanView:
    """Validate an already parsed plan document (e.g. ``PlanResult.to_dict()``) for ``robot``."""
    return _view(plan_from_dict(data, source), robot, source)


def _view(plan: PlanResult, robot: Robot, source: str) -> PlanView:
    check_plan_for(plan, robot, source)
    secs = plan.sections_array()
    tips = np.array([forward(list(map(tuple, q)), robot.dead_lengths, 1).tip for q in secs])
    return PlanView(plan.times(), secs, tips, str(plan.status), plan.mode, plan.robot.name, plan.detail,
                    dict(plan.metrics))


def parse_posture(text: str, robot: Robot, option: str = "--posture") -> np.ndarray:
    """A posture from JSON text or a JSON file path: ``[{s, kappa, phi}, …]`` or ``{"sections": […]}``."""
    data, source = read_posture_text(text, option)
    return posture_from_json(data, source, "", robot.n)


def links_of(robot: Robot, sections) -> np.ndarray:
    """Chord lengths l_k between the boundaries of a posture, shape (n,) [m]."""
    fw = forward([Section(*row) for row in np.asarray(sections, dtype=float)], robot.dead_lengths, 1)
    return links_from_endpoints(fw.boundaries)


@dataclass(frozen=True)
class GoalMarks:
    """What a query asks for, as points: tip goals (k, 3), a tip path (k, 3), section-end goals (k, 3)."""

    tips: np.ndarray
    path: np.ndarray
    section_ends: np.ndarray


def goal_marks(query) -> GoalMarks:
    """The tip goal, path or section-end goal of a scene query (empty arrays where absent)."""
    empty = np.zeros((0, 3))
    g = query.goal
    tips = np.array([g.tip], dtype=float) if hasattr(g, "tip") else empty
    path = np.array(g.path, dtype=float) if hasattr(g, "path") else empty
    ends = np.array([g.point], dtype=float) if hasattr(g, "point") else empty
    return GoalMarks(tips, path, ends)


def pick_query(scene, name: str | None):
    """The query ``name`` of the scene (InputError naming the known ones), or the first one, or None."""
    if name is None:
        return scene.queries[0] if scene.queries else None
    try:
        return scene.query(name)
    except KeyError as exc:
        raise InputError("--query", None, exc.args[0]) from None


def initial_posture(scene, query=None, plan: PlanView | None = None) -> np.ndarray:
    """A posture to show first: the plan's first waypoint, else the query's start, else straight."""
    from .geometry import straight_posture

    if plan is not None:
        return plan.sections[0].copy()
    if query is not None and query.start is not None:
        return np.array([tuple(s) for s in query.start], dtype=float)
    return np.array(straight_posture(scene.robot), dtype=float)


def load_inputs(scene_path, query_name: str | None, plan_path, posture_text: str | None):
    """What ``view`` and ``render`` read from their arguments: (scene, query, plan, posture).

    Raises InputError naming the file and field.
    """
    from trunkplan.planner.scene import load_scene

    scene = load_scene(scene_path)
    query = pick_query(scene, query_name)
    plan = load_plan(plan_path, scene.robot) if plan_path else None
    posture = parse_posture(posture_text, scene.robot) if posture_text else None
    return scene, query, plan, posture

