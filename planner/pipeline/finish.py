"""Stage 4, finishing: the searched path becomes a checked, timed trajectory and a result.

The simplified path (else OMPL's raw one) is ended exactly on its nearest goal state, densified so
no backbone point moves more than :data:`~planner.validity.WAYPOINT_RESOLUTION` between waypoints,
and every dense state is checked again (IK, limits, collision, ``follow``'s monotone progress). The
first path that passes is time-parameterized under the actuator limits
(:func:`planner.timing.time_parameterize`) and measured: clearance, tube path length, tip error,
duration, planning time and the objective's cost.

Ends the plan with PLANNING_FAILED when neither path survives the final check, and with TIMED_OUT
when a phase (densification, its re-check, time parameterization, metrics) is past the hard
deadline (:attr:`~.common.Request.hard_deadline`), the detail naming the phase.
"""

from __future__ import annotations

import math
import time

import numpy as np
from trunkplan.kinematics import (
    BatchSolution,
    chain_redundancies_from_endpoints,
    chain_redundancy_from_endpoints,
    frames_from_sections,
)

from ..objectives import tube_path_length
from ..problem import Solved
from ..result import PlanResult, Waypoint, redundancy_dict
from ..spaces import backbones
from ..timing import SECONDS_PER_WAYPOINT, time_parameterize
from ..validity import MOTION_RESOLUTION, WAYPOINT_RESOLUTION, Validity
from .common import PlanningError, Request, Setup


def finish_path(req: Request, setup: Setup, solved: Solved) -> PlanResult:
    validity, spec, objective = setup.validity, req.spec, req.objective
    for label, path in (("simplified", solved.simplified), ("raw", solved.raw)):
        req.enter("densification")
        path = _from_start(validity, path, setup.start)
        path = None if path is None else _append_goal(validity, path, setup.goals.X)
        _expired(req, validity)
        if path is None:
            continue
        dense, ok = validity.densify(path, min(WAYPOINT_RESOLUTION, MOTION_RESOLUTION))
        _expired(req, validity)
        if not ok:
            continue
        req.enter("densification re-check")
        sol = validity.kinematic(dense)  # the waypoints' IK, kept for the result
        valid = validity.states(dense, sol)
        _expired(req, validity)
        if validity.monotone and np.any(np.diff(dense[:, 0]) < -1e-9):
            continue
        if valid.all():
            detail = (
                f"{spec.name} found a path in {solved.solve_time:.3f} s; {label} path densified to "
                f"{len(dense)} waypoints, every one checked again"
            )
            if spec.threaded and objective.name != "length":
                detail += f" ({spec.name} searches with path length and one goal state, not by {objective.name})"
            return result_from_states(req, setup, spec.name, dense, detail, sol, valid=True)
    raise PlanningError("PLANNING_FAILED", "the planner's path failed the final check of its densified waypoints")


def _expired(req: Request, validity: Validity) -> None:
    """TIMED_OUT naming the phase when the validity's checks were cut short by the hard deadline."""
    if validity.expired:
        raise req.timed_out()
    req.check_time()


#: Waypoints whose clearance is bounded in one go between looks at the deadline [-].
CLEARANCE_CHUNK = 512


def _min_clearance(req: Request, checker, s, kappa, phi, valid: bool = False) -> float:
    """The smallest waypoint clearance (the minimum of the chunks' minima is the minimum), the
    deadline checked between chunks (``valid``: every waypoint passed the validity check); the
    stop flag (another attempt won) is polled between distance queries, and ends the attempt."""
    best = math.inf
    for a in range(0, len(s), CLEARANCE_CHUNK):
        if a:
            req.check_time()
        b = a + CLEARANCE_CHUNK
        best = min(best, float(checker.min_clearance(s[a:b], kappa[a:b], phi[a:b], valid=valid, stop=req.stop)))
    if req.stopped:  # a stopped search's NaN is never a result
        raise req.timed_out()
    return best


def _from_start(validity: Validity, path: np.ndarray, start: np.ndarray | None) -> np.ndarray | None:
    """The path from the start state. A planner's path that does not begin there (AORRTC can return
    a "zero-length path" of goal states alone) gets the start prepended when the motion to its first
    state is valid, and is no path otherwise: the first waypoint is made the start posture exactly,
    and without this a SUCCESS plan jumped from the start to the goal in one unchecked step."""
    if start is None or validity.space.distance(path[0], start) <= 1e-9:
        return path
    if not validity.motion(start, path[0]):
        return None
    return np.vstack([start[None], path])


