"""End-to-end planning: the four modes, status codes, reproducibility, planners, attempts.

Every successful plan is checked independently of the planner's own bookkeeping: limits
with SectionLimits, collision with the checker's full ``check`` (broadphase path, not the
planner's fast path), tip errors and waypoint spacing with kinematics.forward, actuator
rates with finite differences.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from _planner_common import STRAIGHT, box, max_backbone_step, octarm_scene, query, sections_of, sphere
from trunkplan.kinematics import Section, chain_redundancy_from_endpoints, forward
from trunkplan.planner.collision import TrunkChecker
from trunkplan.planner.plan import plan
from trunkplan.planner.registry import available
from trunkplan.planner.scene import PathGoal, RedundancyGoal, SectionEndGoal, TipGoal
from trunkplan.planner.spaces import Polyline
from trunkplan.planner.timing import actuator_paths, finite_rates

BALL = sphere("ball", (0.12, 0.0, 0.55), 0.03)


def assert_good_trajectory(scene, q, res, tip_tol=1e-3):
    assert res.status == "SUCCESS", res.detail
    robot = scene.robot
    checker = TrunkChecker(robot, scene.obstacles)
    secs = sections_of(res)
    for sec in secs:
        assert all(lim.contains(s) for lim, s in zip(robot.limits, sec, strict=True))
        assert checker.check(sec).valid
    assert max_backbone_step(robot, res) <= 0.01 * 1.05
    t = np.array([w.t for w in res.trajectory])
    assert t[0] == 0.0 and np.all(np.diff(t) >= 0)
    S = np.array([[s.s for s in sec] for sec in secs])
    K = np.array([[s.kappa for s in sec] for sec in secs])
    P = np.array([[s.phi for s in sec] for sec in secs])
    v, a = finite_rates(actuator_paths(robot, S, K, P), t)
    assert v <= robot.actuators.speed * (1 + 1e-5)
    assert a <= robot.actuators.acceleration * (1 + 1e-5)
    assert res.metrics["duration"] == pytest.approx(t[-1])
    tips = np.array([forward(sec, robot.dead_lengths).tip for sec in secs])
    np.testing.assert_allclose(tips, [w.tip for w in res.trajectory], atol=1e-9)
    clear = min(checker.clearance(S[i], K[i], P[i]) for i in range(len(S)))
    assert res.metrics["min_clearance"] == pytest.approx(clear, abs=1e-9)
    if q.start is not None and q.mode in ("self_motion", "goal", "follow"):
        start_bb = forward(q.start, robot.dead_lengths, 8).backbone
        np.testing.assert_allclose(forward(secs[0], robot.dead_lengths, 8).backbone, start_bb, atol=1e-6)
    return tips


def test_self_motion_section_end_holds_the_tip():
    scene = octarm_scene(BALL)
    q = query("self_motion", SectionEndGoal(2, (0.1, 0.0, 0.72)))
    res = plan(scene, q)
    tips = assert_good_trajectory(scene, q, res)
    tip0 = forward(STRAIGHT, scene.robot.dead_lengths).tip
    assert np.linalg.norm(tips - tip0, axis=1).max() <= 1e-3
    assert res.metrics["max_tip_error"] <= 1e-3
    end = forward(sections_of(res)[-1], scene.robot.dead_lengths).boundaries[1]
    np.testing.assert_allclose(end, [0.1, 0.0, 0.72], atol=1e-6)  # the goal is met exactly
    # fig. 1 from a straight start needs free links: the links changed along the way
    assert res.links[0] + res.links[1] < 0.765 - 1e-3


def test_self_motion_redundancy_goal_and_fixed_links_from_straight_is_no_ik():
    scene = octarm_scene()
    q = query("self_motion", RedundancyGoal((0.7,), (1.0, 0.5)))
    res = plan(scene, q)
    assert_good_trajectory(scene, q, res)
    last = res.trajectory[-1].redundancy
    assert (last["r1"], last["theta1"], last["theta2"]) == pytest.approx((0.7, 1.0, 0.5), abs=1e-6)
    t0 = time.perf_counter()
    fixed = plan(scene, query("self_motion", RedundancyGoal((0.7,), (1.0, 0.5)), links="fixed", time_limit=5.0))
    assert fixed.status == "NO_IK_SOLUTION"  # straight and fixed: r1's bounds collapse to l1 + l2
    assert time.perf_counter() - t0 < 1.0  # fast, not a timeout


def test_goal_mode_reaches_the_tip():
    scene = octarm_scene(BALL)
    target = (0.3, 0.2, 0.8)
    q = query("goal", TipGoal(target, 1e-3))
    res = plan(scene, q)
    tips = assert_good_trajectory(scene, q, res)
    assert np.linalg.norm(tips[-1] - target) <= 1e-3
    assert res.metrics["max_tip_error"] == pytest.approx(np.linalg.norm(tips[-1] - target), abs=1e-12)


def test_follow_advances_monotonically_along_the_path():
    scene = octarm_scene(BALL)
    pts = ((0.0015, 0.0, 1.095), (0.0, 0.0, 0.98), (0.08, 0.0, 0.93))  # starts 1.5 mm off the start tip
    q = query("follow", PathGoal(pts, 2e-3))
    res = plan(scene, q)
    tips = assert_good_trajectory(scene, q, res)
    line = Polyline(np.array(pts))
    assert line.distance(tips).max() <= 2e-3
    # progress: arc-length position of each tip's projection never decreases
    fine = line.at(np.linspace(0, 1, 4001))
    progress = np.array([np.argmin(np.linalg.norm(fine - p, axis=1)) for p in tips])
    assert np.all(np.diff(progress) >= -1)
    np.testing.assert_allclose(tips[-1], pts[-1], atol=1e-6)


@pytest.mark.parametrize("robot", ["duo-trunk", "quad-trunk"])
def test_other_section_counts(robot):
    scene = octarm_scene(robot=robot)
    R = scene.robot
    start = tuple(Section(0.5 * (s.s_min + s.s_max), 0.5, 0.0) for s in R.sections)
    tip0 = forward(start, R.dead_lengths).tip
    q = query("goal", TipGoal(tuple(tip0 + [0.06, 0.05, -0.05]), 1e-3), start=start)
    res = plan(scene, q)
    assert_good_trajectory(scene, q, res)
    assert len(res.trajectory[0].redundancy) == 2 * R.n - 3
    for secs, w in zip(sections_of(res), res.trajectory, strict=True):  # the scalar form on independent FK
        _, radii, dih = chain_redundancy_from_endpoints(forward(secs, R.dead_lengths).boundaries)
        assert list(w.redundancy.values()) == pytest.approx([*radii, *dih], abs=1e-9)


def test_posture_maximizes_clearance():
    wall = box("wall", (0.25, 0.0, 0.6), (0.05, 0.6, 0.3))
    scene = octarm_scene(wall)
    q = query("posture", TipGoal((0.35, 0.05, 0.85), 1e-3), start=None)
    res = plan(scene, q)
    assert res.status == "SUCCESS", res.detail
    assert len(res.trajectory) == 1
    secs = sections_of(res)[0]
    checker = TrunkChecker(scene.robot, scene.obstacles)
    assert checker.check(secs).valid
    np.testing.assert_allclose(forward(secs, scene.robot.dead_lengths).tip, (0.35, 0.05, 0.85), atol=1e-9)
    # better than a typical valid posture of the same tip (the median of the goal samples)
    from trunkplan.planner.goals import tip_sampler
    from trunkplan.planner.spaces import TrunkSpace
    from trunkplan.planner.validity import Validity

    space = TrunkSpace(scene.robot, tip=np.array([0.35, 0.05, 0.85]))
    validity = Validity(space, checker)
    X = tip_sampler(space, space.tip, None)(np.random.default_rng(9), 4096)
    sol = space.solve(X)
    ok = validity.states(X, sol)
    idx = np.nonzero(ok)[0][:40]
    typical = np.median([validity.clearance(sol, i) for i in idx])
    assert res.metrics["min_clearance"] > typical


# ------------------------------------------------------------------ statuses


def test_start_state_invalid_and_in_collision():
    scene = octarm_scene(sphere("on-trunk", (0.0, 0.0, 0.5), 0.05))
    too_long = (Section(0.5, 0.0, 0.0),) + STRAIGHT[1:]
    res = plan(scene, query("self_motion", SectionEndGoal(2, (0.1, 0.0, 0.72)), start=too_long))
    assert res.status == "START_STATE_INVALID" and "section 1" in res.detail
    res = plan(scene, query("self_motion", SectionEndGoal(2, (0.1, 0.0, 0.72))))
    assert res.status == "START_STATE_IN_COLLISION" and "on-trunk" in res.detail
    wrong_n = plan(scene, query("goal", TipGoal((0.3, 0, 0.8)), start=STRAIGHT[:2]))
    assert wrong_n.status == "START_STATE_INVALID"


def test_no_ik_solution_is_fast():
    scene = octarm_scene()
    t0 = time.perf_counter()
    res = plan(scene, query("goal", TipGoal((0.0, 0.0, 1.6), 1e-3), time_limit=10.0))
    assert res.status == "NO_IK_SOLUTION" and res.detail
    assert time.perf_counter() - t0 < 1.0
    far = plan(scene, query("self_motion", SectionEndGoal(2, (0.4, 0.0, 0.5))))  # |tip - p2| > l3's reach
    assert far.status == "NO_IK_SOLUTION"


def test_goal_in_collision():
    scene = octarm_scene(box("block", (0.3, 0.0, 0.8), (0.12, 0.12, 0.12)))
    res = plan(scene, query("goal", TipGoal((0.3, 0.0, 0.8), 1e-3)))
    assert res.status == "GOAL_IN_COLLISION" and "collides" in res.detail


def test_invalid_goals():
    scene = octarm_scene()
    res = plan(scene, query("self_motion", SectionEndGoal(3, (0.0, 0.0, 1.0))))
    assert res.status == "INVALID_GOAL" and "section" in res.detail
    res = plan(scene, query("follow", PathGoal(((0.2, 0.0, 0.9), (0.2, 0.0, 0.8)), 1e-3)))
    assert res.status == "INVALID_GOAL" and "path starts" in res.detail
    res = plan(scene, query("self_motion", RedundancyGoal((0.7, 0.2), (1.0, 0.5, 0.1))))
    assert res.status == "INVALID_GOAL"


def test_timed_out_when_the_time_limit_is_too_short():
    # the direct motion to the goal is blocked, and 1 ms allows no detour
    wall = box("wall", (0.1, 0.0, 0.7), (0.02, 0.3, 0.2))
    scene = octarm_scene(wall)
    q = query("goal", TipGoal((0.3, 0.0, 0.75), 1e-3), time_limit=0.001)
    res = plan(scene, q)
    assert res.status == "TIMED_OUT", res.detail


# ------------------------------------------------------------------ determinism, planners, attempts


def test_same_seed_same_plan():
    scene = octarm_scene(BALL)
    q = query("goal", TipGoal((0.3, 0.2, 0.8), 1e-3), seed=11)
    a, b = plan(scene, q).to_dict(), plan(scene, q).to_dict()
    assert a["trajectory"] == b["trajectory"]
    assert a["id"] != b["id"]


def test_result_json_has_the_design_shape():
    scene = octarm_scene()
    res = plan(scene, query("self_motion", RedundancyGoal((0.7,), (1.0, 0.5))))
    doc = json.loads(res.to_json())
    assert list(doc) == ["id", "status", "detail", "mode", "planner", "robot", "robot_hash", "scene", "links",
                         "trajectory", "metrics"]
    assert set(doc["metrics"]) == {"planning_time", "min_clearance", "path_length", "max_tip_error", "duration",
                                "angle_error"}
    w = doc["trajectory"][0]
    assert set(w) == {"t", "tip", "sections", "redundancy"}
    assert set(w["redundancy"]) == {"r1", "theta1", "theta2"}
    assert set(w["sections"][0]) == {"s", "kappa", "phi"}
    assert doc["mode"] == "self_motion" and doc["planner"] == "RRTConnect" and doc["robot"]["name"] == "octarm-vi"
    assert doc["scene"] == {"name": scene.name, "revision": 1, "hash": scene.ref.hash}


@pytest.mark.parametrize("name", available())
def test_every_registered_planner_plans(name):
    """Each planner's SUCCESS is a path from the start, no backbone point moving more than 1 cm
    between waypoints (independent forward kinematics). AORRTC returns paths of goal states alone
    ("zero-length path"): they got the start glued on as their first waypoint, one unchecked jump
    of up to 20 cm that the executor's interpolation then took through the ball."""
    scene = octarm_scene()
    q = query("self_motion", RedundancyGoal((0.7,), (1.0, 0.5)), planner=name, time_limit=0.4)
    res = plan(scene, q)
    assert res.status == "SUCCESS", f"{name}: {res.detail}"
    assert res.planner == name
    assert sections_of(res)[0] == STRAIGHT
    assert max_backbone_step(scene.robot, res) <= 0.01 + 1e-6, name


