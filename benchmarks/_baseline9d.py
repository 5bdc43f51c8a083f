"""The generic approach, for comparison: plan in the 3n-D space of section parameters (s, κ, φ).

This is what a user without the redundancy parameterization would do: a compound space of
(s, κ) boxes from the section limits and one SO(2) φ a section, the same trunk checker, the
same motion check (tube displacement resolution), the same OMPL planner, and goal states
from numerical IK (scipy least squares from random starts, counted in the planning time).
A tip cannot be held along such a path without constrained planning, so ``self_motion``
only reaches its goal posture (its tip drift is reported) and ``follow`` is not supported.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from trunkplan.kinematics import BatchSolution, Robot, forward, frames_from_sections
from trunkplan.planner.objectives import Objective, tube_path_length
from trunkplan.planner.problem import _ompl, compound_space, seed_ompl
from trunkplan.planner.registry import planner_spec
from trunkplan.planner.spaces import backbones, interpolate_states, state_distance
from trunkplan.planner.validity import MOTION_RESOLUTION, WAYPOINT_RESOLUTION, Validity

#: Numerical-IK goal states sought before planning [-]: a handful, as a user would compute (each
#: costs a least-squares solve; fewer goals than the redundancy planner's 16 favour the baseline).
GOALS = 4

#: A numerical IK solution counts when its residual is below this [m].
IK_TOL = 1e-4


class SectionSpace:
    """States x = [s_1, κ_1, …, s_n, κ_n, φ_1 … φ_n]; the interface :class:`Validity` needs."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.n = robot.n
        self.n_real = 2 * robot.n
        self.n_angles = robot.n
        self.dim = 3 * robot.n

    def real_bounds(self) -> np.ndarray:
        rows = []
        for sec in self.robot.sections:
            rows += [[sec.s_min, sec.s_max], [0.0, sec.kappa_max]]
        return np.array(rows)

    def solve(self, X: np.ndarray) -> BatchSolution:
        X = np.atleast_2d(X)
        n = self.n
        s, k, p = X[:, 0 : 2 * n : 2], X[:, 1 : 2 * n : 2], X[:, 2 * n :]
        lim = self.real_bounds()
        within = (X[:, : 2 * n] >= lim[:, 0] - 1e-12) & (X[:, : 2 * n] <= lim[:, 1] + 1e-12)
        within = within[:, 0::2] & within[:, 1::2]
        ends = frames_from_sections(s, k, p, self.robot.dead_lengths)[..., :3, 3]
        exists = np.ones(len(X), dtype=bool)
        return BatchSolution(s, k, p, ends, exists, within, within.all(axis=1))

    def interpolate(self, xa, xb, t):
        return interpolate_states(xa, xb, t, self.n_real)

    def distance(self, xa, xb) -> float:
        return state_distance(xa, xb, self.n_real)

    def state(self, sections) -> np.ndarray:
        return np.array([v for sec in sections for v in (sec.s, sec.kappa)] + [sec.phi for sec in sections])


def _residual_fn(space: SectionSpace, query, start_tip):
    """Residual of a goal in the section space (boundaries' positions against the goal)."""
    robot = space.robot
    goal = query.goal
    if query.mode in ("goal", "posture"):
        target = np.asarray(goal.tip, dtype=float)

        def res(x):
            return space.solve(x).endpoints[0, -1] - target

        return res, float(goal.tolerance)
    if hasattr(goal, "section"):
        q, k = np.asarray(goal.point, dtype=float), int(goal.section) - 1

        def res(x):
            e = space.solve(x).endpoints[0]
            return np.concatenate([e[k] - q, e[-1] - start_tip])

        return res, IK_TOL
    from trunkplan.kinematics import solve_chain

    links = np.linalg.norm(
        np.diff(np.vstack([np.zeros(3), forward(query.start, robot.dead_lengths).boundaries]), axis=0), axis=1
    )
    target = solve_chain(start_tip, links, goal.radii, goal.dihedrals).endpoints

    def res(x):
        return (space.solve(x).endpoints[0] - target).ravel()

    return res, IK_TOL


