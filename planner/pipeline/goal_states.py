"""Stage 2, goal sampling: the mode's search space, the start placed in it, valid goal states.

For each mode this builds the :class:`~planner.spaces.TrunkSpace` (fixed tip for ``posture`` and
``self_motion``, tip box for ``goal``, path progress for ``follow``), its
:class:`~planner.validity.Validity`, the start state (checked to reproduce the start posture),
and draws goal states in batches (:func:`planner.goals.find_goals`), ranked by the objective.

Ends the plan with START_STATE_INVALID (the start has no valid state in the space), INVALID_GOAL
(a malformed goal, a ``follow`` path that does not start at the start tip), NO_IK_SOLUTION (no
posture within the limits reaches the goal) or GOAL_IN_COLLISION (some do, every one collides).
"""

from __future__ import annotations

import math

import numpy as np
from trunkplan.kinematics import forward
from trunkplan.kinematics.direction import DirectionUnreachable

from .. import goals as samplers
from ..objectives import Objective
from ..result import redundancy_dict
from ..spaces import Polyline, TrunkSpace, backbones, snap_to_axis
from ..validity import Validity
from .common import GOAL_SHARE, PlanningError, Request, Setup, fmt
from .start import Start

#: Margin of the tip box around start and goal tips in ``goal`` mode [m].
TIP_MARGIN = 0.15

#: A start posture must be reproduced by its state within this (backbone) [m].
ROUND_TRIP = 1e-6


def sample_goals(req: Request, start: Start) -> Setup:
    setup = _SETUPS.get(req.query.mode)
    if setup is None:
        raise PlanningError("INVALID_GOAL", f"unknown mode {req.query.mode!r}")
    out = setup(req, start)
    if not out.goals.ok and out.goals.status == "NO_IK_SOLUTION" and not out.goals.chains:
        out = _within_tolerance(req, start, setup, out)  # (past the links' reach: moving nearer may help)
    if not out.goals.ok:
        raise PlanningError(out.goals.status, out.goals.detail)
    return out


#: Share of a tip goal's tolerance by which a tip no posture reaches is moved towards the base
#: before the goal is said unreachable [-].
TOLERANCE_SHARE = 0.9


def _within_tolerance(req: Request, start: Start, setup, failed: Setup) -> Setup:
    """A tip goal just past reach is reached within its tolerance: the goal region is a ball of that
    radius, so the tip moved towards the base by TOLERANCE_SHARE of it is planned instead; the
    result's tip error is measured from the goal itself and its detail says so. ``failed``
    stands when that tip is not reached either (or the goal is not a tip of a posture or goal query)."""
    import dataclasses

    query, goal = req.query, req.query.goal
    tol = float(getattr(goal, "tolerance", 0.0) or 0.0)
    if query.mode not in ("posture", "goal") or getattr(goal, "tip", None) is None or _direction(goal) is not None:
        return failed
    tip = np.asarray(goal.tip, dtype=float)
    norm = float(np.linalg.norm(tip))
    if not tol > 0 or norm <= tol:
        return failed
    nearer = tip * (1.0 - TOLERANCE_SHARE * tol / norm)
    moved_goal = dataclasses.replace(goal, tip=tuple(float(v) for v in nearer))
    moved = dataclasses.replace(req, query=dataclasses.replace(query, goal=moved_goal))
    out = setup(moved, start)
    gap = TOLERANCE_SHARE * tol
    if out.goals.status == "GOAL_IN_COLLISION":  # postures within the tolerance exist: every one collides
        out.goals.detail += (f" (the goal tip {fmt(tip)} itself is past reach; this is {gap * 1e3:.3g} mm nearer "
                             f"the base, within its tolerance)")
        return out
    if not out.goals.ok:
        return failed
    return dataclasses.replace(out, reference_tip=tip, note=(
        f"; no posture reaches the goal tip {fmt(tip)} itself: planned to {fmt(nearer)}, {gap * 1e3:.3g} mm "
        f"nearer the base, within the goal's tolerance of {tol * 1e3:.3g} mm"))


