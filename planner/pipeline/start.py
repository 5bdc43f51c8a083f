"""Stage 1, the start check: the start posture fits the robot, is within its limits and collides
with nothing; with ``links: fixed`` it also lends the plan its chord lengths.

Ends the plan with START_STATE_INVALID (missing, wrong count, outside limits, fixed links without
a start) or START_STATE_IN_COLLISION (obstacle or self-contact, naming which and where).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from trunkplan.kinematics import chain_redundancy_from_endpoints, check_sections, forward

from .common import PlanningError, Request


@dataclass(frozen=True)
class Start:
    """The checked start: its sections (None for a posture query without one) and the fixed links."""

    sections: tuple | None
    fixed_links: np.ndarray | None


def links_mode(query, robot) -> str:
    """``fixed`` or ``free``: the query's choice, else free when some section can extend."""
    if query.links is not None:
        return query.links
    return "free" if any(sec.extensible for sec in robot.sections) else "fixed"


def check_start(req: Request) -> Start:
    query, robot = req.query, req.robot
    start = None if query.mode == "posture" and query.start is None else _checked(query, robot, req.checker)
    fixed = None
    if links_mode(query, robot) == "fixed":
        if start is None:
            raise PlanningError("START_STATE_INVALID", "links: fixed takes the links from a start posture; none given")
        fixed = chain_redundancy_from_endpoints(forward(start, robot.dead_lengths).boundaries)[0]
    return Start(start, fixed)


def _checked(query, robot, checker) -> tuple:
    if query.start is None:
        raise PlanningError("START_STATE_INVALID", f"mode {query.mode} needs a start posture")
    start = tuple(query.start)
    if len(start) != robot.n:
        raise PlanningError(
            "START_STATE_INVALID", f"the start has {len(start)} sections but robot {robot.name} has {robot.n}"
        )
    limits = check_sections(robot, start)
    if not limits.ok:
        raise PlanningError("START_STATE_INVALID", f"the start is outside the section limits: {limits}")
    s, kappa, phi = (np.array([getattr(sec, a) for sec in start], dtype=float) for a in ("s", "kappa", "phi"))
    if checker.is_valid(s, kappa, phi):  # the fast path's verdict (the full check agrees; tests compare them)
        return start
    res = checker.check(start)  # which obstacle or section, for the detail
    if res.in_collision or res.self_collision:
        what = "itself" if res.self_collision and not res.in_collision else f"obstacle {res.nearest_obstacle!r}"
        where = f" (section {res.section})" if getattr(res, "section", None) is not None else ""
        raise PlanningError("START_STATE_IN_COLLISION", f"the start posture collides with {what}{where}")
    return start
