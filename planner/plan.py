"""Planning a query (ARCHITECTURE.md §5): the four modes, start and goal checks, result and metrics.

:func:`plan` is the one entry point used by the CLI and the HTTP API. A plan runs:

1. check the start (limits, collision) and build the mode's :class:`TrunkSpace`;
2. find valid goal states in batches (fast ``NO_IK_SOLUTION`` / ``GOAL_IN_COLLISION``);
3. search with an OMPL planner from the registry and simplify the path (OMPL's simplifier);
4. densify the path so no backbone point moves more than 1 cm between waypoints, check every
   dense state again, time-parameterize under the actuator limits and measure the metrics.

``posture`` has no motion: it ranks goal states by the objective and refines the best one.
"""

from __future__ import annotations

import math
import multiprocessing
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from trunkplan.kinematics import (
    KinematicsError,
    Section,
    chain_redundancy_from_endpoints,
    forward,
    frames_from_sections,
)

from . import goals as goal_sets
from .objectives import Objective, tube_path_length
from .objectives import objective as make_objective
from .problem import OmplProblem, seed_ompl
from .registry import planner_spec
from .result import PlanResult, Waypoint, redundancy_dict
from .spaces import Polyline, TrunkSpace, backbones
from .timing import time_parameterize
from .validity import MOTION_RESOLUTION, WAYPOINT_RESOLUTION, Validity

#: Margin of the tip box around start and goal tips in ``goal`` mode [m].
TIP_MARGIN = 0.15

#: Share of the time limit spent finding goal states before the search [-].
GOAL_SHARE = 0.25

#: A start posture must be reproduced by its state within this (backbone) [m].
_ROUND_TRIP = 1e-6

#: Rounds of the posture refinement [-].
_POSTURE_ROUNDS = 25

#: Perturbed candidates a refinement round [-] (each valid one costs a clearance query).
_POSTURE_BATCH = 16

#: OMPL goal threshold in state-space units; the exact goal state is appended afterwards.
_GOAL_THRESHOLD = 0.02


class PlanningError(Exception):
    """A plan that ends early with a status (not a bug): carries the status and its detail."""

    def __init__(self, status: str, detail: str):
        super().__init__(detail)
        self.status, self.detail = status, detail


@dataclass
class _Setup:
    space: TrunkSpace
    validity: Validity
    start: np.ndarray | None
    goals: goal_sets.GoalSet
    reference_tip: np.ndarray | None
    start_sections: tuple | None = None
    reference_path: Polyline | None = None


# ------------------------------------------------------------------------------------ helpers


#: Scenes whose trunk checkers are kept for reuse [-] (building one costs milliseconds to seconds).
_CHECKER_CACHE = 8

_CHECKERS: OrderedDict[int, tuple] = OrderedDict()


def checker_for(scene):
    """The trunk checker of a scene, built once a scene object (it owns the fcl objects).

    The cache holds the scene itself too, so its id cannot be reused while cached.
    """
    key = id(scene)
    if key in _CHECKERS:
        _CHECKERS.move_to_end(key)
    else:
        from .collision import TrunkChecker

        _CHECKERS[key] = (scene, TrunkChecker(scene.robot, scene.obstacles))
        while len(_CHECKERS) > _CHECKER_CACHE:
            _CHECKERS.popitem(last=False)
    return _CHECKERS[key][1]


def _links_mode(query, robot) -> str:
    if query.links is not None:
        return query.links
    return "free" if any(sec.extensible for sec in robot.sections) else "fixed"