def test_parallel_attempts_return_the_best():
    scene = octarm_scene(BALL)
    q = query("goal", TipGoal((0.3, 0.2, 0.8), 1e-3), seed=5)
    res = plan(scene, q, attempts=2)
    assert res.status == "SUCCESS"
    assert "best of 2" in res.detail
    singles = [plan(scene, q, seed=s) for s in (5, 6)]
    assert res.metrics["path_length"] == pytest.approx(min(r.metrics["path_length"] for r in singles))


def test_objectives_steer_the_posture():
    from trunkplan.planner.objectives import bending

    scene = octarm_scene(box("wall", (0.25, 0.0, 0.6), (0.05, 0.6, 0.3)))
    q = query("posture", TipGoal((0.35, 0.05, 0.85), 1e-3), start=None)
    by_clear = plan(scene, q, objective="clearance")
    by_bend = plan(scene, q, objective="bending")
    assert by_clear.success and by_bend.success

    def energy(res):
        sec = sections_of(res)[0]
        return float(bending(np.array([s.s for s in sec]), np.array([s.kappa for s in sec])))

    assert energy(by_bend) < energy(by_clear)
    assert by_clear.metrics["min_clearance"] > by_bend.metrics["min_clearance"]


@pytest.mark.parametrize("objective", ["clearance", "bending", "length"])
def test_optimizing_planner_with_each_objective(objective):
    scene = octarm_scene(BALL)
    q = query("self_motion", SectionEndGoal(2, (0.1, 0.0, 0.72)), planner="RRTstar", time_limit=1.0)
    res = plan(scene, q, objective=objective)
    assert_good_trajectory(scene, q, res)


