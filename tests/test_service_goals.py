"""The HTTP forms of direction goals and point-cloud scenes (issue 14 §1, §3) through the service.

Plans are checked with forward kinematics of the returned waypoints and, for the cloud, with
dense point-to-capsule distances to the raw points (not the service's numbers).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from fastapi.testclient import TestClient
from tests._planner_common import cloud_clearances
from tests.test_service_basic import ROOT, assert_problem
from trunkplan.formats import load_robot
from trunkplan.kinematics import Section, forward
from trunkplan.planner.collision import TrunkChecker
from trunkplan.service.app import create_app
from trunkplan.service.settings import Settings

START = {"sections": [{"s": 0.38, "kappa": 0.0, "phi": 0.0}, {"s": 0.35, "kappa": 0.0, "phi": 0.0},
                      {"s": 0.33, "kappa": 0.0, "phi": 0.0}]}
TIP, DIRECTION = [0.46, 0.02, 0.68], [0.8, 0.0, 0.6]
CLOUD_SCENE = {"format": "trunkplan-scene/1", "name": "scan-inline", "robot": "octarm-vi",
               "obstacles": [{"name": "scan", "shape": "pointcloud", "file": "clouds/shelf-scan.npy",
                              "resolution": 0.01}]}


@pytest.fixture(scope="module")
def scenes_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("svc") / "scenes"
    shutil.copytree(ROOT / "scenes" / "robots", d / "robots")
    shutil.copytree(ROOT / "scenes" / "clouds", d / "clouds")
    shutil.copytree(ROOT / "scenes" / "meshes", d / "meshes")
    shutil.copy(ROOT / "scenes" / "cluttered-shelf.yaml", d)
    return d


@pytest.fixture(scope="module")
def client(scenes_dir):
    with TestClient(create_app(Settings(scenes_dir=scenes_dir, pool_size=1))) as c:
        yield c


def _final_tip_and_tangent(robot, plan):
    secs = [tuple(Section(**s) for s in w["sections"]) for w in plan["trajectory"]]
    fw = forward(secs[-1], robot.dead_lengths)
    return secs, fw.tip, fw.frames[-1][:3, 2]


def test_a_direction_goal_plan_through_a_scanned_shelf(client, scenes_dir):
    body = {"scene": CLOUD_SCENE, "mode": "goal", "links": "free", "start": START, "seed": 2, "time_limit": 20.0,
            "goal": {"tip": TIP, "tolerance": 0.002, "direction": DIRECTION, "angle_tolerance": 0.05}}
    r = client.post("/v1/plans", json=body)
    assert r.status_code == 200, r.text
    plan = r.json()
    assert plan["status"] == "SUCCESS"
    robot = load_robot(scenes_dir / "robots" / "octarm-vi.yaml")
    secs, tip, tz = _final_tip_and_tangent(robot, plan)
    assert np.linalg.norm(tip - TIP) <= 0.002
    angle = float(np.arccos(np.clip(tz @ np.asarray(DIRECTION), -1, 1)))
    assert angle <= 0.05 and plan["metrics"]["angle_error"] == pytest.approx(angle, abs=1e-6)
    pts = np.load(scenes_dir / "clouds" / "shelf-scan.npy").astype(np.float64)
    S, K, P = (np.array([[getattr(x, a) for x in sec] for sec in secs]) for a in ("s", "kappa", "phi"))
    caps = TrunkChecker(robot, ()).capsules(S, K, P)
    truth = cloud_clearances(pts, caps).min()  # exact (the dense oracle's answer, through a k-d tree)
    assert truth > 0.0 and plan["metrics"]["min_clearance"] <= truth + 1e-9


def test_a_stored_cloud_scene_and_its_direction_query(client, scenes_dir):
    doc = {**CLOUD_SCENE, "name": "scan-stored", "queries": [
        {"name": "in", "mode": "posture", "links": "free", "seed": 1,
         "goal": {"tip": TIP, "direction": [1.0, 0.0, 0.0], "tolerance": 0.002}}]}
    r = client.put("/v1/scenes/scan-stored", json=doc)
    assert r.status_code == 201, r.text
    plan = client.post("/v1/plans", json={"scene": "scan-stored", "query": "in"}).json()
    assert plan["status"] == "SUCCESS", plan
    robot = load_robot(scenes_dir / "robots" / "octarm-vi.yaml")
    _, tip, tz = _final_tip_and_tangent(robot, plan)
    assert np.linalg.norm(tip - TIP) <= 0.002 and float(np.arccos(min(1.0, tz[0]))) <= 0.05


@pytest.mark.parametrize(("ob", "field", "match"), [
    ({"file": "../../etc/passwd.npy"}, "scene.obstacles[0].file", "leaves the scene's folder"),
    ({"resolution": 0.0005}, "scene.obstacles[0].resolution", "voxel size"),
    ({"file": "clouds/missing.npy"}, "scene.obstacles[0].file", "not found"),
])
def test_bad_cloud_obstacles_are_problems_naming_the_field(client, ob, field, match):
    scene = {**CLOUD_SCENE, "obstacles": [{**CLOUD_SCENE["obstacles"][0], **ob}]}
    body = {"scene": scene, "mode": "posture", "goal": {"tip": TIP}}
    p = assert_problem(client.post("/v1/plans", json=body), 422, "INVALID_SCENE", field)
    assert match in p["detail"] and "/tmp" not in p["detail"]


def test_direction_goal_errors_through_the_service(client):
    base = {"scene": "cluttered-shelf", "mode": "posture", "links": "free"}
    p = assert_problem(client.post("/v1/plans", json={**base, "goal": {
        "tip": TIP, "orientation": [0.0, 0.7071068, 0.0, 0.7071068]}}), 422, "INVALID_REQUEST", "goal")
    assert "roll" in p["detail"] and "direction" in p["detail"]
    p = assert_problem(client.post("/v1/plans", json={**base, "goal": {"tip": TIP, "direction": [3.0, 0.0, 0.0]}}),
                       422, "INVALID_REQUEST", "goal")
    assert "unit vector" in p["detail"]
    # nearly the fully stretched trunk cannot point sideways: NO_IK_SOLUTION with the closest angle
    p = assert_problem(client.post("/v1/plans", json={**base, "goal": {
        "tip": [0.0, 0.0, 1.27], "direction": [1.0, 0.0, 0.0]}}), 422, "NO_IK_SOLUTION")
    assert "closest angle" in p["detail"]
