"""Plan and posture inputs of view/render: the ARCHITECTURE.md §5 format, and errors that name file and field."""

import json

import numpy as np
import pytest
from tests.view_helpers import BENT, scene, self_motion_plan, write_plan
from trunkplan.formats import load_robot, robot_hash, robot_to_mapping
from trunkplan.kinematics import forward
from trunkplan.viewer.inputs import InputError, load_plan, parse_posture, pick_query

THINNER = robot_to_mapping(load_robot("octarm-vi"))
THINNER["sections"][2]["radius"] = 0.03


@pytest.fixture(scope="module")
def octarm():
    return load_robot("octarm-vi")


def test_plan_round_trip(tmp_path, octarm):
    path = write_plan(tmp_path, octarm)
    plan = load_plan(path, octarm)
    data = json.loads(path.read_text())
    assert len(plan) == 11 and plan.status == "SUCCESS" and plan.mode == "self_motion"
    assert plan.duration == pytest.approx(1.0)
    for k, wp in enumerate(data["trajectory"]):
        np.testing.assert_allclose(plan.sections[k], [[s["s"], s["kappa"], s["phi"]] for s in wp["sections"]])
        # tips are recomputed by forward kinematics, and agree with the file's
        np.testing.assert_allclose(plan.tips[k], wp["tip"], atol=1e-12)
    assert plan.index_at(0.0) == 0 and plan.index_at(0.55) == 5 and plan.index_at(99.0) == 10


def _write(tmp_path, data) -> str:
    p = tmp_path / "bad.json"
    p.write_text(data if isinstance(data, str) else json.dumps(data))
    return str(p)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.update(robot=THINNER, robot_hash=robot_hash(THINNER)),  # same name, thinner tube
         r"robot_hash: the plan is for 'octarm-vi' \(robot hash [0-9a-f]{12}\), the scene's robot is 'octarm-vi' "
         r"\(robot hash [0-9a-f]{12}\)"),
        (lambda d: d.update(robot_hash="0" * 64), r"robot_hash: 000000000000… is not the hash of the plan's robot"),
        (lambda d: d["robot"]["sections"][0].update(dead_lenght=0.1), r"robot\.sections\[0\]\.dead_lenght: unknown"),
        (lambda d: d.update(trajectory=[]), "trajectory: a SUCCESS plan needs at least one waypoint"),
        (lambda d: d["trajectory"][3].update(t="soon"), r"trajectory\[3\]\.t: Input should be a valid number"),
        (lambda d: d["trajectory"][2]["sections"].pop(), r"trajectory\[2\]\.sections: expected 3 sections"),
        (lambda d: d["trajectory"][1]["sections"][0].pop("kappa"),
         r"trajectory\[1\]\.sections\[0\]\.kappa: required field is missing"),
        (lambda d: d["trajectory"][4].update(t=0.0), r"trajectory\[4\]\.t: times must not decrease"),
        (lambda d: d["trajectory"][0]["sections"][1].update(s=-1.0),
         r"trajectory\[0\]\.sections\[1\]\.s: Input should be greater than or equal to 0"),
        (lambda d: d.update(extra=1), r"bad\.json: extra: unknown field"),
    ],
)
def test_bad_plans_name_file_and_field(tmp_path, octarm, mutate, message):
    data = self_motion_plan(octarm)
    mutate(data)
    path = _write(tmp_path, data)
    with pytest.raises(InputError, match=message) as info:
        load_plan(path, octarm)
    assert str(info.value).startswith(path)


def test_unreadable_plans(tmp_path, octarm):
    with pytest.raises(InputError, match="plan file not found"):
        load_plan(tmp_path / "missing.json", octarm)
    with pytest.raises(InputError, match="not JSON"):
        load_plan(_write(tmp_path, "{nope"), octarm)


def test_posture_from_text_and_file(tmp_path, octarm):
    text = json.dumps([{"s": s, "kappa": k, "phi": p} for s, k, p in BENT])
    np.testing.assert_allclose(parse_posture(text, octarm), BENT)
    f = tmp_path / "posture.json"
    f.write_text(json.dumps({"sections": BENT.tolist()}))
    np.testing.assert_allclose(parse_posture(str(f), octarm), BENT)
    with pytest.raises(InputError, match=r"--posture: expected 3 sections"):
        parse_posture("[[0.4, 0, 0]]", octarm)
    with pytest.raises(InputError, match="nothing.json: posture file not found"):
        parse_posture(str(tmp_path / "nothing.json"), octarm)
    with pytest.raises(InputError, match=r"--posture: \[0\]\.kappa: Input should be a valid number"):
        parse_posture('[{"s": 0.4, "kappa": "x"}, {"s": 0.3, "kappa": 0}, {"s": 0.3, "kappa": 0}]', octarm)


def test_pick_query(tmp_path):
    sc = scene(tmp_path)
    assert pick_query(sc, None).name == "hold-tip"
    assert pick_query(sc, "reach").name == "reach"
    with pytest.raises(InputError, match=r"--query: .*no query 'nope' \(queries: hold-tip, reach\)"):
        pick_query(sc, "nope")
    start = np.array([tuple(s) for s in sc.query("hold-tip").start])
    np.testing.assert_allclose(start, BENT)
    assert forward([tuple(r) for r in start], sc.robot.dead_lengths).tip[2] > 0.9
