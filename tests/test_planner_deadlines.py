"""Every planner phase checks the hard deadline ``time_limit + grace_s(time_limit)`` (issue 11).

A plan that would run far past its time limit (a long robot: huge densification, a long re-check
and time parameterization) returns TIMED_OUT within the bound, in-process, with no worker killed;
with the deadline pushed out of the way (the old behaviour) the same plan runs well past it.
The wall-clock bounds are generous (+ 1 s) so load cannot flake them.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from _planner_common import octarm_scene, query
from trunkplan.planner.checkers import CheckerCache, checker_for
from trunkplan.planner.objectives import objective
from trunkplan.planner.pipeline import Request, common, run_attempt
from trunkplan.planner.pipeline.finish import result_from_states
from trunkplan.planner.pipeline.goal_states import sample_goals
from trunkplan.planner.pipeline.start import check_start
from trunkplan.planner.plan import plan
from trunkplan.planner.posture import refine_posture
from trunkplan.planner.registry import planner_spec
from trunkplan.planner.scene import TipGoal, query_from_mapping, scene_from_mapping
from trunkplan.planner.timing import SECONDS_PER_WAYPOINT
from trunkplan.planner.validity import Validity

GRACE = common.grace_s
SLACK = 1.0  #: on top of the bound: load on a shared machine, never the behaviour under test
PHASES = ("start check", "goal sampling", "search", "simplification", "densification", "densification re-check",
          "time parameterization", "posture refinement", "metrics")


def _long_trunk_scene(length: float = 16.0):
    """Three 16 m sections (the schema allows 20): a motion moves the tube by tens of metres, so
    densifying it at 1 cm takes thousands of waypoints, each checked and time-parameterized."""
    secs = [{"name": f"s{i}", "length": [0.6 * length, length], "max_curvature": 1.0, "radius": 0.01,
             "dead_length": 0.0} for i in range(3)]
    robot = {"format": "trunkplan-robot/1", "name": "long-trunk", "sections": secs}
    return scene_from_mapping({"format": "trunkplan-scene/1", "name": "long", "robot": robot, "obstacles": [
        {"name": "far", "shape": "sphere", "radius": 0.1, "position": [50.0, 50.0, 50.0]}]})


def _long_goal_query(scene, time_limit: float, length: float = 16.0):
    start = [{"s": 0.8 * length, "kappa": 0.0, "phi": 0.0}] * 3
    return query_from_mapping({"mode": "goal", "start": {"sections": start}, "goal": {"tip": [14.4, 0.0, 33.6]},
                               "time_limit": time_limit}, scene.robot)


def _timed_plan(scene, q):
    checker_for(scene)  # the one-time build (not counted against the deadline) out of the measurement
    t = time.perf_counter()
    res = plan(scene, q, seed=1)
    return res, time.perf_counter() - t


def test_a_plan_of_a_long_trunk_ends_timed_out_within_the_bound_naming_its_phase(monkeypatch):
    # waypoints every 4 mm (5 000+ of them): at 1 cm the compiled IK and checks finish this plan
    # within the bound, and the old behaviour below would have nothing to show
    from trunkplan.planner.pipeline import finish

    monkeypatch.setattr(finish, "WAYPOINT_RESOLUTION", 0.004)
    scene = _long_trunk_scene()
    q = _long_goal_query(scene, 0.5)
    bound = q.time_limit + GRACE(q.time_limit)
    res, took = _timed_plan(scene, q)
    assert res.status == "TIMED_OUT", res.detail
    assert took < bound + SLACK
    phase = res.detail.split(":")[0]
    assert phase in PHASES and "past the time limit of 0.5 s" in res.detail
    assert res.metrics["planning_time"] < bound + SLACK
    # the old behaviour: no hard deadline; the same plan outlives time_limit + grace by far
    monkeypatch.setattr(common, "DEADLINE_GRACE_S", 1e9)  # (grace_s reads them at call time)
    monkeypatch.setattr(common, "GRACE_MAX_S", 1e9)
    old, old_took = _timed_plan(scene, q)
    assert old.status == "SUCCESS", old.detail
    assert len(old.trajectory) > 1000  # thousands of waypoints densified, checked and timed
    assert old_took > bound


def _request(scene, q, left: float) -> Request:
    """A request whose hard deadline is ``left`` seconds away."""
    checker = CheckerCache(2).get(scene)
    t0 = time.perf_counter() - q.time_limit - GRACE(q.time_limit) + left
    req = Request(scene, q, objective(None, q.mode), planner_spec(q.planner), np.random.default_rng(1), t0)
    req.checker = checker
    return req


def test_validity_answers_invalid_past_its_deadline_and_says_so():
    scene = octarm_scene()
    req = _request(scene, query("goal", TipGoal((0.3, 0.0, 0.8))), left=10.0)
    setup = sample_goals(req, check_start(req))
    x0, goal = setup.start, setup.goals.X[0]
    live = Validity(setup.space, req.checker)
    assert live.state(x0) and live.state(goal)  # both valid without a deadline
    dense, ok = live.densify(np.stack([x0, goal]))
    assert ok and len(dense) > 10
    gone = Validity(setup.space, req.checker, deadline=time.perf_counter() - 1e-3)
    assert not gone.state(x0) and not gone.motion(x0, goal) and gone.expired
    cut, ok = gone.densify(np.stack([x0, goal]))
    assert not ok and len(cut) == 1
    assert not gone.states(np.repeat(x0[None], 1000, axis=0)).any()


def test_goal_sampling_past_the_deadline_is_timed_out_not_a_verdict_on_the_goal():
    scene = octarm_scene()
    req = _request(scene, query("goal", TipGoal((0.3, 0.0, 0.8))), left=10.0)
    start = check_start(req)
    req.t0 -= 10.0  # the deadline passes while goal states are drawn
    with pytest.raises(common.PlanningError) as exc:
        sample_goals(req, start)
    assert exc.value.status == "TIMED_OUT" and exc.value.detail.startswith("goal sampling: ")


def test_time_parameterization_does_not_start_when_its_cost_would_pass_the_deadline():
    scene = octarm_scene()  # no obstacles: the clearance metric is free
    req = _request(scene, query("goal", TipGoal((0.3, 0.0, 0.8))), left=10.0)
    setup = sample_goals(req, check_start(req))
    m = 20_000
    X = np.repeat(setup.goals.X[:1], m, axis=0)
    req.t0 = time.perf_counter() - req.time_limit - GRACE(req.time_limit) + 0.5 * m * SECONDS_PER_WAYPOINT
    t = time.perf_counter()
    with pytest.raises(common.PlanningError) as exc:
        result_from_states(req, setup, "test", X, "")
    assert exc.value.status == "TIMED_OUT"
    assert exc.value.detail.startswith(f"time parameterization ({m} waypoints")
    assert time.perf_counter() - t < 0.5 * m * SECONDS_PER_WAYPOINT + SLACK


def test_posture_refinement_takes_nothing_checked_past_the_deadline_and_the_attempt_times_out():
    scene = octarm_scene()
    q = query("posture", TipGoal((0.3, 0.0, 0.8)), start=None, links="free", time_limit=5.0)
    req = _request(scene, q, left=10.0)
    setup = sample_goals(req, check_start(req))
    setup.validity.deadline = time.perf_counter() - 1e-3
    req.budget = 2.0
    best, _ = refine_posture(req, setup)
    np.testing.assert_array_equal(best, setup.goals.X[:1])  # no candidate past the deadline was taken
    assert setup.validity.expired
    # through the whole attempt: a time limit the start check and goal sampling already use up
    res = run_attempt(scene, q, 1, None, req.checker, time.perf_counter() - q.time_limit - GRACE(q.time_limit) - 1.0)
    assert res.status == "TIMED_OUT" and res.detail.split(":")[0] in PHASES


def test_the_grace_is_capped_inside_the_worker_kill_bound():
    from trunkplan.service.settings import Settings

    assert GRACE(2.0) == pytest.approx(1.5)
    assert GRACE(30.0) == common.GRACE_MAX_S < Settings().plan_grace_s
