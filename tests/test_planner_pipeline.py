"""The planning pipeline stage by stage: what each produces, and how each ends a plan early."""

from __future__ import annotations

import time

import numpy as np
import pytest
from _planner_common import STRAIGHT, octarm_scene, query, sphere
from trunkplan.kinematics import Section, forward
from trunkplan.planner.checkers import CheckerCache
from trunkplan.planner.objectives import objective
from trunkplan.planner.pipeline import PlanningError, Request, run_attempt
from trunkplan.planner.pipeline.finish import finish_path
from trunkplan.planner.pipeline.goal_states import sample_goals
from trunkplan.planner.pipeline.search import search
from trunkplan.planner.pipeline.start import check_start
from trunkplan.planner.registry import planner_spec
from trunkplan.planner.scene import SectionEndGoal, TipGoal

BENT = (Section(0.40, 1.0, 0.3), Section(0.35, 1.5, 2.0), Section(0.32, 2.0, -1.0))

_CACHE = CheckerCache(4)


def _request(scene, q, seed=3) -> Request:
    checker = _CACHE.get(scene)  # built (JIT, fcl) before the plan's clock starts, as run_attempt does
    req = Request(scene, q, objective(None, q.mode), planner_spec(q.planner), np.random.default_rng(seed),
                  time.perf_counter())
    req.checker = checker
    return req


def test_the_stages_in_order_give_a_checked_plan():
    scene = octarm_scene()
    q = query("goal", TipGoal((0.3, 0.0, 0.8), 1e-3), start=BENT, links="fixed")
    req = _request(scene, q)
    start = check_start(req)
    # fixed links are the start's chords, by forward kinematics
    ends = np.vstack([np.zeros(3), forward(BENT, scene.robot.dead_lengths).boundaries])
    np.testing.assert_allclose(start.fixed_links, np.linalg.norm(np.diff(ends, axis=0), axis=1), atol=1e-12)
    setup = sample_goals(req, start)
    assert setup.goals.ok and len(setup.goals.X) >= 1
    sol = setup.space.solve(setup.goals.X)
    assert sol.valid.all()  # every goal state is within limits ...
    np.testing.assert_allclose(sol.endpoints[:, -1], np.broadcast_to([0.3, 0.0, 0.8], (len(sol.valid), 3)),
                               atol=1e-9)  # ... and puts the tip on the goal
    solved = search(req, setup)
    res = finish_path(req, setup, solved)
    assert res.status == "SUCCESS"
    first = res.trajectory[0].sections
    assert [(s["s"], s["kappa"], s["phi"]) for s in first] == [tuple(s) for s in BENT]  # the start, exactly
    np.testing.assert_allclose(res.trajectory[-1].tip, [0.3, 0.0, 0.8], atol=1e-6)


def test_stage_1_names_the_section_and_field_outside_the_limits():
    scene = octarm_scene()
    bad = (STRAIGHT[0], Section(0.33, 50.0, 0.0), STRAIGHT[2])
    with pytest.raises(PlanningError) as exc:
        check_start(_request(scene, query("goal", TipGoal((0.3, 0.0, 0.8)), start=bad)))
    assert exc.value.status == "START_STATE_INVALID"
    assert "section 2" in exc.value.detail and "kappa = 50" in exc.value.detail


def test_stage_1_names_the_obstacle_the_start_touches():
    scene = octarm_scene(sphere("on-trunk", (0.0, 0.0, 0.5), 0.05))
    with pytest.raises(PlanningError) as exc:
        check_start(_request(scene, query("goal", TipGoal((0.3, 0.0, 0.8)))))
    assert exc.value.status == "START_STATE_IN_COLLISION" and "'on-trunk'" in exc.value.detail


def test_stage_1_verdicts_are_the_full_checks_on_random_starts():
    """The start check's fast verdict against the full check (contacts through the managers) on
    random starts within the limits around two balls: a start is refused exactly when the full
    check finds a contact, with its detail."""
    scene = octarm_scene(sphere("a", (0.15, 0.0, 0.6), 0.15), sphere("b", (-0.2, 0.1, 0.8), 0.15))
    rng = np.random.default_rng(11)
    refused = 0
    for _ in range(60):
        start = tuple(Section(float(rng.uniform(sec.s_min, sec.s_max)), float(rng.uniform(0.0, sec.kappa_max)),
                              float(rng.uniform(-3.1, 3.1))) for sec in scene.robot.sections)
        req = _request(scene, query("goal", TipGoal((0.3, 0.0, 0.8)), start=start))
        full = req.checker.check(start)
        if full.in_collision or full.self_collision:
            refused += 1
            with pytest.raises(PlanningError) as exc:
                check_start(req)
            assert exc.value.status == "START_STATE_IN_COLLISION"
            assert (full.nearest_obstacle or "itself") in exc.value.detail
        else:
            assert check_start(req).sections == start
    assert 10 < refused < 50, refused


def test_stage_2_ends_unreachable_goals_and_bad_section_numbers():
    scene = octarm_scene()
    req = _request(scene, query("goal", TipGoal((0.0, 0.0, 1.6), 1e-3)))
    with pytest.raises(PlanningError) as exc:
        sample_goals(req, check_start(req))
    assert exc.value.status == "NO_IK_SOLUTION"
    req = _request(scene, query("self_motion", SectionEndGoal(3, (0.0, 0.0, 1.0))))
    with pytest.raises(PlanningError) as exc:
        sample_goals(req, check_start(req))
    assert exc.value.status == "INVALID_GOAL" and "got 3" in exc.value.detail


def test_run_attempt_turns_an_early_end_into_a_result_and_bad_input_into_value_error():
    scene = octarm_scene()
    res = run_attempt(scene, query("goal", TipGoal((0.0, 0.0, 1.6), 1e-3)), 3, None, None, time.perf_counter())
    assert res.status == "NO_IK_SOLUTION" and res.trajectory == [] and res.metrics["planning_time"] > 0
    with pytest.raises(ValueError, match="NoSuchPlanner"):
        run_attempt(scene, query("goal", TipGoal((0.3, 0.0, 0.8)), planner="NoSuchPlanner"), 3, None, None, 0.0)


def test_checker_cache_keeps_the_most_recent_scenes():
    cache = CheckerCache(2)
    a, b, c = octarm_scene(), octarm_scene(), octarm_scene()
    ca = cache.get(a)
    assert cache.get(a) is ca
    cache.get(b), cache.get(c)
    assert len(cache) == 2
    assert cache.get(a) is not ca  # dropped as least recently used, built again