def _check_start(query, robot, checker) -> tuple[Section, ...]:
    if query.start is None:
        raise PlanningError("START_STATE_INVALID", f"mode {query.mode} needs a start posture")
    start = tuple(query.start)
    if len(start) != robot.n:
        raise PlanningError(
            "START_STATE_INVALID", f"the start has {len(start)} sections but robot {robot.name} has {robot.n}"
        )
    for i, (sec, spec) in enumerate(zip(start, robot.sections, strict=True)):
        if not spec.limits.contains(sec):
            raise PlanningError(
                "START_STATE_INVALID",
                f"start section {i + 1} ({spec.name}) is outside its limits: s = {sec.s:.4g} m "
                f"(allowed [{spec.s_min:.4g}, {spec.s_max:.4g}]), kappa = {sec.kappa:.4g} 1/m "
                f"(max {spec.kappa_max:.4g})",
            )
    res = checker.check(start)
    if res.in_collision or res.self_collision:
        what = "itself" if res.self_collision and not res.in_collision else f"obstacle {res.nearest_obstacle!r}"
        where = f" (section {res.section})" if getattr(res, "section", None) is not None else ""
        raise PlanningError("START_STATE_IN_COLLISION", f"the start posture collides with {what}{where}")
    return start


def _start_state(space: TrunkSpace, start, head=None) -> np.ndarray:
    x = space.state_from_sections(start, head)
    sol = space.solve(x[None])
    if not sol.valid[0]:
        raise PlanningError("START_STATE_INVALID", "the start posture has no valid state in the redundancy space")
    if space.head == "none":
        ref = backbones(space.robot, *(np.array([[getattr(s, a) for s in start]]) for a in ("s", "kappa", "phi")))
        got = backbones(space.robot, sol.s, sol.kappa, sol.phi)
        err = float(np.abs(ref - got).max())
        if err > _ROUND_TRIP:
            raise PlanningError(
                "START_STATE_INVALID", f"the start posture is not reproduced by its redundancy (off by {err:.3g} m)"
            )
    return x


def _ranker(objective: Objective, validity: Validity, start: np.ndarray | None = None):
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


def _fmt(p) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in p) + "]"


# ------------------------------------------------------------------------------------ setups


def _setup(scene, query, checker, objective, rng, deadline) -> _Setup:
    robot = scene.robot
    links = _links_mode(query, robot)
    mode, goal = query.mode, query.goal
    start = None if mode == "posture" and query.start is None else _check_start(query, robot, checker)
    fixed = None
    if links == "fixed":
        if start is None:
            raise PlanningError("START_STATE_INVALID", "links: fixed takes the links from a start posture; none given")
        fixed = chain_redundancy_from_endpoints(forward(start, robot.dead_lengths).boundaries)[0]

    if mode in ("posture", "self_motion"):
        tip = np.asarray(goal.tip, dtype=float) if mode == "posture" else forward(start, robot.dead_lengths).tip
        if mode == "self_motion" and math.hypot(tip[0], tip[1]) <= 1e-12 * max(1.0, abs(tip[2])):
            tip = np.array([0.0, 0.0, tip[2]])
        space = TrunkSpace(robot, "none", tip=tip, fixed_links=fixed)
        validity = Validity(space, checker)
        # a posture query's start only lends its links: it is not part of the answer
        x0 = None if mode == "posture" else _start_state(space, start)
        if mode == "posture":
            draw, what = goal_sets.tip_sampler(space, tip, None), f"the tip {_fmt(tip)}"
        else:
            draw, what = _self_motion_goal(space, goal, robot)
        gs = goal_sets.find_goals(validity, draw, rng, _ranker(objective, validity, x0), what, deadline)
        return _Setup(space, validity, x0, gs, tip, start if mode == "self_motion" else None)

    if mode == "goal":
        target = np.asarray(goal.tip, dtype=float)
        tip0 = forward(start, robot.dead_lengths).tip
        lo = np.minimum(tip0, target) - TIP_MARGIN
        hi = np.maximum(tip0, target) + TIP_MARGIN
        space = TrunkSpace(robot, "tip", fixed_links=fixed, tip_bounds=np.stack([lo, hi], axis=1))
        validity = Validity(space, checker)
        x0 = _start_state(space, start, tip0)
        draw = goal_sets.tip_sampler(space, target, target)
        gs = goal_sets.find_goals(
            validity, draw, rng, _ranker(objective, validity, x0), f"the tip {_fmt(target)}", deadline
        )
        return _Setup(space, validity, x0, gs, target, start)

    if mode == "follow":
        path = Polyline(np.asarray(goal.path, dtype=float))
        tip0 = forward(start, robot.dead_lengths).tip
        off = float(np.linalg.norm(tip0 - path.points[0]))
        if off > goal.tolerance:
            raise PlanningError(
                "INVALID_GOAL",
                f"the path starts at {_fmt(path.points[0])} but the start tip is at "
                f"{_fmt(tip0)}, {off:.4g} m away (tolerance {goal.tolerance:.4g} m)",
            )
        if path.length <= 0:
            raise PlanningError("INVALID_GOAL", "the path has zero length")
        # the searched path starts exactly at the start tip (within tolerance of the given one), so the
        # start posture is the trajectory's first waypoint and every tip stays within tolerance
        searched = Polyline(np.vstack([tip0, path.points[1:]]))
        space = TrunkSpace(robot, "progress", path=searched, fixed_links=fixed)
        validity = Validity(space, checker, monotone=True)
        x0 = space.state_from_sections(start, 0.0)
        if not validity.state(x0):
            raise PlanningError("START_STATE_INVALID", "the start posture moved onto the path start is not valid")
        end = path.points[-1]
        draw = goal_sets.tip_sampler(space, end, np.array([1.0]))
        gs = goal_sets.find_goals(
            validity, draw, rng, _ranker(objective, validity, x0), f"the path end {_fmt(end)}", deadline
        )
        return _Setup(space, validity, x0, gs, None, start, path)
    raise PlanningError("INVALID_GOAL", f"unknown mode {mode!r}")


