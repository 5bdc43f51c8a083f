"""What every stage of the pipeline shares: the request, the planning setup, the early-end error."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..goals import GoalSet
from ..objectives import Objective
from ..registry import PlannerSpec
from ..result import PlanResult
from ..spaces import Polyline, TrunkSpace
from ..validity import Validity

#: Share of the time limit spent finding goal states before the search [-].
GOAL_SHARE = 0.25

#: Slack past ``time_limit`` a plan may take: ``DEADLINE_GRACE_S + GRACE_SHARE × time_limit``,
#: at most ``GRACE_MAX_S`` [s] (:func:`grace_s`; 1.5 s for a 2 s plan, 4 s from 12 s on: always
#: inside the service's worker kill bound, ``plan_grace_s`` = 10 s). The search ends by the time limit, and finishing
#: (simplification, densification, the re-check, time parameterization, metrics) must be done
#: by the hard deadline ``time_limit + grace``; the share keeps a plan that found its path late
#: on a loaded machine from failing for want of a second. Every phase checks the hard deadline
#: between units of work that each take well under the grace; a phase past it ends the plan
#: TIMED_OUT, its detail naming the phase (:meth:`Request.check_time`).
DEADLINE_GRACE_S = 1.0
GRACE_SHARE = 0.25
GRACE_MAX_S = 4.0


def grace_s(time_limit: float) -> float:
    """The grace past ``time_limit`` [s] before a plan is stopped."""
    return min(DEADLINE_GRACE_S + GRACE_SHARE * float(time_limit), GRACE_MAX_S)


class PlanningError(Exception):
    """A plan that ends early with a status (not a bug): carries the status and its detail."""

    def __init__(self, status: str, detail: str):
        super().__init__(detail)
        self.status, self.detail = status, detail


@dataclass
class Request:
    """One attempt's inputs, as every stage sees them.

    scene, query : the scene and its query;  objective : the attempt's objective
    spec : the OMPL planner;  rng : the attempt's random numbers (seeded);  t0 : its start (perf_counter)
    checker : the scene's trunk checker;  budget : the posture refinement's time [s]
    """

    scene: object
    query: object
    objective: Objective
    spec: PlannerSpec
    rng: np.random.Generator
    t0: float
    checker: object = None
    #: time the posture refinement may take [s] (None: planner.posture.DEFAULT_BUDGET)
    budget: float | None = None
    #: the phase running now, named by a TIMED_OUT detail
    phase: str = "start check"
    #: seconds spent building the scene's collision checker in this attempt (once per scene and
    #: process, then cached): not counted against the hard deadline
    setup_s: float = 0.0
    #: set when another attempt of the plan succeeded first (:class:`planner.attempts.StopFlag`;
    #: None: alone): every deadline check then ends this attempt
    stop: object = None

    @property
    def robot(self):
        return self.scene.robot

    @property
    def time_limit(self) -> float:
        return float(self.query.time_limit)

    @property
    def planner_name(self) -> str:
        if self.query.mode == "posture":  # no OMPL planner: its results all say so, failures too
            return "posture-search"
        return self.query.planner or "RRTConnect"

    def deadline(self, share: float) -> float:
        """perf_counter time at which ``share`` of the time limit is used up."""
        return self.t0 + share * self.time_limit

    @property
    def hard_deadline(self) -> float:
        """perf_counter time past which no phase goes on: ``t0 + time_limit +`` :func:`grace_s` (plus the
        one-time build of the scene's checker, :attr:`setup_s`)."""
        return self.t0 + self.setup_s + self.time_limit + grace_s(self.time_limit)

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def enter(self, phase: str) -> None:
        """End the running phase (TIMED_OUT naming it when past the hard deadline) and start ``phase``."""
        self.check_time()
        self.phase = phase

    def check_time(self, phase: str | None = None) -> None:
        """Raise TIMED_OUT naming the phase when the hard deadline has passed or another attempt
        succeeded first."""
        if self.stopped or time.perf_counter() > self.hard_deadline:
            raise self.timed_out(phase)

    @property
    def stopped(self) -> bool:
        """True once another attempt of the plan succeeded first (:attr:`stop` is set)."""
        return self.stop is not None and self.stop.is_set()

    def timed_out(self, phase: str | None = None) -> PlanningError:
        """The error that ends the attempt past its hard deadline: TIMED_OUT naming the phase (its
        detail says "stopped" when the checks ended because another attempt succeeded first: a
        result the plan drops, never returned)."""
        if self.stopped:
            return PlanningError("TIMED_OUT", f"{phase or self.phase}: stopped after {self.elapsed():.2f} s, "
                                 "another attempt succeeded first")
        return PlanningError("TIMED_OUT", f"{phase or self.phase}: past the time limit of {self.time_limit:g} s "
                             f"(+ {grace_s(self.time_limit):.3g} s grace) after {self.elapsed():.2f} s; "
                             "the plan was stopped")

    def failed(self, status: str, detail: str) -> PlanResult:
        """The result of an attempt that ended early."""
        q = self.query
        return PlanResult(status, detail, q.mode, self.planner_name, self.robot,
                          metrics={"planning_time": self.elapsed()}, scene=self.scene.ref)


@dataclass
class Setup:
    """What goal sampling hands on: the search space, validity, start state and goal states.

    start : the start state (None for a posture query without a start)
    reference_tip : the tip the result's tip error is measured against (self_motion, goal, posture)
    start_sections : the start posture, made the first waypoint exactly (motion modes)
    reference_path : the tip path of ``follow``
    """

    space: TrunkSpace
    validity: Validity
    start: np.ndarray | None
    goals: GoalSet
    reference_tip: np.ndarray | None
    start_sections: tuple | None = None
    reference_path: Polyline | None = field(default=None)
    #: said after the result's detail (e.g. that the goal was reached within its tolerance only)
    note: str = ""


def fmt(p) -> str:
    """A point for a detail sentence, to 0.1 mm (a goal 0.5 mm past reach read as the reach itself)."""
    def one(v) -> str:
        text = f"{float(v):.4f}".rstrip("0").rstrip(".")
        return "0" if text in ("-0", "") else text
    return "[" + ", ".join(one(v) for v in p) + "]"
