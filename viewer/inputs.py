"""Inputs of ``view`` and ``render``: plan JSON (ARCHITECTURE.md §5), posture JSON, and what a scene's queries show.

Every problem raises :class:`InputError` naming the file (or option) and the field.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from trunkplan.kinematics import Robot, Section, forward, links_from_endpoints


class InputError(ValueError):
    """Bad plan or posture input: the message names the source and the field."""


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


def _finite(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def sections_from_json(data, where: str, n: int) -> np.ndarray:
    """(n, 3) array from ``[{s, kappa, phi}, …]`` or ``{"sections": [...]}``; errors name ``where``."""
    if isinstance(data, dict) and "sections" in data:
        data, where = data["sections"], f"{where}.sections"
    if not isinstance(data, list):
        raise InputError(f"{where}: expected a list of {{s, kappa, phi}} mappings, got {type(data).__name__}")
    if len(data) != n:
        raise InputError(f"{where}: expected {n} sections (the robot has {n}), got {len(data)}")
    out = np.empty((n, 3))
    for i, sec in enumerate(data):
        w = f"{where}[{i}]"
        if isinstance(sec, dict):
            missing = [k for k in ("s", "kappa") if k not in sec]
            if missing:
                raise InputError(f"{w}: missing {', '.join(missing)}")
            vals = (sec["s"], sec["kappa"], sec.get("phi", 0.0))
        elif isinstance(sec, list) and len(sec) == 3:
            vals = tuple(sec)
        else:
            raise InputError(f"{w}: expected {{s, kappa, phi}}, got {sec!r}")
        out[i] = [_finite(v, f"{w}.{k}") for v, k in zip(vals, ("s", "kappa", "phi"), strict=True)]
        if out[i, 0] < 0 or out[i, 1] < 0:
            raise InputError(f"{w}: expected s >= 0 and kappa >= 0, got s={out[i, 0]}, kappa={out[i, 1]}")
    return out


def load_plan(path: str | Path, robot: Robot) -> PlanView:
    """Read a plan result (ARCHITECTURE.md §5) for ``robot``; raise InputError naming the file and field."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: plan file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read the plan: {exc}") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not JSON: {exc}") from None
    return plan_from_mapping(data, robot, str(path))


def plan_from_mapping(data, robot: Robot, source: str = "plan") -> PlanView:
    """Validate an already parsed plan result (e.g. ``PlanResult.to_dict()``)."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a plan result object, got {type(data).__name__}")
    status = str(data.get("status", "SUCCESS"))
    name = data.get("robot")
    if name is not None and name != robot.name:
        raise InputError(f"{source}: robot: the plan is for {name!r}, the scene's robot is {robot.name!r}")
    traj = data.get("trajectory")
    if not isinstance(traj, list):
        raise InputError(f"{source}: trajectory: expected a list of waypoints, got {type(traj).__name__}")
    if not traj:
        detail = data.get("detail", "")
        raise InputError(f"{source}: trajectory: empty (status {status}{': ' + detail if detail else ''})")
    times = np.empty(len(traj))
    secs = np.empty((len(traj), robot.n, 3))
    for k, wp in enumerate(traj):
        where = f"{source}: trajectory[{k}]"
        if not isinstance(wp, dict):
            raise InputError(f"{where}: expected a waypoint object, got {wp!r}")
        times[k] = _finite(wp.get("t"), f"{where}.t")
        secs[k] = sections_from_json(wp.get("sections"), f"{where}.sections", robot.n)
    if np.any(np.diff(times) < 0):
        k = int(np.nonzero(np.diff(times) < 0)[0][0]) + 1
        raise InputError(f"{source}: trajectory[{k}].t: times must not decrease ({times[k - 1]} then {times[k]})")
    tips = np.array([forward(list(map(tuple, s)), robot.dead_lengths, 1).tip for s in secs])
    return PlanView(times, secs, tips, status, str(data.get("mode", "")), str(name or robot.name),
                    str(data.get("detail", "")), dict(data.get("metrics") or {}))


def parse_posture(text: str, robot: Robot, option: str = "--posture") -> np.ndarray:
    """A posture from JSON text or a JSON file path: ``[{s, kappa, phi}, …]`` or ``{"sections": […]}``."""
    stripped = text.strip()
    source = option
    if not stripped.startswith(("[", "{")):
        path = Path(stripped)
        try:
            stripped = path.read_text()
        except OSError as exc:
            raise InputError(f"{option}: expected JSON or a JSON file, cannot read {path}: {exc}") from None
        source = str(path)
    try:
        data = json.loads(stripped)
    except json.JSONDecodeError as exc:
        raise InputError(f"{source}: not JSON: {exc}") from None
    return sections_from_json(data, source, robot.n)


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
        raise InputError(f"--query: {exc.args[0]}") from None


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

    Raises SceneError or InputError naming the file and field.
    """
    from trunkplan.planner.scene import load_scene

    scene = load_scene(scene_path)
    query = pick_query(scene, query_name)
    plan = load_plan(plan_path, scene.robot) if plan_path else None
    posture = parse_posture(posture_text, scene.robot) if posture_text else None
    return scene, query, plan, posture