def _self_motion_goal(space: TrunkSpace, goal, robot):
    n = robot.n
    if hasattr(goal, "section"):
        k = int(goal.section)
        if not 1 <= k <= n - 1:
            raise PlanningError(
                "INVALID_GOAL",
                f"section_end: section must be 1 … {n - 1} (section {n} ends at the "
                "tip, which self_motion holds), got {k}",
            )
        return (
            goal_sets.section_end_sampler(space, k, goal.point),
            f"the end of section {k} at {_fmt(goal.point)} with the tip held at {_fmt(space.tip)}",
        )
    radii, dihedrals = tuple(goal.radii), tuple(goal.dihedrals)
    if len(radii) != max(n - 2, 0) or len(dihedrals) != n - 1:
        raise PlanningError(
            "INVALID_GOAL",
            f"redundancy: robot {robot.name} has {n} sections and takes "
            f"{max(n - 2, 0)} radii and {n - 1} dihedrals, got {len(radii)} and {len(dihedrals)}",
        )
    return (
        goal_sets.redundancy_sampler(space, radii, dihedrals),
        f"the redundancy {redundancy_dict(radii, dihedrals)} with the tip held at {_fmt(space.tip)}",
    )


# ------------------------------------------------------------------------------------ result


def _result_from_states(
    scene, query, spec_name, setup: _Setup, X: np.ndarray, objective: Objective, t_start: float, detail: str
) -> PlanResult:
    robot = scene.robot
    space, validity = setup.space, setup.validity
    sol = space.solve(X)
    s, kappa, phi = sol.s.copy(), sol.kappa.copy(), sol.phi.copy()
    if setup.start_sections is not None:
        # the first waypoint is the start itself (its state reproduces it to round-off, checked at setup)
        for j, sec in enumerate(setup.start_sections):
            s[0, j], kappa[0, j], phi[0, j] = sec.s, sec.kappa, sec.phi
    F = frames_from_sections(s, kappa, phi, robot.dead_lengths)
    tips = F[:, -1, :3, 3]
    if scene.obstacles:
        clear = np.array([validity.checker.clearance(s[i], kappa[i], phi[i]) for i in range(len(X))])
    else:  # nothing to be near: skip one distance query a waypoint
        clear = np.full(len(X), math.inf)
    if query.mode == "self_motion":
        tip_err = float(np.linalg.norm(tips - setup.reference_tip, axis=1).max())
    elif query.mode == "follow":
        tip_err = float(setup.reference_path.distance(tips).max())
    else:
        tip_err = float(np.linalg.norm(tips[-1] - setup.reference_tip))
    t = time_parameterize(robot, s, kappa, phi)
    P = backbones(robot, s, kappa, phi)
    metrics = {
        "min_clearance": float(clear.min()),
        "path_length": tube_path_length(P),
        "max_tip_error": tip_err,
        "duration": float(t[-1]),
    }
    traj = []
    for i in range(len(X)):
        links, radii, dih = chain_redundancy_from_endpoints(sol.endpoints[i])
        traj.append(
            Waypoint(
                float(t[i]),
                tips[i].tolist(),
                [{"s": float(s[i, j]), "kappa": float(kappa[i, j]), "phi": float(phi[i, j])} for j in range(robot.n)],
                redundancy_dict(radii, dih),
            )
        )
    metrics["planning_time"] = time.perf_counter() - t_start
    links = [float(v) for v in chain_redundancy_from_endpoints(sol.endpoints[-1])[0]]
    res = PlanResult("SUCCESS", detail, query.mode, spec_name, robot, links, traj, metrics, scene=scene.ref)
    res.cost = objective.path_cost(metrics, s, kappa)
    return res