def ranker(objective: Objective, validity: Validity, start: np.ndarray | None = None):
    """Costs of candidate states ``(X, sol) -> (B,)``, lower first: how goal states are ordered."""
    space = validity.space

    def rank(X, sol):
        if objective.name == "length" and start is not None:
            # the nearest goal states first: short paths, found fast
            k = space.n_real
            da = np.abs(np.remainder(X[:, k:] - start[k:] + math.pi, 2 * math.pi) - math.pi).sum(axis=1)
            return np.linalg.norm(X[:, :k] - start[:k], axis=1) + da
        if objective.name == "clearance" and not validity.checker.obstacles:
            # every posture is infinitely clear of nothing: rank by bending instead
            return Objective("bending").posture_costs(sol.s, sol.kappa, None)
        clear = None
        if objective.name == "clearance":
            clear = np.array([validity.clearance(sol, i) for i in range(len(X))])
        return objective.posture_costs(sol.s, sol.kappa, clear)

    return rank


def _find(req: Request, validity: Validity, draw, x0, what: str):
    rank = ranker(req.objective, validity, x0)
    try:
        gs = samplers.find_goals(validity, draw, req.rng, rank, what, req.deadline(GOAL_SHARE))
    except DirectionUnreachable as exc:  # the closed form found no posture: its closest angle is in the message
        raise PlanningError("NO_IK_SOLUTION", str(exc)) from None
    if validity.expired:  # states past the deadline were never checked: no verdict on the goal
        raise req.timed_out("goal sampling")
    req.check_time("goal sampling")
    return gs


def _start_state(space: TrunkSpace, start, head=None) -> np.ndarray:
    x = space.state_from_sections(start, head)
    sol = space.solve(x[None])
    if not sol.valid[0]:
        raise PlanningError("START_STATE_INVALID", "the start posture has no valid state in the redundancy space")
    if space.head == "none":
        ref = backbones(space.robot, *(np.array([[getattr(s, a) for s in start]]) for a in ("s", "kappa", "phi")))
        got = backbones(space.robot, sol.s, sol.kappa, sol.phi)
        err = float(np.abs(ref - got).max())
        if err > ROUND_TRIP:
            raise PlanningError(
                "START_STATE_INVALID", f"the start posture is not reproduced by its redundancy (off by {err:.3g} m)"
            )
    return x


def _fixed_tip(req: Request, start: Start) -> Setup:
    """``posture`` (the goal tip) and ``self_motion`` (the start tip, held)."""
    robot, query = req.robot, req.query
    posture = query.mode == "posture"
    tip = np.asarray(query.goal.tip, dtype=float) if posture else forward(start.sections, robot.dead_lengths).tip
    if not posture:
        tip = snap_to_axis(tip)
    space = TrunkSpace(robot, "none", tip=tip, fixed_links=start.fixed_links)
    validity = Validity(space, req.checker, deadline=req.hard_deadline, stop=req.stop)
    # a posture query's start only lends its links: it is not part of the answer
    x0 = None if posture else _start_state(space, start.sections)
    if posture and _direction(query.goal) is not None:
        draw, what = _direction_draw(space, query.goal, tip, None)
    elif posture:
        draw, what = samplers.tip_sampler(space, tip, None), f"the tip {fmt(tip)}"
    else:
        draw, what = _self_motion_goal(space, query.goal, robot)
    gs = _find(req, validity, draw, x0, what)
    return Setup(space, validity, x0, gs, tip, None if posture else start.sections)


def _tip_goal(req: Request, start: Start) -> Setup:
    robot = req.robot
    target = np.asarray(req.query.goal.tip, dtype=float)
    tip0 = forward(start.sections, robot.dead_lengths).tip
    lo = np.minimum(tip0, target) - TIP_MARGIN
    hi = np.maximum(tip0, target) + TIP_MARGIN
    space = TrunkSpace(robot, "tip", fixed_links=start.fixed_links, tip_bounds=np.stack([lo, hi], axis=1))
    validity = Validity(space, req.checker, deadline=req.hard_deadline, stop=req.stop)
    x0 = _start_state(space, start.sections, tip0)
    if _direction(req.query.goal) is not None:
        draw, what = _direction_draw(space, req.query.goal, target, target)
    else:
        draw, what = samplers.tip_sampler(space, target, target), f"the tip {fmt(target)}"
    gs = _find(req, validity, draw, x0, what)
    return Setup(space, validity, x0, gs, target, start.sections)