def _ik_goals(space: SectionSpace, validity: Validity, query, start_tip, rng, deadline) -> np.ndarray:
    res, tol = _residual_fn(space, query, start_tip)
    lim = space.real_bounds()
    lo = np.concatenate([lim[:, 0], [-4 * math.pi] * space.n])
    hi = np.concatenate([lim[:, 1], [4 * math.pi] * space.n])
    found = []
    while len(found) < GOALS and time.perf_counter() < deadline:
        x0 = np.concatenate([rng.uniform(lim[:, 0], lim[:, 1]), rng.uniform(-math.pi, math.pi, space.n)])
        sol = least_squares(res, x0, bounds=(lo, hi), xtol=1e-12, ftol=1e-12)
        x = sol.x.copy()
        x[space.n_real :] = np.remainder(x[space.n_real :] + math.pi, 2 * math.pi) - math.pi
        if np.linalg.norm(res(x)) <= tol and validity.state(x):
            found.append(x)
    return np.array(found).reshape(-1, space.dim)


@dataclass
class BaselineRun:
    status: str
    time: float
    path_length: float | None = None
    min_clearance: float | None = None
    max_tip_error: float | None = None


def baseline_plan(scene, query, checker, planner: str, time_limit: float, seed: int | None) -> BaselineRun:
    """One baseline run of a query; the time covers numerical IK, search, simplification, final check."""
    t0 = time.perf_counter()
    ob, og, _ = _ompl()
    robot = scene.robot
    rng = np.random.default_rng(seed)
    seed_ompl(seed)
    space = SectionSpace(robot)
    validity = Validity(space, checker, MOTION_RESOLUTION)
    start_tip = forward(query.start, robot.dead_lengths).tip
    x0 = space.state(query.start)
    goals = _ik_goals(space, validity, query, start_tip, rng, t0 + 0.5 * time_limit)
    if len(goals) == 0:
        return BaselineRun("NO_IK_SOLUTION", time.perf_counter() - t0)
    cs = compound_space(space.real_bounds(), space.n)
    ss = og.SimpleSetup(cs)
    si = ss.getSpaceInformation()
    k = space.n_real

    def vec(st):
        return np.array(st[0][0:k] + [st[1 + j].value for j in range(space.n)])

    keep = []

    def state(x):
        st = si.allocState()
        st[0][0:k] = [float(v) for v in x[:k]]
        for j in range(space.n):
            st[1 + j].value = float(x[k + j])
        keep.append(st)
        return st

    ss.setStateValidityChecker(lambda st: validity.state(vec(st)))

    class _Motion(ob.MotionValidator):
        def checkMotion(self, a, b_, *rest):
            return validity.motion(vec(a), vec(b_))

    mv = _Motion(si)
    si.setMotionValidator(mv)
    ss.setStartState(state(x0))
    spec = planner_spec(planner)
    goal = ob.GoalStates(si)
    for g in goals[:1] if spec.threaded else goals:  # see PlannerSpec.threaded: PRM's thread must not call Python
        goal.addState(state(g))
    goal.setThreshold(0.02)
    ss.setGoal(goal)
    opt = Objective("length").ompl(si, vec, [])  # the wrapped C++ path length, as the planner uses
    if not spec.optimizing:
        opt.setCostThreshold(ob.Cost(math.inf))  # any path will do, as for the redundancy planner
    ss.setOptimizationObjective(opt)
    ss.setPlanner(spec.create(si, cs))
    remaining = max(1e-3, time_limit - (time.perf_counter() - t0))
    ss.solve(remaining)
    if not ss.haveExactSolutionPath():
        return BaselineRun("TIMED_OUT", time.perf_counter() - t0)
    # fixed step counts, not a time budget (``simplifySolution(t)`` shortcuts until the clock runs out, so
    # the path depended on the machine's load and on what ran earlier): as the redundancy planner does
    p = ss.getSolutionPath()
    ps = og.PathSimplifier(si, goal)
    ps.reduceVertices(p)
    ps.partialShortcutPath(p)
    ps.reduceVertices(p)
    ps.collapseCloseVertices(p)
    path = np.array([vec(p.getState(i)) for i in range(p.getStateCount())])
    dense, ok = validity.densify(path, WAYPOINT_RESOLUTION)
    if not ok or not validity.states(dense).all():
        return BaselineRun("PLANNING_FAILED", time.perf_counter() - t0)
    sol = space.solve(dense)
    clear = min(validity.clearance(sol, i) for i in range(len(dense)))
    tips = sol.endpoints[:, -1]
    if query.mode == "self_motion":
        tip_err = float(np.linalg.norm(tips - start_tip, axis=1).max())
    else:
        tip_err = float(np.linalg.norm(tips[-1] - np.asarray(query.goal.tip)))
    length = tube_path_length(backbones(robot, sol.s, sol.kappa, sol.phi))
    return BaselineRun("SUCCESS", time.perf_counter() - t0, length, float(clear), tip_err)
