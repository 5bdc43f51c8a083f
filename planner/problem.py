"""The OMPL side of a query: state space, validity callbacks, goal states, planner, solve, simplify.

OMPL sees the :class:`~planner.spaces.TrunkSpace` layout as a compound space: one
real-vector part (tip or progress, links, normalized radii) and one SO(2) part a dihedral.
State validity and motion validity are Python callbacks into :class:`~planner.validity.Validity`.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from .objectives import Objective
from .registry import PlannerSpec
from .spaces import TrunkSpace
from .validity import Validity

_OMPL_READY = False

#: Motion checks in the first search round before a restart [-]; each later round doubles it.
#: About 0.1 s of search on octarm-vi, above the median solve of every shipped query.
RESTART_BUDGET = 200


def _ompl():
    """Import OMPL once, quietly (OMPL logs warnings for every planner it sets up)."""
    global _OMPL_READY
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    if not _OMPL_READY:
        ou.setLogLevel(ou.LogLevel.LOG_ERROR)
        _OMPL_READY = True
    return ob, og, ou


def seed_ompl(seed: int | None) -> None:
    """Seed OMPL's random numbers for a reproducible plan.

    OMPL complains when the seed changes after its first random numbers, but it still
    reseeds the generator every new planner draws from, so plans with the same seed in one
    process repeat (tested). The complaint is silenced for the call.
    """
    if seed is None:
        return
    _, _, ou = _ompl()
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(int(seed))
    ou.setLogLevel(ou.LogLevel.LOG_ERROR)


@dataclass
class Solved:
    """Outcome of :func:`solve`: OMPL's status, the raw and simplified paths (state vectors)."""

    status: str
    raw: np.ndarray | None
    simplified: np.ndarray | None
    solve_time: float
    simplify_time: float


def compound_space(real_bounds, n_angles: int):
    """OMPL's space for ``[reals, angles]`` states: a bounded RealVector (left out when there
    are no reals) followed by one SO(2) an angle. A degenerate bound is widened by 1e-9 (OMPL
    rejects low == high)."""
    ob, _, _ = _ompl()
    cs = ob.CompoundStateSpace()
    if len(real_bounds):
        rv = ob.RealVectorStateSpace(len(real_bounds))
        b = ob.RealVectorBounds(len(real_bounds))
        for i, (lo, hi) in enumerate(real_bounds):
            b.setLow(i, float(lo))
            b.setHigh(i, float(hi if hi > lo else lo + 1e-9))
        rv.setBounds(b)
        cs.addSubspace(rv, 1.0)
    for _ in range(n_angles):
        cs.addSubspace(ob.SO2StateSpace(), 1.0)
    return cs


