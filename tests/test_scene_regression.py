"""Scene regression: every query of every shipped scene meets its ``expect``.

Beyond the expected status and metric bounds, each successful trajectory is checked
independently: limits, the checker's full ``check`` at every waypoint, the tip recomputed by
forward kinematics, and the 1 cm waypoint spacing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _planner_common import max_backbone_step, sections_of
from trunkplan.kinematics import forward
from trunkplan.planner.collision import TrunkChecker
from trunkplan.planner.plan import plan
from trunkplan.planner.pointcloud import point_capsule_clearance
from trunkplan.planner.scene import load_scene, rotation_from_quaternion

SCENES = Path(__file__).resolve().parents[1] / "scenes"
CASES = [(f, q.name) for f in sorted(SCENES.glob("*.yaml")) for q in load_scene(f).queries
         if q.mode != "live"]  # live queries: tests/test_live.py


def test_there_are_shipped_queries_of_every_mode():
    modes = {load_scene(f).query(name).mode for f, name in CASES}
    assert modes == {"posture", "self_motion", "goal", "follow"}


@pytest.mark.parametrize(("path", "name"), CASES, ids=[f"{p.stem}:{n}" for p, n in CASES])
def test_shipped_query_meets_its_expectation(path, name):
    scene = load_scene(path)
    q = scene.query(name)
    res = plan(scene, q)
    expect = q.expect
    want = expect.status if expect is not None else "SUCCESS"
    assert res.status == want, res.detail
    assert res.detail
    if want != "SUCCESS":
        assert res.trajectory == []
        return
    m = res.metrics
    if expect is not None and expect.max_tip_error is not None:
        assert m["max_tip_error"] <= expect.max_tip_error
    if expect is not None and expect.min_clearance is not None:
        assert m["min_clearance"] >= expect.min_clearance
    robot = scene.robot
    checker = TrunkChecker(robot, scene.obstacles)
    secs = sections_of(res)
    for sec in secs:
        r = checker.check(sec)
        assert r.valid, (r.nearest_obstacle, r.section)
    tips = np.array([forward(sec, robot.dead_lengths).tip for sec in secs])
    if q.mode == "self_motion":
        tip0 = forward(q.start, robot.dead_lengths).tip
        assert np.linalg.norm(tips - tip0, axis=1).max() <= 1e-3
    elif q.mode in ("goal", "posture"):
        assert np.linalg.norm(tips[-1] - np.asarray(q.goal.tip)) <= q.goal.tolerance
    if getattr(q.goal, "direction", None) is not None:
        # the final tip tangent, by forward kinematics of the waypoint (not the solver's numbers)
        tz = forward(secs[-1], robot.dead_lengths).frames[-1][:3, 2]
        angle = float(np.arccos(np.clip(tz @ np.asarray(q.goal.direction), -1.0, 1.0)))
        assert angle <= q.goal.angle_tolerance + 1e-9
        assert m["angle_error"] == pytest.approx(angle, abs=1e-6)
    if scene.clouds:
        _clear_of_the_points(scene, checker, secs, m["min_clearance"])
    # waypoint spacing is in metres: the dimensionless Fig. 7 scene is checked at its own scale
    assert max_backbone_step(robot, res) <= 0.0105


def test_there_are_shipped_direction_goals_and_point_cloud_scenes():
    qs = [load_scene(f).query(name) for f, name in CASES]
    assert {q.mode for q in qs if getattr(q.goal, "direction", None) is not None} == {"posture", "goal"}
    assert any(load_scene(f).clouds for f in sorted(SCENES.glob("*.yaml")))


def _clear_of_the_points(scene, checker, secs, reported: float, margin: float = 0.05):
    """Every waypoint's tube clears the raw points (dense point-to-capsule distances, the file read
    here with numpy), and the reported clearance is conservative (the octree never overstates it)."""
    pts = []
    for c in scene.clouds.values():
        assert c.file.endswith(".npy")
        p = np.load(SCENES / c.file).astype(np.float64)
        pts.append(p @ rotation_from_quaternion(c.orientation).T + c.position)
    pts = np.vstack(pts)
    S, K, P = (np.array([[getattr(x, a) for x in sec] for sec in secs]) for a in ("s", "kappa", "phi"))
    caps = checker.capsules(S, K, P)
    truth = np.inf
    for b in range(len(secs)):
        lo = np.minimum(caps.start[b], caps.end[b]).min(axis=0) - margin - caps.radius[b].max()
        hi = np.maximum(caps.start[b], caps.end[b]).max(axis=0) + margin + caps.radius[b].max()
        near = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
        if len(near):
            truth = min(truth, float(point_capsule_clearance(near, caps.start[b], caps.end[b], caps.radius[b]).min()))
    assert truth > 0.0  # every waypoint is collision-free against the points themselves
    assert reported <= truth + 1e-9
