"""The planning pipeline (ARCHITECTURE.md §5): one attempt of a plan as four stages run in order.

=================  ======================================================  ==========================
stage              does                                                    may end the plan with
=================  ======================================================  ==========================
:mod:`.start`      checks the start posture: count, limits, collision;     START_STATE_INVALID,
                   takes fixed links from it                               START_STATE_IN_COLLISION
:mod:`.goal_states` builds the mode's search space and validity, places    START_STATE_INVALID,
                   the start in it and samples valid goal states in        INVALID_GOAL,
                   batches                                                 NO_IK_SOLUTION,
                                                                           GOAL_IN_COLLISION
:mod:`.search`     OMPL search from the start to the goal states and       TIMED_OUT, PLANNING_FAILED
                   OMPL's simplifier (``posture``: the posture optimiser,
                   :mod:`planner.posture`, instead)
:mod:`.finish`     ends the path on a goal state, densifies it, checks     PLANNING_FAILED
                   every waypoint again, time-parameterizes it, measures
                   the metrics and builds the result
=================  ======================================================  ==========================

Every phase — goal sampling, search, simplification, densification, its re-check, time
parameterization, posture refinement, metrics — checks the hard deadline ``time_limit +``
:func:`~.common.grace_s` (1 s + 25 % of the time limit; also inside, between batches of validity checks, which
answer "invalid" once it has passed); a phase past it ends the plan ``TIMED_OUT``, the detail
naming the phase. The service's worker kill (``TRUNKPLAN_PLAN_GRACE_S``) is only the backstop.

A stage ends the plan early by raising :class:`~.common.PlanningError` (a status and its
detail); :func:`run_attempt` turns that into a result. :func:`planner.plan.plan` runs one
attempt, or several in parallel through a :class:`planner.attempts.AttemptPool`.
"""

from __future__ import annotations

import time

import numpy as np
from trunkplan.kinematics import KinematicsError

from ..checkers import checker_for
from ..objectives import objective as make_objective
from ..posture import refine_posture
from ..problem import seed_ompl
from ..registry import planner_spec
from ..result import PlanResult
from .common import PlanningError, Request
from .finish import finish_path, result_from_states
from .goal_states import sample_goals
from .search import search
from .start import check_start

__all__ = ["PlanningError", "Request", "run_attempt"]


def run_attempt(scene, query, seed: int | None, objective_name: str | None, checker, t0: float,
                budget: float | None = None, stop=None) -> PlanResult:
    """One attempt of a plan: the stages in order; a stage's early end becomes the result's status.

    stop : a flag (``is_set()``) another attempt sets when it succeeds first: this one then ends
        at its next deadline check (:class:`planner.attempts.StopFlag`; its result is dropped)

    An unknown planner or objective is bad input and raises ``ValueError`` (not a planning status).
    """
    spec = planner_spec(query.planner)
    req = Request(scene, query, make_objective(objective_name, query.mode), spec, np.random.default_rng(seed), t0,
                  budget=budget, stop=stop)
    try:
        seed_ompl(seed)
        if checker is None:
            t_build = time.perf_counter()
            checker = checker_for(scene)  # cached per scene: slow only the first time (JIT, fcl set-up)
            req.setup_s = time.perf_counter() - t_build
        req.checker = checker
        start = check_start(req)
        req.enter("goal sampling")
        setup = sample_goals(req, start)
        if query.mode == "posture":
            req.enter("posture refinement")
            best, detail = refine_posture(req, setup)
            if setup.validity.expired:
                raise req.timed_out()
            return result_from_states(req, setup, "posture-search", best, detail)
        return finish_path(req, setup, search(req, setup))
    except PlanningError as exc:
        return req.failed(exc.status, exc.detail)
    except KinematicsError as exc:  # a goal the kinematics rejects outright
        return req.failed("INVALID_GOAL", str(exc))