class OmplProblem:
    """One OMPL problem over a TrunkSpace, with our validity callbacks and an objective."""

    def __init__(self, space: TrunkSpace, validity: Validity, objective: Objective):
        ob, og, _ = _ompl()
        self.space, self.validity = space, validity
        self.k = space.n_real
        self._has_real = self.k > 0
        cs = compound_space(space.real_bounds() if self._has_real else [], space.n_angles)
        self.ompl_space = cs
        self.ss = og.SimpleSetup(cs)
        self.si = self.ss.getSpaceInformation()
        self.vector = _converter(self.k, space.n_angles)
        # OMPL keeps our callbacks alive; they reach our objects only through this list, emptied
        # after solving, so no C++ <-> Python cycle outlives a plan (such cycles are never freed)
        self._live = [validity, self.vector]
        live = self._live

        def state_valid(st) -> bool:
            return bool(live[0].state(live[1](st))) if live else False

        class _Motion(ob.MotionValidator):
            def checkMotion(self, a, b, *rest):
                return bool(live[0].motion(live[1](a), live[1](b))) if live else False

        self.ss.setStateValidityChecker(state_valid)
        self._mv = _Motion(self.si)
        self.si.setMotionValidator(self._mv)
        self.objective = objective
        self._keep = []  # states we allocate: OMPL holds raw pointers to them

    def release(self) -> None:
        """Cut the callbacks' references to our Python objects (call when done with the problem)."""
        self._live.clear()

    # -- conversion ------------------------------------------------------------------------------
    def state(self, x: np.ndarray):
        st = self.si.allocState()
        k = self.k
        off = 0
        if self._has_real:
            st[0][0:k] = [float(v) for v in x[:k]]
            off = 1
        for j in range(self.space.n_angles):
            st[off + j].value = float(math.remainder(x[k + j], 2 * math.pi))
        self._keep.append(st)
        return st

    # -- solving ---------------------------------------------------------------------------------
    def solve(
        self,
        start: np.ndarray,
        goals: np.ndarray,
        spec: PlannerSpec,
        time_limit: float,
        simplify: bool = True,
        threshold: float = 1e-9,
    ) -> Solved:
        ob, og, ou = _ompl()
        objective = self.objective
        if spec.threaded:
            goals = goals[:1]
            objective = Objective("length")
        opt = objective.ompl(self.si, self.vector, self._live)
        if not spec.optimizing:
            # any path satisfies a feasibility planner: PRM would otherwise grow its roadmap to the time limit
            opt.setCostThreshold(ob.Cost(math.inf))
        self.ss.setOptimizationObjective(opt)
        self.ss.setStartState(self.state(start))
        goal = ob.GoalStates(self.si)
        for x in goals:
            goal.addState(self.state(x))
        goal.setThreshold(threshold)
        self.ss.setGoal(goal)
        planner = spec.create(self.si, self.ompl_space)
        self.ss.setPlanner(planner)
        t0 = time.perf_counter()
        level = ou.getLogLevel() if spec.quiet else None
        if spec.quiet:
            ou.setLogLevel(ou.LogLevel.LOG_NONE)
        try:
            if self.validity.past():  # stopped (another attempt won) or expired: its start would answer "invalid"
                status = ob.PlannerStatus(ob.PlannerStatus.TIMEOUT)
            elif spec.threaded:  # OMPL's own threads run the stop test: no Python callable there
                status = self.ss.solve(max(time_limit, 1e-3))
            elif spec.optimizing:  # to the time limit, or until the validity is stopped (another attempt won)
                validity, deadline = self.validity, t0 + max(time_limit, 1e-3)
                status = self.ss.solve(ob.PlannerTerminationCondition(
                    lambda: time.perf_counter() >= deadline or validity.past()))
            else:
                status = self._solve_with_restarts(t0 + max(time_limit, 1e-3))
        finally:
            if spec.quiet:
                ou.setLogLevel(level)
        solve_time = time.perf_counter() - t0
        name = status.asString()
        if not self.ss.haveExactSolutionPath():
            return Solved(name, None, None, solve_time, 0.0)
        raw = self._path(self.ss.getSolutionPath())
        t1 = time.perf_counter()
        simplified = raw
        if simplify:
            # OMPL's simplifier in fixed step counts (not a time budget), so a seed repeats the plan
            path = self.ss.getSolutionPath()
            ps = og.PathSimplifier(self.si, goal)
            ps.reduceVertices(path)
            ps.partialShortcutPath(path)
            ps.reduceVertices(path)
            ps.collapseCloseVertices(path)
            simplified = self._path(path)
        return Solved(name, raw, simplified, solve_time, time.perf_counter() - t1)

    def _solve_with_restarts(self, deadline: float):
        """Solve in rounds of growing motion-check budgets, clearing the planner between rounds.

        The search time of a tree planner here is heavy-tailed (median tens of ms, a few per cent
        of runs over a second): a fresh tree after an unlucky start beats growing the old one.
        Rounds end on a count of motion checks, not on time, so a seed repeats the plan; the
        deadline bounds the whole. The stop test is a Python callable: fine for the
        single-threaded planners this is used with.
        """
        ob, _, _ = _ompl()
        validity = self.validity
        budget = RESTART_BUDGET
        while True:
            first = validity.motion_checks

            def stop(first=first, budget=budget) -> bool:
                return validity.motion_checks - first >= budget or time.perf_counter() >= deadline or validity.past()

            status = self.ss.solve(ob.PlannerTerminationCondition(stop))
            # (a stopped or expired validity answers "invalid" for the start state too: no round after it,
            # or OMPL would log that its start tree could not be initialized)
            if self.ss.haveExactSolutionPath() or time.perf_counter() >= deadline or validity.past():
                return status
            self.ss.clear()
            budget *= 2

    def _path(self, path) -> np.ndarray:
        return np.array([self.vector(path.getState(i)) for i in range(path.getStateCount())])


def _converter(k: int, n_angles: int):
    """OMPL state -> state vector for a compound space of a k-D real part and n_angles SO(2) parts."""
    if k > 0:

        def vector(st) -> np.ndarray:
            return np.array(st[0][0:k] + [st[1 + j].value for j in range(n_angles)])
    else:

        def vector(st) -> np.ndarray:
            return np.array([st[j].value for j in range(n_angles)])

    return vector


def quiet_exit(code: int) -> None:
    """Exit without nanobind's 'leaked instance' report, after flushing our own output.

    OMPL's bindings keep objects alive past interpreter shutdown and nanobind reports each
    one on stderr; for a CLI user that is noise, so finished commands leave through _exit.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