def test_posture_budget_is_anytime_and_only_improves():
    """A tiny budget returns the best goal sample unrefined (valid all the same); a larger one refines
    it: the same seed draws the same samples, and a refinement round keeps only improvements."""
    wall = box("wall", (0.25, 0.0, 0.6), (0.05, 0.6, 0.3))
    scene = octarm_scene(wall)
    q = query("posture", TipGoal((0.35, 0.05, 0.85), 1e-3), start=None, time_limit=10.0)
    quick = plan(scene, q, budget=1e-6)
    full = plan(scene, q, budget=5.0)
    checker = TrunkChecker(scene.robot, scene.obstacles)
    for res in (quick, full):
        assert res.status == "SUCCESS", res.detail
        secs = sections_of(res)[0]
        assert checker.check(secs).valid
        np.testing.assert_allclose(forward(secs, scene.robot.dead_lengths).tip, (0.35, 0.05, 0.85), atol=1e-9)
    assert "0 refinement rounds" in quick.detail and "first valid posture after" in quick.detail
    assert "0 refinement rounds" not in full.detail
    assert full.metrics["min_clearance"] >= quick.metrics["min_clearance"] - 1e-12  # never worse than its start


@pytest.mark.parametrize("budget", [0.0, -1.0, 11.0])
def test_posture_budget_out_of_bounds_is_refused(budget):
    scene = octarm_scene()
    q = query("posture", TipGoal((0.35, 0.05, 0.85), 1e-3), start=None)
    with pytest.raises(ValueError, match="budget"):
        plan(scene, q, budget=budget)