def _direction(goal):
    """The unit direction of a direction goal, else None."""
    d = getattr(goal, "direction", None)
    return None if d is None else np.asarray(d, dtype=float)


def _direction_draw(space: TrunkSpace, goal, tip: np.ndarray, head):
    """Goal states of a direction goal (closed form, :func:`planner.goals.direction_sampler`)."""
    if space.fixed_links is not None:
        raise PlanningError("INVALID_GOAL", "a goal with a direction needs links: free (the closed-form direction "
                                            "solver varies the chord lengths)")
    d = _direction(goal)
    return (samplers.direction_sampler(space, tip, d, goal.angle_tolerance, head),
            f"the tip {fmt(tip)} with its tangent within {goal.angle_tolerance:.4g} rad of {fmt(d)}")


def _follow(req: Request, start: Start) -> Setup:
    robot, goal = req.robot, req.query.goal
    path = Polyline(np.asarray(goal.path, dtype=float))
    tip0 = forward(start.sections, robot.dead_lengths).tip
    off = float(np.linalg.norm(tip0 - path.points[0]))
    if off > goal.tolerance:
        raise PlanningError(
            "INVALID_GOAL",
            f"the path starts at {fmt(path.points[0])} but the start tip is at "
            f"{fmt(tip0)}, {off:.4g} m away (tolerance {goal.tolerance:.4g} m)",
        )
    if path.length <= 0:
        raise PlanningError("INVALID_GOAL", "the path has zero length")
    # the searched path starts exactly at the start tip (within tolerance of the given one), so the
    # start posture is the trajectory's first waypoint and every tip stays within tolerance
    searched = Polyline(np.vstack([tip0, path.points[1:]]))
    space = TrunkSpace(robot, "progress", path=searched, fixed_links=start.fixed_links)
    validity = Validity(space, req.checker, monotone=True, deadline=req.hard_deadline, stop=req.stop)
    x0 = space.state_from_sections(start.sections, 0.0)
    if not validity.state(x0):
        raise PlanningError("START_STATE_INVALID", "the start posture moved onto the path start is not valid")
    end = path.points[-1]
    gs = _find(req, validity, samplers.tip_sampler(space, end, np.array([1.0])), x0, f"the path end {fmt(end)}")
    return Setup(space, validity, x0, gs, None, start.sections, path)


def _self_motion_goal(space: TrunkSpace, goal, robot):
    n = robot.n
    if hasattr(goal, "section"):
        k = int(goal.section)
        if not 1 <= k <= n - 1:
            raise PlanningError(
                "INVALID_GOAL",
                f"section_end: section must be 1 … {n - 1} (section {n} ends at the "
                f"tip, which self_motion holds), got {k}",
            )
        return (
            samplers.section_end_sampler(space, k, goal.point),
            f"the end of section {k} at {fmt(goal.point)} with the tip held at {fmt(space.tip)}",
        )
    radii, dihedrals = tuple(goal.radii), tuple(goal.dihedrals)
    if len(radii) != max(n - 2, 0) or len(dihedrals) != n - 1:
        raise PlanningError(
            "INVALID_GOAL",
            f"redundancy: robot {robot.name} has {n} sections and takes "
            f"{max(n - 2, 0)} radii and {n - 1} dihedrals, got {len(radii)} and {len(dihedrals)}",
        )
    return (
        samplers.redundancy_sampler(space, radii, dihedrals),
        f"the redundancy {redundancy_dict(radii, dihedrals)} with the tip held at {fmt(space.tip)}",
    )


_SETUPS = {"posture": _fixed_tip, "self_motion": _fixed_tip, "goal": _tip_goal, "follow": _follow}