def _append_goal(validity: Validity, path: np.ndarray, goals: np.ndarray) -> np.ndarray | None:
    """End the path exactly on the nearest goal state (OMPL stops within its goal threshold)."""
    space = validity.space
    last = path[-1]
    d = [space.distance(last, g) for g in goals]
    j = int(np.argmin(d))
    if d[j] <= 1e-9:
        return path
    if not validity.motion(last, goals[j]):
        return None
    return np.vstack([path, goals[j][None]])


def result_from_states(req: Request, setup: Setup, planner: str, X: np.ndarray, detail: str,
                       sol: BatchSolution | None = None, valid: bool = False) -> PlanResult:
    """The SUCCESS result of checked states X (m, dim): waypoints, timing and metrics (``sol``: the
    IK of X when the caller has it already, ``setup.space.solve(X)``; ``valid``: every state passed
    :meth:`Validity.states` with ``sol``, so the clearance need not test them for contact again)."""
    robot, query, objective = req.robot, req.query, req.objective
    space, validity = setup.space, setup.validity
    sol = space.solve(X) if sol is None else sol
    s, kappa, phi = sol.s.copy(), sol.kappa.copy(), sol.phi.copy()
    if setup.start_sections is not None:
        # the first waypoint is the start itself (its state reproduces it to round-off, checked in stage 2)
        for j, sec in enumerate(setup.start_sections):
            s[0, j], kappa[0, j], phi[0, j] = sec.s, sec.kappa, sec.phi
    req.enter("metrics")
    F = frames_from_sections(s, kappa, phi, robot.dead_lengths)
    tips = F[:, -1, :3, 3]
    # the smallest waypoint clearance; distance queries only where a bound says it may be the smallest
    min_clear = _min_clearance(req, validity.checker, s, kappa, phi, valid)
    if query.mode == "self_motion":
        tip_err = float(np.linalg.norm(tips - setup.reference_tip, axis=1).max())
    elif query.mode == "follow":
        tip_err = float(setup.reference_path.distance(tips).max())
    else:
        tip_err = float(np.linalg.norm(tips[-1] - setup.reference_tip))
    req.enter("time parameterization")
    # TOPP-RA is one call that cannot be stopped: it does not start when its cost would pass the deadline
    cost = len(X) * SECONDS_PER_WAYPOINT
    if time.perf_counter() + cost > req.hard_deadline:
        raise req.timed_out(f"time parameterization ({len(X)} waypoints, about {cost:.2g} s)")
    t = time_parameterize(robot, s, kappa, phi)
    req.enter("metrics")
    P = backbones(robot, s, kappa, phi)
    metrics = {
        "min_clearance": min_clear,
        "path_length": tube_path_length(P),
        "max_tip_error": tip_err,
        "duration": float(t[-1]),
    }
    # every waypoint's redundancy at once (kinematics' batch form of chain_redundancy_from_endpoints)
    _, radii, dih = chain_redundancies_from_endpoints(sol.endpoints)
    t_, tips_, s_, k_, p_, r_, d_ = (np.asarray(a, dtype=float).tolist() for a in (t, tips, s, kappa, phi, radii, dih))
    traj = [
        Waypoint(t_[i], tips_[i], [{"s": a, "kappa": b, "phi": c} for a, b, c in zip(s_[i], k_[i], p_[i], strict=True)],
                 redundancy_dict(r_[i], d_[i]))
        for i in range(len(X))
    ]
    direction = getattr(query.goal, "direction", None)
    if direction is not None:  # the final tip tangent against the goal's direction [rad]
        d, tz = np.asarray(direction, dtype=float), F[-1, -1, :3, 2]
        metrics["angle_error"] = float(math.atan2(np.linalg.norm(np.cross(tz, d)), float(tz @ d)))
    metrics["planning_time"] = time.perf_counter() - req.t0
    links = [float(v) for v in chain_redundancy_from_endpoints(sol.endpoints[-1])[0]]
    res = PlanResult("SUCCESS", detail + setup.note, query.mode, planner, robot, links, traj, metrics,
                     scene=req.scene.ref)
    res.cost = objective.path_cost(metrics, s, kappa)
    return res
