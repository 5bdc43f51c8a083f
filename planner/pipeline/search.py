"""Stage 3, the search: an OMPL planner from the registry, from the start state to the goal states,
then OMPL's simplifier (:class:`planner.problem.OmplProblem`).

Ends the plan with TIMED_OUT (no exact path within the time limit, or the search or its
simplification past the hard deadline, :attr:`~.common.Request.hard_deadline`) or PLANNING_FAILED
(the planner gave up). A ``posture`` query has no motion to search: its stage 3 is
:func:`planner.posture.refine_posture`.
"""

from __future__ import annotations

import time

from ..problem import OmplProblem, Solved
from .common import PlanningError, Request, Setup

#: OMPL goal threshold in state-space units; the exact goal state is appended afterwards (stage 4).
GOAL_THRESHOLD = 0.02


def search(req: Request, setup: Setup) -> Solved:
    spec = req.spec
    req.enter("search")
    problem = OmplProblem(setup.space, setup.validity, req.objective)
    t_search = time.perf_counter()
    remaining = req.time_limit - (t_search - req.t0)
    try:
        solved = problem.solve(setup.start, setup.goals.X, spec, remaining, threshold=GOAL_THRESHOLD)
    finally:
        problem.release()
    if setup.validity.expired or time.perf_counter() > req.hard_deadline:
        # checks past the hard deadline answered "invalid": the search, or its simplification, was cut short
        searched_until = t_search + solved.solve_time
        raise req.timed_out("search" if solved.raw is None or searched_until > req.hard_deadline else "simplification")
    if solved.raw is None:
        code = "TIMED_OUT" if solved.status in ("Timeout", "Approximate solution") else "PLANNING_FAILED"
        raise PlanningError(code, f"{spec.name} found no path within {req.time_limit:g} s (OMPL: {solved.status})")
    return solved