def _posture(scene, query, setup: _Setup, objective: Objective, rng, deadline, t0) -> PlanResult:
    """Refine the best goal state by a shrinking random search (the tip stays exact by construction)."""
    space, validity = setup.space, setup.validity
    rank = _ranker(objective, validity)
    best = setup.goals.X[:1]
    best_cost = float(rank(best, space.solve(best))[0])
    sigma = 0.2
    lo_hi = space.real_bounds()
    # a fixed schedule (the deadline is only a safety net), so a seed repeats the posture
    for _ in range(_POSTURE_ROUNDS):
        if sigma <= 1e-3 or time.perf_counter() > deadline:
            break
        cand = (
            best
            + rng.normal(0.0, sigma, (_POSTURE_BATCH, space.dim))
            * np.r_[lo_hi[:, 1] - lo_hi[:, 0], [1.0] * space.n_angles]
        )
        cand[:, : space.n_real] = np.clip(cand[:, : space.n_real], lo_hi[:, 0], lo_hi[:, 1])
        ok = validity.states(cand)
        if ok.any():
            cv = cand[ok]
            costs = rank(cv, space.solve(cv))
            i = int(np.argmin(costs))
            if costs[i] < best_cost:
                best, best_cost = cv[i : i + 1], float(costs[i])
                continue
        sigma *= 0.6
    return _result_from_states(
        scene,
        query,
        "posture-search",
        setup,
        best,
        objective,
        t0,
        f"best posture by {objective.name} among {setup.goals.within_limits} in-limit samples",
    )


def _finish_path(scene, query, spec, setup: _Setup, solved, objective, t0) -> PlanResult:
    validity = setup.validity
    for label, path in (("simplified", solved.simplified), ("raw", solved.raw)):
        path = _append_goal(validity, path, setup.goals.X)
        if path is None:
            continue
        dense, ok = validity.densify(path, min(WAYPOINT_RESOLUTION, MOTION_RESOLUTION))
        if not ok:
            continue
        valid = validity.states(dense)
        if validity.monotone and np.any(np.diff(dense[:, 0]) < -1e-9):
            continue
        if valid.all():
            detail = (
                f"{spec.name} found a path in {solved.solve_time:.3f} s; {label} path densified to "
                f"{len(dense)} waypoints, every one checked again"
            )
            if spec.threaded and objective.name != "length":
                detail += f" ({spec.name} searches with path length and one goal state, not by {objective.name})"
            return _result_from_states(scene, query, spec.name, setup, dense, objective, t0, detail)
    raise PlanningError("PLANNING_FAILED", "the planner's path failed the final check of its densified waypoints")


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


# ------------------------------------------------------------------------------------ public


