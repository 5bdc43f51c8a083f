"""Tip direction goals (issue 14 §1) through the scene form, the planner and ``trunkplan plan``.

Every plan is checked with forward kinematics of its waypoints, independently of the solver:
the final tip within the goal's tolerance, the final tip tangent (z axis of the last section
frame) within its angle tolerance, every waypoint within the section limits and free of the
obstacles (the checker's full check).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from trunkplan.formats import InputError
from trunkplan.kinematics import Robot, Section, check_sections, forward
from trunkplan.planner.collision import TrunkChecker
from trunkplan.planner.plan import plan
from trunkplan.planner.scene import load_scene, query_from_mapping, save_scene, scene_from_mapping

ROOT = Path(__file__).resolve().parents[1]
SHELF = ROOT / "scenes" / "cluttered-shelf.yaml"
STRAIGHT = {"sections": [{"s": 0.38, "kappa": 0.0, "phi": 0.0}, {"s": 0.35, "kappa": 0.0, "phi": 0.0},
                         {"s": 0.33, "kappa": 0.0, "phi": 0.0}]}


def tangent_angle(robot: Robot, sections, direction) -> tuple[float, np.ndarray]:
    fw = forward(sections, robot.dead_lengths)
    tz = fw.frames[-1][:3, 2]
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    return float(np.arccos(np.clip(tz @ d, -1.0, 1.0))), fw.tip


def assert_meets_direction(scene, tip, direction, tol, angle_tol, result: dict):
    assert result["status"] == "SUCCESS", result["detail"]
    robot = scene.robot
    secs = [tuple(Section(**s) for s in w["sections"]) for w in result["trajectory"]]
    angle, got_tip = tangent_angle(robot, secs[-1], direction)
    assert np.linalg.norm(got_tip - np.asarray(tip)) <= tol
    assert angle <= angle_tol
    assert result["metrics"]["angle_error"] == pytest.approx(angle, abs=1e-6)
    checker = TrunkChecker(robot, scene.obstacles)
    for sec in secs:
        assert check_sections(robot, sec).ok
        assert checker.check(sec).valid
    return secs


@pytest.mark.parametrize("query", ["shelf-posture-pointing-in", "reach-into-shelf-pointing-in"])
def test_shipped_direction_queries_through_trunkplan_plan(query):
    out = subprocess.run([sys.executable, "-m", "trunkplan.cli", "plan", str(SHELF), "--query", query, "--json"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    scene = load_scene(SHELF)
    q = scene.query(query)
    secs = assert_meets_direction(scene, q.goal.tip, q.goal.direction, q.goal.tolerance, q.goal.angle_tolerance,
                                  result)
    if q.mode == "goal":  # a motion from the start, whose own tangent is far from the goal's
        assert [s.as_dict() for s in secs[0]] == [s.as_dict() for s in q.start]
        assert tangent_angle(scene.robot, secs[0], q.goal.direction)[0] > 1.0
        assert len(secs) > 10


@pytest.mark.parametrize("direction", [[0.8, 0.0, 0.6], [0.6, -0.48, 0.64]])
@pytest.mark.parametrize("mode", ["posture", "goal"])
def test_direction_plans_in_the_shelf(mode, direction):
    scene = load_scene(SHELF)
    doc = {"mode": mode, "links": "free", "seed": 3, "time_limit": 10.0,
           "goal": {"tip": [0.46, 0.02, 0.68], "tolerance": 0.002, "direction": direction, "angle_tolerance": 0.03}}
    if mode == "goal":
        doc["start"] = STRAIGHT
    res = plan(scene, query_from_mapping(doc, scene.robot)).to_dict()
    assert_meets_direction(scene, [0.46, 0.02, 0.68], direction, 0.002, 0.03, res)


def test_unreachable_direction_is_no_ik_solution_with_the_closest_angle():
    scene = scene_from_mapping({"format": "trunkplan-scene/1", "name": "empty", "robot": "octarm-vi"})
    robot = scene.robot
    top = sum(sec.s_max for sec in robot.sections) + float(np.sum(robot.dead_lengths))
    # nearly the fully stretched trunk: its tangent can only be close to +z
    doc = {"mode": "posture", "links": "free", "seed": 1,
           "goal": {"tip": [0.0, 0.0, 0.95 * top], "direction": [1.0, 0.0, 0.0], "angle_tolerance": 0.05}}
    res = plan(scene, query_from_mapping(doc, robot))
    assert res.status == "NO_IK_SOLUTION", res.detail
    assert "closest angle" in res.detail and "direction" in res.detail
    angle = float(res.detail.split("closest angle found is ")[1].split(" rad")[0])
    assert 0.05 < angle < math.pi / 2
    assert res.trajectory == []


def _query(goal, mode="posture", **kw):
    robot = load_scene(SHELF).robot
    return query_from_mapping({"mode": mode, "links": "free", "goal": goal, **kw}, robot)


def test_full_orientation_is_rejected_explaining_roll():
    with pytest.raises(InputError) as e:
        _query({"tip": [0.4, 0.0, 0.7], "orientation": [0.0, 0.7071068, 0.0, 0.7071068]})
    assert e.value.field == "goal"
    assert "roll" in e.value.problem and "direction" in e.value.problem and "torsion" in e.value.problem


def test_direction_must_be_a_unit_vector_and_near_unit_ones_are_normalized():
    with pytest.raises(InputError) as e:
        _query({"tip": [0.4, 0.0, 0.7], "direction": [2.0, 0.0, 0.0]})
    assert e.value.field == "goal" and "unit vector" in e.value.problem and "length 2" in e.value.problem
    with pytest.raises(InputError, match="unit vector"):
        _query({"tip": [0.4, 0.0, 0.7], "direction": [0.0, 0.0, 0.0]})
    q = _query({"tip": [0.4, 0.0, 0.7], "direction": [0.6, 0.0, 0.8004]})
    assert np.linalg.norm(q.goal.direction) == pytest.approx(1.0, abs=1e-15)
    assert q.goal.angle_tolerance == 0.05  # the default


@pytest.mark.parametrize(("goal", "mode", "extra", "field", "match"), [
    ({"tip": [0.4, 0.0, 0.7], "direction": [1.0, 0.0, 0.0], "angle_tolerance": 0.0}, "posture", {}, "goal",
     "angle_tolerance"),
    ({"tip": [0.4, 0.0, 0.7], "direction": [1.0, 0.0, 0.0], "angle_tolerance": 2.0}, "posture", {}, "goal",
     "angle_tolerance"),
    ({"tip": [0.4, 0.0, 0.7], "angle_tolerance": 0.1}, "posture", {}, "goal", "with a direction only"),
    ({"path": [[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]], "direction": [1.0, 0.0, 0.0]}, "follow",
     {"start": STRAIGHT}, "goal", "tip goals only"),
    ({"tip": [0.4, 0.0, 0.7], "direction": [1.0, 0.0, 0.0]}, "posture", {"links": "fixed", "start": STRAIGHT},
     "links", "links: free"),
])
def test_bad_direction_goals_name_the_field(goal, mode, extra, field, match):
    with pytest.raises(InputError) as e:
        _query(goal, mode, **extra)
    assert e.value.field == field, e.value
    assert match in e.value.problem


def test_direction_goals_are_saved_and_hashed(tmp_path):
    doc = {"format": "trunkplan-scene/1", "name": "d", "robot": "octarm-vi",
           "queries": [{"name": "q", "mode": "posture", "links": "free",
                        "goal": {"tip": [0.46, 0.02, 0.68], "direction": [1.0, 0.0, 0.0]}}]}
    a = scene_from_mapping(doc)
    doc["queries"][0]["goal"]["direction"] = [0.0, 1.0, 0.0]
    b = scene_from_mapping(doc)
    doc["queries"][0]["goal"]["angle_tolerance"] = 0.05  # the default, written out: same scene
    c = scene_from_mapping(doc)
    assert a.hash != b.hash and b.hash == c.hash
    saved = load_scene(save_scene(a, tmp_path / "d.yaml"))
    assert saved.query("q").goal == a.query("q").goal  # direction and angle tolerance written out


def test_scenes_check_compares_the_angle_error_with_the_goal(tmp_path):
    from trunkplan.planner.validate import check_scene_file, direction_problems

    q = load_scene(SHELF).query("shelf-posture-pointing-in")
    ok = {"status": "SUCCESS", "metrics": {"angle_error": 0.01}}
    assert direction_problems(q, ok) == []
    bad = direction_problems(q, {"status": "SUCCESS", "metrics": {"angle_error": 0.2}})
    assert len(bad) == 1 and "angle_error 0.2" in bad[0]
    assert direction_problems(q, {"status": "SUCCESS", "metrics": {"angle_error": None}})
    # the runner's result is compared: a planner that ignores the direction fails the check
    rep = check_scene_file(SHELF, lambda scene, query: {"status": "SUCCESS", "metrics": {
        "max_tip_error": 0.0, "min_clearance": 0.01, "angle_error": 0.5 if query.goal.__dict__.get("direction")
        else None}})
    failed = {r.name for r in rep.queries if r.problems}
    assert failed == {"shelf-posture-pointing-in", "reach-into-shelf-pointing-in"}
