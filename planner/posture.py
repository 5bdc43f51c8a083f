"""The posture optimiser: the best posture at a tip by the objective (``posture`` queries, stage 3).

Goal sampling (stage 2) ranks valid states at the tip; this refines the best one by a shrinking
random search in the state space: a round draws perturbed candidates around the best state so
far (the tip stays exact by construction: it is not part of the state), keeps the best valid one
if it improves, and shrinks the step otherwise. The search is anytime: it stops when its budget
(the request's ``budget``, default :data:`DEFAULT_BUDGET`) or the time limit is spent, and
returns the best posture so far, which is valid from the start (the best goal sample). Within the
budget the schedule is fixed, so a seed repeats the posture when the rounds end first.
"""

from __future__ import annotations

import time

import numpy as np

from .pipeline.common import Request, Setup
from .pipeline.goal_states import ranker

#: Rounds of the refinement [-].
ROUNDS = 25

#: Perturbed candidates a round [-] (each valid one costs a clearance query).
BATCH = 16

#: First step, as a share of each real bound's width (angles: radians) [-]; it shrinks by SHRINK
#: after a round without improvement and the search stops below MIN_STEP.
STEP, SHRINK, MIN_STEP = 0.2, 0.6, 1e-3

#: Share of the time limit after which no new round starts [-].
TIME_SHARE = 0.8

#: Time the refinement takes by default, and at most [s] (a request's ``budget``).
DEFAULT_BUDGET, MAX_BUDGET = 0.1, 10.0


def budget_seconds(budget: float | None) -> float:
    """A request's refinement budget [s]: the default when unset, clamped to (0, MAX_BUDGET]."""
    if budget is None:
        return DEFAULT_BUDGET
    if not 0 < budget <= MAX_BUDGET:
        raise ValueError(f"budget: expected 0 < budget <= {MAX_BUDGET:g} s, got {budget!r}")
    return float(budget)


def refine_posture(req: Request, setup: Setup) -> tuple[np.ndarray, str]:
    """The best state found (1, dim) and the result's detail sentence."""
    space, validity, rng = setup.space, setup.validity, req.rng
    if getattr(req.query.goal, "direction", None) is not None:
        # perturbing the state would turn the tip tangent: the best ranked closed-form solution is the answer
        return setup.goals.X[:1], (f"best posture by {req.objective.name} among the valid closed-form solutions "
                                   f"of the direction goal ({setup.goals.within_limits} within limits)")
    rank = ranker(req.objective, validity)
    t_start = time.perf_counter()
    budget = budget_seconds(req.budget)
    deadline = min(req.deadline(TIME_SHARE), t_start + budget)
    best = setup.goals.X[:1]
    best_cost = float(rank(best, space.solve(best))[0])
    sigma = STEP
    lo_hi = space.real_bounds()
    scale = np.r_[lo_hi[:, 1] - lo_hi[:, 0], [1.0] * space.n_angles]
    rounds, round_s = 0, 0.0
    for _ in range(ROUNDS):
        now = time.perf_counter()
        if sigma <= MIN_STEP or now + round_s > deadline:  # no round that would overrun the budget
            break
        if validity.past():  # the hard deadline, or another attempt won: the caller ends the attempt
            break
        rounds += 1
        cand = best + rng.normal(0.0, sigma, (BATCH, space.dim)) * scale
        cand[:, : space.n_real] = np.clip(cand[:, : space.n_real], lo_hi[:, 0], lo_hi[:, 1])
        ok = validity.states(cand)
        if ok.any():
            cv = cand[ok]
            costs = rank(cv, space.solve(cv))
            i = int(np.argmin(costs))
            if costs[i] < best_cost:
                best, best_cost = cv[i : i + 1], float(costs[i])
                round_s = max(round_s, time.perf_counter() - now)
                continue
        sigma *= SHRINK
        round_s = max(round_s, time.perf_counter() - now)
    spent = time.perf_counter() - t_start
    first = "" if setup.goals.first_valid_at is None else \
        f"first valid posture after {1e3 * (setup.goals.first_valid_at - req.t0):.0f} ms; "
    return best, (f"best posture by {req.objective.name} among {setup.goals.within_limits} in-limit samples ({first}"
                  f"{rounds} refinement rounds in {1e3 * spent:.0f} ms of a {1e3 * budget:.0f} ms budget)")