def _attempt(scene, query, seed, objective_name, checker, t0) -> PlanResult:
    robot = scene.robot
    objective = make_objective(objective_name, query.mode)
    spec_name = query.planner or "RRTConnect"
    rng = np.random.default_rng(seed)
    time_limit = float(query.time_limit)
    spec = planner_spec(query.planner)  # an unknown name is bad input (ValueError), not a planning status
    try:
        seed_ompl(seed)
        checker = checker or checker_for(scene)
        deadline = t0 + GOAL_SHARE * time_limit
        setup = _setup(scene, query, checker, objective, rng, deadline)
        if not setup.goals.ok:
            raise PlanningError(setup.goals.status, setup.goals.detail)
        if query.mode == "posture":
            return _posture(scene, query, setup, objective, rng, t0 + time_limit * 0.8, t0)
        problem = OmplProblem(setup.space, setup.validity, objective)
        remaining = time_limit - (time.perf_counter() - t0)
        try:
            solved = problem.solve(setup.start, setup.goals.X, spec, remaining, threshold=_GOAL_THRESHOLD)
        finally:
            problem.release()
        if solved.raw is None:
            code = "TIMED_OUT" if solved.status in ("Timeout", "Approximate solution") else "PLANNING_FAILED"
            raise PlanningError(code, f"{spec.name} found no path within {time_limit:g} s (OMPL: {solved.status})")
        return _finish_path(scene, query, spec, setup, solved, objective, t0)
    except PlanningError as exc:
        return PlanResult(
            exc.status,
            exc.detail,
            query.mode,
            spec_name,
            robot,
            metrics={"planning_time": time.perf_counter() - t0},
            scene=scene.ref,
        )
    except KinematicsError as exc:  # a goal the kinematics rejects outright
        return PlanResult(
            "INVALID_GOAL",
            str(exc),
            query.mode,
            spec_name,
            robot,
            metrics={"planning_time": time.perf_counter() - t0},
            scene=scene.ref,
        )


_JOB: tuple | None = None


def _worker(i: int) -> dict:
    scene, query, seed, objective_name = _JOB
    s = None if seed is None else seed + i
    res = _attempt(scene, query, s, objective_name, None, time.perf_counter())
    return {"result": res}


def plan(
    scene, query, seed: int | None = None, attempts: int = 1, objective: str | None = None, checker=None
) -> PlanResult:
    """Plan ``query`` in ``scene``.

    Parameters
    ----------
    scene : planner.scene.Scene
    query : planner.scene.Query — mode, links, start, goal, planner, time_limit, seed
    seed : int, optional — overrides the query's seed; the same seed gives the same plan
        (for planners that stop at their first solution)
    attempts : int — independent attempts, run in parallel processes (python-fcl holds the
        GIL); the successful one with the lowest objective cost is returned
    objective : ``clearance`` | ``bending`` | ``length`` (default: clearance for posture, else length)
    checker : a trunk checker to use instead of the scene's (for callers that already hold one)

    Returns
    -------
    PlanResult — status, detail, trajectory and metrics (ARCHITECTURE.md §5)
    """
    t0 = time.perf_counter()
    seed = query.seed if seed is None else seed
    if attempts <= 1:
        return _attempt(scene, query, seed, objective, checker, t0)
    global _JOB
    _JOB = (scene, query, seed, objective)
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(min(attempts, max(1, multiprocessing.cpu_count()))) as pool:
        results = [r["result"] for r in pool.map(_worker, range(attempts))]
    _JOB = None
    ok = [r for r in results if r.success]
    best = min(ok, key=lambda r: r.cost) if ok else results[0]
    best.metrics["planning_time"] = time.perf_counter() - t0
    best.detail += f" (best of {attempts} parallel attempts, {len(ok)} succeeded)"
    return best


def run_query(scene, query) -> dict:
    """Plan a stored query and return the result JSON mapping (used by ``trunkplan scenes check``)."""
    return plan(scene, query).to_dict()
