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
from trunkplan.planner.scene import load_scene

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
    # waypoint spacing is in metres: the dimensionless Fig. 7 scene is checked at its own scale
    assert max_backbone_step(robot, res) <= 0.0105
