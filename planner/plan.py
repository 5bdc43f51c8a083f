"""Planning a query (ARCHITECTURE.md §5): :func:`plan` is the one entry point of the CLI, the HTTP
API, the viewer and the benchmarks.

An attempt runs the stages of :mod:`planner.pipeline` in order — start check, goal sampling,
search (``posture``: the posture optimiser), finishing — and any stage may end it early with a
status. Several attempts run in parallel through a :class:`planner.attempts.AttemptPool`.
"""

from __future__ import annotations

import contextlib
import os
import time

import numpy as np
from trunkplan.formats.common import MAX_SEED

from .attempts import AttemptPool
from .checkers import checker_for
from .pipeline import PlanningError, run_attempt
from .pipeline.common import grace_s
from .registry import planner_spec
from .result import PlanResult

__all__ = ["MAX_ATTEMPTS", "MAX_SEED", "AttemptPool", "PlanningError", "checker_for", "plan", "run_query"]

#: attempts of one plan, at most (the CLI's ``--attempts`` and the API's ``attempts``) [-]
MAX_ATTEMPTS = 8


#: Fields of a request's overrides that are :func:`plan`'s own arguments, not the query's.
PLAN_ARGUMENTS = ("budget", "first")


def split_overrides(overrides) -> tuple[dict, dict]:
    """A request's overrides (time_limit, planner, ..., budget, first) as the query's fields to
    replace and :func:`plan`'s keyword arguments: one split for the local workers and Ray's actors."""
    fields = dict(overrides or {})
    return fields, {k: fields.pop(k) for k in PLAN_ARGUMENTS if k in fields}


def plan(
    scene,
    query,
    seed: int | None = None,
    attempts: int = 1,
    objective: str | None = None,
    checker=None,
    pool: AttemptPool | None = None,
    budget: float | None = None,
    first: bool = False,
) -> PlanResult:
    """Plan ``query`` in ``scene``.

    Parameters
    ----------
    scene : planner.scene.Scene
    query : planner.scene.Query — mode, links, start, goal, planner, time_limit, seed
    seed : int, optional — overrides the query's seed; the same seed gives the same plan
        (for planners that stop at their first solution); attempt i uses seed + i
    attempts : int — independent attempts (seeds seed, seed + 1, ...; a drawn base seed when
        none is given), run in parallel processes on the cores no other task is using
        (:meth:`AttemptPool.parallel_now`; one after another in this process when there is none
        to spare: the same results); the successful one with the lowest objective cost is
        returned, and its ``detail`` names its seed
    objective : ``clearance`` | ``bending`` | ``length`` (default: clearance for posture, else length)
    checker : a trunk checker to use instead of the scene's cached one
    pool : the AttemptPool that runs ``attempts > 1`` (default: one made and closed for this call)
    budget : seconds the posture refinement may take (``posture`` queries; default
        :data:`planner.posture.DEFAULT_BUDGET`, at most :data:`planner.posture.MAX_BUDGET`); it is
        anytime: the best posture found when the budget is spent is returned
    first : with ``attempts > 1``, return the first successful attempt and stop the others
        (the fastest answer) instead of waiting for all and returning the best

    Returns
    -------
    PlanResult — status, detail, trajectory and metrics (ARCHITECTURE.md §5)
    """
    t0 = time.perf_counter()
    for name, value, lo, hi in (("seed", seed, 0, MAX_SEED), ("attempts", attempts, 1, MAX_ATTEMPTS)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | np.integer)
                                  or not lo <= value <= hi):
            raise ValueError(f"{name}: expected a whole number {lo}..{hi}, got {value!r}")
    if query.mode == "live":
        from trunkplan.formats import InputError

        raise InputError("query", "mode", "a live query runs against a controller (`trunkplan live`, "
                         "WebSocket /v1/live), not through the planner")
    seed = query.seed if seed is None else seed
    if attempts <= 1:
        return run_attempt(scene, query, seed, objective, checker, t0, budget)
    spec = planner_spec(query.planner)  # bad input raises here, in the caller, not in a child
    checker = checker or checker_for(scene)  # built once, inherited by every child
    if seed is None:  # forked children would share OMPL's random state: a base seed drawn here
        seed = int.from_bytes(os.urandom(4), "little") >> 1  # the attempts differ; the returned one repeats
    # every attempt's deadlines count from the plan's start (perf_counter is one clock across fork):
    # however the attempts are scheduled, the plan ends by time_limit + grace, the bound the
    # service's worker is held to
    with contextlib.ExitStack() as stack:
        if pool is None:
            pool = stack.enter_context(AttemptPool())
        parallel = pool.parallel_now(attempts)
        if parallel > 1:
            # the first attempt runs here, warm (no fork, no copy-on-write faults: the one-attempt
            # plan exactly), the others in the pool's children (kept warm from the pool's earlier
            # plans of the same scene and checker); with ``first``, the attempt that succeeds first
            # sets the pool's stop flag, which ends the others at their next deadline check. A
            # threaded planner's search (PRM) is OMPL's own loop, which polls no flag: its attempts
            # all run in children, and the losers are killed
            stoppable = not spec.threaded
            jobs = [(scene, query, seed + i, objective, checker, budget, t0, pool.stop) for i in range(attempts)]
            results = pool.run(_attempt, jobs, until=_succeeded if first else None, workers=parallel,
                               here=stoppable, stoppable=stoppable)
            how, rest = "parallel attempts", "the others were stopped"
        else:  # no core to spare: one after another in this process, no fork, the same results
            results = [None] * attempts
            end = t0 + float(query.time_limit) + grace_s(float(query.time_limit))
            for i in range(attempts):
                if i and time.perf_counter() > end:  # the plan's bound holds for the attempts not started too
                    break
                results[i] = _attempt(scene, query, seed + i, objective, checker, budget, t0)
                if first and results[i].success:
                    break
            pool.ran_in = ["here" if r is not None else None for r in results]  # (what the pool says of a run)
            how, rest = "attempts, one after another (no spare core)", "the others were not needed"
    done = [r for r in results if r is not None]
    ok = [r for r in done if r.success]
    best = min(ok, key=lambda r: r.cost) if ok else done[0]
    best_seed = seed + next(i for i, r in enumerate(results) if r is best)
    best.metrics["planning_time"] = time.perf_counter() - t0
    if first and ok:
        best.detail += f" (first success of {attempts} {how}, seed {best_seed}; {rest})"
    else:
        best.detail += f" (best of {attempts} {how}, seed {best_seed}; {len(ok)} succeeded)"
    return best


def _succeeded(result: PlanResult) -> bool:
    """First wins: an attempt's result that ends the others (one function, so warm children fit)."""
    return result.success


def _attempt(scene, query, seed, objective, checker, budget, t0, stop=None) -> PlanResult:
    """One attempt (in a child, or in this process): the plan's clock, the inherited checker and
    the pool's stop flag (set when another attempt succeeded first)."""
    return run_attempt(scene, query, seed, objective, checker, t0, budget, stop)


def run_query(scene, query) -> dict:
    """Plan a stored query and return the result JSON mapping (used by ``trunkplan scenes check``)."""
    return plan(scene, query).to_dict()
