"""Goals whose in-limit postures are a thin set: near the edge of reach, folded tight.

Uniform samples of the redundancy missed them, and the plan said ``NO_IK_SOLUTION`` ("no posture
within the section limits reaches ...") for goals a posture written down here reaches. Each test
gives such a witness, checked by forward kinematics against the robot's own numbers, then asks the
planner."""

from __future__ import annotations

import numpy as np
import pytest
from trunkplan.kinematics import Section, forward
from trunkplan.planner.collision import TrunkChecker
from trunkplan.planner.plan import plan
from trunkplan.planner.scene import scene_from_mapping

QUAD = {"format": "trunkplan-robot/1", "name": "quad-x", "sections": [
    {"name": "q1", "length": [0.25, 0.36], "max_curvature": 4.5, "radius": 0.045, "dead_length": 0.02},
    {"name": "q2", "length": [0.22, 0.32], "max_curvature": 5.5, "radius": 0.038, "dead_length": 0.02},
    {"name": "q3", "length": [0.18, 0.28], "max_curvature": 7.0, "radius": 0.03, "dead_length": 0.01},
    {"name": "q4", "length": [0.15, 0.24], "max_curvature": 9.0, "radius": 0.022, "dead_length": 0.0}]}
STRAIGHT3 = [{"s": 0.38, "kappa": 0.0, "phi": 0.0}, {"s": 0.35, "kappa": 0.0, "phi": 0.0},
             {"s": 0.33, "kappa": 0.0, "phi": 0.0}]


def _scene(robot, queries, obstacles=()):
    return scene_from_mapping({"format": "trunkplan-scene/1", "name": "thin", "robot": robot,
                               "obstacles": list(obstacles), "queries": queries})


def _within(robot, sections) -> bool:
    return all(sec.s_min <= s.s <= sec.s_max and abs(s.kappa) <= sec.kappa_max  # the robot file's numbers
               for sec, s in zip(robot.sections, sections, strict=True))


def _witness(scene, rows, tip):
    sections = [Section(*r) for r in rows]
    assert _within(scene.robot, sections)
    assert np.linalg.norm(forward(sections, scene.robot.dead_lengths).tip - tip) < 1e-6
    return sections


def _check(scene, res, tip):
    assert res.status == "SUCCESS", res.detail
    last = [Section(x["s"], x["kappa"], x["phi"]) for x in res.to_dict()["trajectory"][-1]["sections"]]
    assert _within(scene.robot, last)
    assert np.linalg.norm(forward(last, scene.robot.dead_lengths).tip - tip) < 1e-6
    assert not TrunkChecker(scene.robot, scene.obstacles).check(last).in_collision


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_tip_5_mm_inside_the_full_stretch(seed):
    tip = np.array([0.0, 0.0, 1.340])
    scene = _scene("octarm-vi", [
        {"name": "p", "mode": "posture", "links": "free", "goal": {"tip": tip.tolist(), "tolerance": 0.001}},
        {"name": "g", "mode": "goal", "links": "free", "start": {"sections": STRAIGHT3},
         "goal": {"tip": tip.tolist(), "tolerance": 0.001}}])
    _witness(scene, [[0.45, 0, 0], [0.42, 0, 0], [0.395, 0, 0]], tip)  # 5 mm short of 1.345 m
    for q in scene.queries:
        _check(scene, plan(scene, q, seed=seed), tip)


def test_a_four_section_fold():
    tip = np.array([0.1, 0.0, 0.35])
    scene = _scene(QUAD, [{"name": "fold", "mode": "posture", "links": "free",
                           "goal": {"tip": tip.tolist(), "tolerance": 0.001}}])
    _witness(scene, [[0.281786, 3.08328, 2.543719], [0.278351, 5.028252, -0.393281],
                     [0.270072, 6.529363, -0.348887], [0.22965, 6.969288, -0.350287]], tip)
    for seed in (1, 2):
        _check(scene, plan(scene, scene.queries[0], seed=seed), tip)


def test_a_tip_reached_only_through_an_obstacle_is_goal_in_collision():
    # it said NO_IK_SOLUTION: in-limit postures exist (this one), and every one meets the slab
    tip = np.array([0.0, 0.0, 0.30])
    slab = {"name": "gap-left", "shape": "box", "size": [0.3, 0.3, 0.06], "position": [-0.23, 0.0, 0.55]}
    queries = [{"name": "close", "mode": "posture", "links": "free", "goal": {"tip": tip.tolist(), "tolerance": 0.001}}]
    free, scene = _scene(QUAD, queries), _scene(QUAD, queries, [slab])
    _check(free, plan(free, free.queries[0], seed=1), tip)  # without the slab a posture is found
    res = plan(scene, scene.queries[0], seed=1)
    assert res.status == "GOAL_IN_COLLISION", res.detail


def test_a_tip_past_reach_is_still_no_ik_solution_and_says_what_was_searched():
    scene = _scene(QUAD, [{"name": "far", "mode": "posture", "links": "free",
                           "goal": {"tip": [0.0, 0.0, 1.2515], "tolerance": 0.001}}])
    res = plan(scene, scene.queries[0], seed=1)
    assert res.status == "NO_IK_SOLUTION" and res.planner == "posture-search"  # (it said RRTConnect)
    assert res.detail.startswith("no posture within the section limits reaches the tip [0, 0, 1.2515] (")
    assert "samples" in res.detail


@pytest.mark.parametrize("mode", ["posture", "goal"])
def test_a_tip_just_past_reach_is_reached_within_its_tolerance(mode):
    # 0.5 mm past quad-x's full stretch (1.25 m) with a 1 mm tolerance: the goal region holds the
    # stretched trunk's tip, and it was answered NO_IK_SOLUTION
    tip = np.array([0.0, 0.0, 1.2505])
    q = {"name": "q", "mode": mode, "links": "free", "goal": {"tip": tip.tolist(), "tolerance": 0.001}}
    if mode == "goal":
        q["start"] = {"sections": [{"s": 0.3, "kappa": 0.0, "phi": 0.0}, {"s": 0.27, "kappa": 0.0, "phi": 0.0},
                                   {"s": 0.23, "kappa": 0.0, "phi": 0.0}, {"s": 0.2, "kappa": 0.0, "phi": 0.0}]}
    scene = _scene(QUAD, [q])
    res = plan(scene, scene.queries[0], seed=1)
    assert res.status == "SUCCESS", res.detail
    last = [Section(x["s"], x["kappa"], x["phi"]) for x in res.to_dict()["trajectory"][-1]["sections"]]
    assert _within(scene.robot, last)
    err = np.linalg.norm(forward(last, scene.robot.dead_lengths).tip - tip)
    assert err <= 0.001 and res.metrics["max_tip_error"] == pytest.approx(err, abs=1e-9)
    assert "no posture reaches the goal tip [0, 0, 1.2505] itself: planned to [0, 0, 1.2496]" in res.detail
