"""The file-format layer (trunkplan.formats): one schema and one error for every reader, robot
identity (robot_hash), self-contained plan documents, and refusal of a plan for another robot
by ``trunkplan execute``, the service and the simulator."""

from __future__ import annotations

import copy
import hashlib
import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from fastapi.testclient import TestClient
from trunkplan import locations
from trunkplan.cli import main as cli
from trunkplan.formats import (
    InputError,
    PlanResult,
    PlanStatus,
    SceneRef,
    load_plan,
    load_robot,
    plan_from_dict,
    robot_from_mapping,
    robot_hash,
    robot_to_mapping,
    waypoints_from_list,
)
from trunkplan.hardware.demo import example_robot, plan_document, self_motion
from trunkplan.hardware.protocol import Fault, FaultCode, FrameDecoder, Hello, encode
from trunkplan.hardware.sim import SimulatorThread
from trunkplan.hardware.trajectory import trajectory_from_plan
from trunkplan.planner.scene import load_scene, scene_from_mapping
from trunkplan.service.app import create_app
from trunkplan.service.settings import Settings
from trunkplan.viewer.inputs import load_inputs
from trunkplan.viewer.inputs import load_plan as view_plan

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "scenes"
TOKEN = "formats-token-0123456"
OCTARM = load_robot(SHIPPED / "robots" / "octarm-vi.yaml")
TYPO = "unknown field (check the spelling; see the README's \"Files\" section for the format)"


# ------------------------------------------------------------------------------------ documents
def robot_doc(**changes) -> dict:
    doc = robot_to_mapping(OCTARM)
    for path, value in changes.items():
        *parents, last = path.split("__")
        node = doc
        for p in parents:
            node = node[int(p)] if p.isdigit() else node[p]
        node[last] = value
    return doc


def bad_typo() -> dict:
    doc = robot_doc()
    doc["sections"][0]["dead_lenght"] = doc["sections"][0].pop("dead_length")
    return doc


BAD_ROBOTS = {
    # (robot mapping, field inside the robot, problem)
    "typo": (bad_typo, "sections[0].dead_lenght", TYPO),
    "negative-radius": (lambda: robot_doc(sections__1__radius=-0.045), "sections[1].radius",
                        "Input should be greater than 0, got -0.045"),
    "ring-outside-tube": (lambda: robot_doc(actuators__ring_radius=0.05), "actuators.ring_radius",
                          "each actuator ring must lie inside its section's tube radius"),
}


def scene_doc(robot) -> dict:
    data = yaml.safe_load((SHIPPED / "fig1-hold-tip.yaml").read_text())
    data["robot"] = robot
    data["queries"] = data["queries"][:1]
    return data


def good_plan_doc() -> dict:
    robot = example_robot()
    return plan_document(robot, self_motion(robot, swing=0.3, duration=0.5, back=False))


def plan_with_robot(robot_mapping: dict) -> dict:
    """A plan document whose robot is ``robot_mapping`` (its hash as written by a careless tool)."""
    doc = good_plan_doc()
    doc["robot"] = robot_mapping
    return doc


def decreasing_time() -> dict:
    doc = good_plan_doc()
    doc["trajectory"][5]["t"] = doc["trajectory"][4]["t"] - 0.01
    return doc


BAD_PLANS = {
    # (plan document, field inside the plan, problem)
    "robot-typo": (lambda: plan_with_robot({**bad_typo(), "name": "demo-trunk"}), "robot.sections[0].dead_lenght",
                   TYPO),
    "decreasing-t": (decreasing_time, "trajectory[5].t", None),
    "extra-key": (lambda: {**good_plan_doc(), "robot_name": "x"}, "robot_name", TYPO),
    # an id is a path segment of /v1/plans/{id}: one that no URL can name is refused, not stored
    "id-not-a-url-segment": (lambda: {**good_plan_doc(), "id": "../../etc"}, "id",
                             "expected letters, digits, '_', '-', '.' or ':' and no '.' first (the id names the "
                             "plan in the API's URLs), got '../../etc'"),
}


# ------------------------------------------------------------------------------------ readers
@pytest.fixture(scope="module")
def service(tmp_path_factory):
    scenes = tmp_path_factory.mktemp("svc") / "scenes"
    shutil.copytree(SHIPPED, scenes)
    with TestClient(create_app(Settings(scenes_dir=scenes, pool_size=1, api_token=TOKEN))) as client:
        yield client


def from_error(call) -> tuple[str, str]:
    with pytest.raises(InputError) as info:
        call()
    return info.value.field, info.value.problem


def from_problem(response, prefix: str) -> tuple[str, str]:
    assert response.status_code == 422, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    body = response.json()
    assert body["field"].startswith(prefix), body
    return body["field"].removeprefix(prefix), body["problem"]


def from_cli(capsys, argv: list[str], source: str) -> tuple[str, str]:
    assert cli(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    head = f"trunkplan {argv[0]}: {source}: "
    assert err.startswith(head), err
    field, _, problem = err[len(head):].rstrip("\n").partition(": ")
    return field, problem


def write(folder: Path, name: str, data) -> Path:
    path = folder / name
    path.write_text(json.dumps(data) if name.endswith(".json") else yaml.safe_dump(data))
    return path


def robot_readers(tmp_path, capsys, service, robot: dict) -> dict[str, tuple[str, str]]:
    """Every reader of a robot definition, each giving (field inside the robot, problem)."""
    robot_file = write(tmp_path, "octarm-vi.yaml", robot)
    scene_file = write(tmp_path, "scene.yaml", scene_doc(robot))
    plan = plan_with_robot(robot)
    plan_file = write(tmp_path, "plan.json", plan)

    def strip(prefix, pair):
        field, problem = pair
        assert field.startswith(prefix), (field, prefix)
        return field.removeprefix(prefix), problem

    return {
        "planner: robot file": from_error(lambda: load_robot(robot_file)),
        "planner: scene file": strip("robot.", from_error(lambda: load_scene(scene_file))),
        "planner: inline scene": strip("robot.", from_error(lambda: scene_from_mapping(scene_doc(robot), SHIPPED))),
        "hardware: plan": strip("robot.", from_error(lambda: trajectory_from_plan(plan))),
        "viewer: scene": strip("robot.", from_error(lambda: load_inputs(scene_file, None, None, None))),
        "viewer: plan": strip("robot.", from_error(lambda: view_plan(plan_file, OCTARM))),
        "service: PUT scene": from_problem(service.put("/v1/scenes/fig1-hold-tip", json=scene_doc(robot),
                                                       headers={"Authorization": f"Bearer {TOKEN}"}),
                                           "robot."),
        "service: POST plan": from_problem(service.post("/v1/plans", json={"scene": scene_doc(robot)}),
                                           "scene.robot."),
        "service: POST execution": from_problem(
            service.post("/v1/executions", json={"plan": plan}, headers={"Authorization": f"Bearer {TOKEN}"}),
            "plan.robot."),
        "cli: plan": strip("robot.", from_cli(capsys, ["plan", str(scene_file)], str(scene_file))),
        "cli: execute": strip("robot.", from_cli(capsys, ["execute", str(plan_file)], str(plan_file))),
        "cli: controller-sim": from_cli(capsys, ["controller-sim", "--robot", str(robot_file), "--port", "0"],
                                        str(robot_file)),
        "cli: check": strip("robot.", from_cli(capsys, ["check", str(scene_file), "--sections", "[]"],
                                               str(scene_file))),
    }


@pytest.mark.parametrize("case", sorted(BAD_ROBOTS))
def test_a_bad_robot_gets_the_same_error_from_every_reader(case, tmp_path, capsys, service):
    make, field, problem = BAD_ROBOTS[case]
    seen = robot_readers(tmp_path, capsys, service, make())
    assert len(seen) == 13
    for reader, got in seen.items():
        assert got == (field, problem), reader


@pytest.mark.parametrize("case", sorted(BAD_PLANS))
def test_a_bad_plan_gets_the_same_error_from_every_reader(case, tmp_path, capsys, service):
    make, field, problem = BAD_PLANS[case]
    doc = make()
    path = write(tmp_path, "plan.json", doc)
    robot = example_robot()
    seen = {
        "formats": from_error(lambda: load_plan(path)),
        "hardware: plan": from_error(lambda: trajectory_from_plan(doc)),
        "viewer: plan": from_error(lambda: view_plan(path, robot)),
        "service: POST execution": from_problem(
            service.post("/v1/executions", json={"plan": doc}, headers={"Authorization": f"Bearer {TOKEN}"}),
            "plan."),
        "cli: execute": from_cli(capsys, ["execute", str(path)], str(path)),
        "cli: check": from_cli(capsys, ["check", str(SHIPPED / "fig1-hold-tip.yaml"), "--sections-file", str(path)],
                               str(path)),
    }
    fields = {reader: got[0] for reader, got in seen.items()}
    assert set(fields.values()) == {field}, fields
    problems = {got[1] for got in seen.values()}
    assert len(problems) == 1, seen
    if problem is not None:
        assert problems == {problem}


def test_ring_radius_as_one_number_means_the_same_robot_everywhere(tmp_path):
    listed = robot_doc(actuators__ring_radius=[0.02, 0.02, 0.02])
    scalar = robot_doc(actuators__ring_radius=0.02)
    a, b = robot_from_mapping(listed), load_robot(write(tmp_path, "octarm-vi.yaml", scalar))
    assert a.actuators.ring_radius == b.actuators.ring_radius == (0.02, 0.02, 0.02)
    assert robot_hash(a) == robot_hash(b) == robot_hash(scalar)
    inline = scene_from_mapping(scene_doc(scalar), SHIPPED)
    assert robot_hash(inline.robot) == robot_hash(a)
    plan = PlanResult("SUCCESS", "", "posture", "none", b, trajectory=waypoints_from_list(
        [{"t": 0.0, "sections": [{"s": 0.38, "kappa": 0.0}, {"s": 0.35, "kappa": 0.0}, {"s": 0.33, "kappa": 0.0}]}]))
    assert trajectory_from_plan(plan.to_dict()).robot_hash == robot_hash(a)


# ------------------------------------------------------------------------------------ robot identity
def test_robot_hash_is_sha256_of_the_canonical_definition():
    definition = robot_to_mapping(OCTARM)
    text = json.dumps(definition, sort_keys=True, separators=(",", ":"))
    assert " " not in text.replace("OctArm-VI-like three", "").split('"sections"')[1]  # no whitespace separators
    assert robot_hash(OCTARM) == hashlib.sha256(text.encode()).hexdigest()
    assert robot_hash(definition) == robot_hash(OCTARM)
    # the shipped file and its normalized definition are the same robot
    raw = yaml.safe_load((SHIPPED / "robots" / "octarm-vi.yaml").read_text())
    assert robot_hash(raw) == robot_hash(OCTARM)


def _reorder(x):
    if isinstance(x, dict):
        return {k: _reorder(x[k]) for k in reversed(list(x))}
    if isinstance(x, list):
        return [_reorder(v) for v in x]
    return x


def test_robot_hash_is_stable_under_key_order_and_number_spelling():
    raw = yaml.safe_load((SHIPPED / "robots" / "octarm-vi.yaml").read_text())
    assert list(_reorder(raw)) != list(raw)
    assert robot_hash(_reorder(raw)) == robot_hash(raw)
    ints = copy.deepcopy(raw)
    ints["actuators"]["pressure_kpa"] = [0, 800]  # ints for floats
    floats = copy.deepcopy(raw)
    floats["actuators"]["pressure_kpa"] = [0.0, 800.0]
    assert robot_hash(ints) == robot_hash(floats)


def _numbers(x, path=()):
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _numbers(v, (*path, k))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from _numbers(v, (*path, i))
    elif isinstance(x, float):
        yield path, x


def test_robot_hash_changes_when_any_number_changes():
    definition = robot_to_mapping(OCTARM)
    base = robot_hash(definition)
    leaves = list(_numbers(definition))
    assert len(leaves) > 30
    seen = {base}
    for path, value in leaves:
        changed = copy.deepcopy(definition)
        node = changed
        for p in path[:-1]:
            node = node[p]
        node[path[-1]] = value * (1 + 1e-9) if value else 1e-9
        digest = robot_hash(changed)  # validated first: every change keeps a valid robot
        assert digest not in seen, path
        seen.add(digest)
    renamed = {**definition, "name": "octarm-vi-b"}
    assert robot_hash(renamed) not in seen


# ------------------------------------------------------------------------------------ plan documents
def test_plan_document_round_trip():
    robot = example_robot()
    waypoints = waypoints_from_list(self_motion(robot, swing=0.2, duration=0.5, back=False), n=robot.n)
    plan = PlanResult(PlanStatus.SUCCESS, "made here", "self_motion", "RRTConnect", robot, [0.4, 0.35, 0.3],
                      waypoints, {"duration": waypoints[-1].t, "min_clearance": float("inf")},
                      scene=SceneRef("fig1-hold-tip", 1, "ab" * 32))
    doc = plan.to_dict()
    assert doc["robot"] == robot_to_mapping(robot) and doc["robot_hash"] == robot_hash(robot)
    assert doc["scene"] == {"name": "fig1-hold-tip", "revision": 1, "hash": "ab" * 32}
    assert doc["metrics"]["min_clearance"] is None  # JSON has no infinity
    back = plan_from_dict(json.loads(json.dumps(doc)))
    assert back.to_dict() == doc
    assert back.robot.sections == robot.sections and back.robot.actuators == robot.actuators
    assert back.scene == plan.scene and back.status is PlanStatus.SUCCESS
    assert PlanResult.from_dict(doc).to_json() == plan.to_json().replace("Infinity", "null")


def test_plan_document_of_the_planner_round_trips(tmp_path):
    scene = load_scene(SHIPPED / "fig1-hold-tip.yaml")
    doc = _plan_via_cli(tmp_path, SHIPPED / "fig1-hold-tip.yaml", codes=(0, 1))  # a failed plan round-trips too
    assert doc["scene"] == {"name": "fig1-hold-tip", "revision": 1, "hash": scene.hash}
    assert doc["robot_hash"] == robot_hash(scene.robot)
    assert plan_from_dict(doc).to_dict() == doc


def test_altered_robot_in_a_plan_is_caught_by_its_hash():
    doc = good_plan_doc()
    doc["robot"]["sections"][0]["radius"] = 0.05  # thinner tube, same name, stale hash
    field, problem = from_error(lambda: plan_from_dict(doc))
    assert field == "robot_hash" and "is not the hash of the plan's robot 'demo-trunk'" in problem


def test_scene_hash_follows_content_not_spelling(tmp_path):
    data = yaml.safe_load((SHIPPED / "fig1-hold-tip.yaml").read_text())
    a = scene_from_mapping(data, SHIPPED)
    b = scene_from_mapping(_reorder(data), SHIPPED)
    assert a.hash == b.hash and len(a.hash) == 64
    moved = copy.deepcopy(data)
    moved["obstacles"][0]["position"][0] += 1e-6
    assert scene_from_mapping(moved, SHIPPED).hash != a.hash
    # a mesh scene's hash covers the mesh bytes
    folder = tmp_path / "meshes-scene"
    shutil.copytree(SHIPPED / "meshes", folder / "meshes")
    shutil.copy(SHIPPED / "mesh-obstacles.yaml", folder / "mesh-obstacles.yaml")
    before = load_scene(folder / "mesh-obstacles.yaml", robots_dir=SHIPPED / "robots")
    rock = folder / "meshes" / "rock.obj"
    rock.write_text(rock.read_text() + "\n# a comment changes the bytes, not the shape\n")
    after = load_scene(folder / "mesh-obstacles.yaml", robots_dir=SHIPPED / "robots")
    assert after.hash != before.hash and len(after.obstacles) == len(before.obstacles)


# ------------------------------------------------------------------------------------ robot mismatch
def thinner_octarm() -> dict:
    """The issue's case: a robot named octarm-vi with a thinner tip tube."""
    return robot_doc(sections__2__radius=0.03)


def plan_for(robot_mapping: dict) -> dict:
    robot = robot_from_mapping(robot_mapping)
    start = [[0.375, 0.0, 0.0], [0.35, 0.0, 0.0], [0.33, 0.0, 0.0]]
    wps = [{"t": t, "sections": [{"s": s, "kappa": k, "phi": p} for s, k, p in start]} for t in (0.0, 0.1)]
    return PlanResult("SUCCESS", "", "posture", "none", robot, trajectory=waypoints_from_list(wps)).to_dict()


def test_execute_refuses_a_plan_for_another_robot(tmp_path, capsys):
    plan = write(tmp_path, "plan.json", plan_for(thinner_octarm()))
    thinner = robot_hash(thinner_octarm())[:12]
    with SimulatorThread(OCTARM) as sim:  # a controller of the shipped octarm-vi
        assert cli(["execute", str(plan), "--controller", sim.url, "--json"]) == 1
        record = json.loads(capsys.readouterr().out)
        assert sim.core.stats.setpoints_received == 0
    assert record["code"] == "HANDSHAKE_FAILED"
    assert f"'octarm-vi' (robot hash {robot_hash(OCTARM)[:12]}" in record["detail"]
    assert f"'octarm-vi' (robot hash {thinner}" in record["detail"]
    # the adapter's own check: told the controller's robot (--robot), it refuses the plan before streaming
    robot_file = SHIPPED / "robots" / "octarm-vi.yaml"
    with SimulatorThread(OCTARM) as sim:
        assert cli(["execute", str(plan), "--robot", str(robot_file), "--controller", sim.url, "--json"]) == 2
        record = json.loads(capsys.readouterr().out)
        assert sim.core.stats.setpoints_received == 0
    assert record["code"] == "ROBOT_MISMATCH"
    assert f"plan is for robot 'octarm-vi' (robot hash {thinner})" in record["detail"]
    assert f"drives 'octarm-vi' (robot hash {robot_hash(OCTARM)[:12]})" in record["detail"]


def test_service_refuses_a_plan_for_another_robot(service):
    auth = {"Authorization": f"Bearer {TOKEN}"}
    r = service.post("/v1/executions", json={"plan": plan_for(thinner_octarm())}, headers=auth)
    assert r.status_code == 409 and r.json()["code"] == "ROBOT_MISMATCH", r.text
    body = r.json()
    assert body["field"] == "plan" and body["controller_robot_hash"] == robot_hash(OCTARM)
    assert body["plan_robot_hash"] == robot_hash(thinner_octarm())
    assert f"'octarm-vi' (robot hash {robot_hash(thinner_octarm())[:12]})" in body["detail"]
    assert f"'octarm-vi' (robot hash {robot_hash(OCTARM)[:12]})" in body["detail"]
    assert service.get("/v1/controller").json()["robot_hash"] == robot_hash(OCTARM)
    # the controller's own robot is accepted
    ok = service.post("/v1/executions", json={"plan": plan_for(robot_to_mapping(OCTARM))}, headers=auth)
    assert ok.status_code == 202, ok.text


def test_simulator_refuses_a_handshake_with_another_robot_hash():
    other = robot_hash(thinner_octarm())
    with SimulatorThread(OCTARM) as sim:
        sock = socket.create_connection(("127.0.0.1", sim.server.port), timeout=2.0)
        sock.sendall(encode(Hello("octarm-vi", 3, 3, robot_hash=other), 1, time.monotonic_ns()))
        decoder, frames = FrameDecoder(), []
        while True:
            data = sock.recv(65536)
            if not data:
                break  # the simulator closed the link
            frames += decoder.feed(data)
        sock.close()
    faults = [f.msg for f in frames if isinstance(f.msg, Fault)]
    assert [f.code for f in faults] == [FaultCode.HANDSHAKE]
    assert not any(isinstance(f.msg, Hello) for f in frames)
    text = faults[0].message
    assert f"'octarm-vi' (robot hash {robot_hash(OCTARM)[:12]}" in text and f"(robot hash {other[:12]}" in text


# ------------------------------------------------------------------------------------ self-contained plans
def _plan_via_cli(cwd: Path, scene: Path, codes=(0,)) -> dict:
    out = subprocess.run([sys.executable, "-m", "trunkplan.cli", "plan", str(scene), "--json"], cwd=cwd,
                         capture_output=True, text=True, timeout=240)
    assert out.returncode in codes, out.stderr
    return json.loads(out.stdout)


def test_execute_a_plan_of_an_inline_robot_scene_from_an_empty_folder(tmp_path):
    inline = {**robot_to_mapping(OCTARM), "name": "inline-trunk"}
    work = tmp_path / "work"
    work.mkdir()
    scene = write(work, "scene.yaml", scene_doc(inline))
    doc = _plan_via_cli(work, scene)
    assert doc["status"] == "SUCCESS" and doc["robot"]["name"] == "inline-trunk"
    empty = tmp_path / "empty"
    (empty / "no-robots").mkdir(parents=True)
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps(doc))
    env = {**os.environ, locations.ROBOTS_ENV: str(empty / "no-robots"), locations.SCENES_ENV: str(empty)}
    run = subprocess.run([sys.executable, "-m", "trunkplan.cli", "execute", str(plan), "--json", "--no-realtime"],
                         cwd=empty / "no-robots", capture_output=True, text=True, timeout=240, env=env)
    assert run.returncode == 0, run.stderr
    record = json.loads(run.stdout)
    assert (record["status"], record["code"]) == ("SUCCEEDED", "OK")
    assert not any((empty / "no-robots").iterdir())


# ------------------------------------------------------------------------------------ typed errors
def test_a_plain_value_error_in_the_service_is_a_logged_500_and_input_errors_are_422(caplog):
    app = create_app(Settings(scenes_dir=SHIPPED, pool_size=1))

    def bug():
        raise ValueError("sections: a bug, not bad input")

    def bad_input():
        raise InputError("scene", "obstacles[0].radius", "Input should be greater than 0, got -1")

    app.add_api_route("/v1/test-bug", bug)
    app.add_api_route("/v1/test-input", bad_input)
    client = TestClient(app, raise_server_exceptions=False)  # no lifespan: no pool, no controller needed
    with caplog.at_level("ERROR", logger="trunkplan.service"):
        r = client.get("/v1/test-bug")
    assert r.status_code == 500 and r.json()["code"] == "INTERNAL_ERROR"
    assert "a bug" not in r.text and "Traceback" not in r.text
    assert any("unhandled error on GET /v1/test-bug" in rec.getMessage() for rec in caplog.records)
    body = client.get("/v1/test-input").json()
    assert (body["status"], body["code"], body["field"]) == (422, "INVALID_REQUEST", "obstacles[0].radius")
    assert (body["source"], body["problem"]) == ("scene", "Input should be greater than 0, got -1")


def test_plan_status_is_one_enumeration():
    assert [str(s) for s in PlanStatus][:1] == ["SUCCESS"] and len(PlanStatus) == 8
    robot = example_robot()
    with pytest.raises(ValueError, match="NO_IK_SOLUTON"):
        PlanResult("NO_IK_SOLUTON", "", "posture", "none", robot)
    assert PlanResult("NO_IK_SOLUTION", "", "posture", "none", robot).status is PlanStatus.NO_IK_SOLUTION


def _alias_bomb(levels: int) -> str:
    """A scene-sized YAML text whose aliases expand to 10^(levels + 1) values."""
    names = [chr(ord("a") + i) for i in range(levels + 1)]
    lines = [f"{names[0]}: &{names[0]} [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"{n}: &{n} [{', '.join(['*' + p] * 10)}]" for p, n in zip(names[:-1], names[1:], strict=True)]
    return "\n".join(lines) + "\n"


def test_a_yaml_alias_bomb_is_refused_without_expanding_it(tmp_path):
    """Nine lines whose anchors expand to 10^7 values (10^9 with two more) are refused, sized
    once per shared value; anchors of ordinary size still read, and depth counts through aliases."""
    from trunkplan.formats.common import MAX_VALUES, parse_yaml

    with pytest.raises(InputError, match=f"holds more than {MAX_VALUES} values"):
        parse_yaml(_alias_bomb(6), "bomb.yaml")
    (tmp_path / "bomb.yaml").write_text(_alias_bomb(8))
    with pytest.raises(InputError, match="YAML aliases count each time"):
        load_scene(tmp_path / "bomb.yaml")
    assert parse_yaml(_alias_bomb(4), "fine.yaml")["e"][9][9][9][9] == ["x"] * 10  # 10^5 values: read
    deep = "[" * 40 + "]" * 40
    with pytest.raises(InputError, match="nested too deeply"):  # 40 levels inside 30: 70 > 64
        parse_yaml(f"a: &a {deep}\nb: &b {'[' * 30}*a{']' * 30}\n", "deep.yaml")
    with pytest.raises(InputError, match="nested too deeply"):
        parse_yaml("a: &a [*a]\n", "loop.yaml")  # an anchor inside itself
    # a chain of anchors, each 29 levels around the one before, the first met shallowly: 1 600 deep
    chain = ["a0: &a0 [x]"] + [f"a{k}: &a{k} {'[' * 29}*a{k - 1}{']' * 29}" for k in range(1, 56)]
    with pytest.raises(InputError, match="nested too deeply"):
        parse_yaml("\n".join(chain) + "\n", "chain.yaml")


def test_a_file_that_is_not_regular_is_read_up_to_the_limit_only():
    """/dev/zero (or a pipe) has no size to check first: reading stops past the limit (it was read
    whole, until the OOM killer came)."""
    from trunkplan.formats.common import MAX_DOCUMENT_BYTES, read_text

    with pytest.raises(InputError, match=f"over the limit of {MAX_DOCUMENT_BYTES // 2**20} MiB"):
        read_text(Path("/dev/zero"))
    assert cli(["check", "/dev/zero", "--sections", "[[0.38, 0, 0], [0.35, 0, 0], [0.33, 0, 0]]"]) == 2


def test_an_integer_past_pythons_digit_limit_is_bad_input(tmp_path, capsys):
    """5001 digits: Python's int() refuses it (a ValueError, a traceback before); it is one line
    naming the file or option, exit 2."""
    big = "1" + "0" * 5000
    scene = tmp_path / "big.yaml"
    scene.write_text("format: trunkplan-scene/1\nname: big\nrobot: octarm-vi\nobstacles:\n"
                     f"  - {{name: b, shape: sphere, radius: {big}, position: [1, 1, 1]}}\nqueries: []\n")
    with pytest.raises(InputError, match=r"^.*big.yaml: not YAML: an integer has more than 4300 digits$"):
        load_scene(scene)
    assert cli(["check", "fig1-hold-tip", "--sections", f"[[{big}, 0, 0], [0.35, 0, 0], [0.33, 0, 0]]"]) == 2
    assert capsys.readouterr().err == "trunkplan check: --sections: not JSON: an integer has more than 4300 digits\n"


def test_a_list_of_postures_is_bounded():
    from trunkplan.formats import postures_from_json
    from trunkplan.formats.posture import MAX_POSTURES

    one = [[0.38, 0.0, 0.0], [0.35, 0.0, 0.0], [0.33, 0.0, 0.0]]
    assert len(postures_from_json([one] * MAX_POSTURES, "p.json", 3)) == MAX_POSTURES
    with pytest.raises(InputError, match=f"^p.json: {MAX_POSTURES + 1} postures, over the limit of {MAX_POSTURES}"):
        postures_from_json([one] * (MAX_POSTURES + 1), "p.json", 3)
    with pytest.raises(InputError, match=r"^p.json: postures: 10001 postures"):
        postures_from_json({"postures": [one] * (MAX_POSTURES + 1)}, "p.json", 3)


def test_an_unknown_planner_in_a_scene_query_is_refused_where_it_is(tmp_path):
    """`planner: Nope` passed `check` and `scenes check --no-plan`, and `plan` named the field
    `planner`: every reader refuses it at queries[i].planner."""
    doc = yaml.safe_load((ROOT / "scenes" / "fig1-hold-tip.yaml").read_text())
    doc["queries"][1]["planner"] = "Nope"
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(InputError) as e:
        load_scene(path)
    assert e.value.field == "queries[1].planner" and "unknown planner 'Nope'; known: RRTConnect" in e.value.problem
    assert cli(["scenes", "check", str(tmp_path), "--no-plan"]) == 1


def test_a_plan_documents_text_and_keys_are_bounded():
    """A hand-edited plan with made-up redundancy keys, a 100 000-character planner or scene name,
    or a megabyte of detail was read by execute and check; each is refused naming its field."""
    from trunkplan.formats import plan_from_dict

    robot = example_robot()
    doc = plan_document(robot, self_motion(robot, swing=0.3, duration=1.0, back=False))
    plan_from_dict(doc, "p.json")  # as written: fine
    cases = [
        (lambda d: d["trajectory"][0].update(redundancy={"foo": 1.0}), "trajectory[0].redundancy"),
        (lambda d: d.update(planner="P" * 100_000), "planner"),
        (lambda d: d.update(detail="x" * 1_000_000), "detail"),
        (lambda d: d.update(links=[0.3] * 65), "links"),
        (lambda d: d.update(links=[0.3]), "links"),  # one chord for three sections
        (lambda d: d["trajectory"][2].update(tip=[5.0, 5.0, 5.0]), "trajectory[2].tip"),  # not the sections' tip
        (lambda d: d.update(scene={"name": "../" + "n" * 100_000, "revision": 1, "hash": "0" * 64}), "scene.name"),
    ]
    for edit, field in cases:
        bad = copy.deepcopy(doc)
        edit(bad)
        with pytest.raises(InputError) as e:
            plan_from_dict(bad, "p.json")
        assert e.value.field.startswith(field), (field, e.value)
        assert len(str(e.value)) < 1000


def test_a_made_up_key_is_cut_in_the_field_path():
    """An unknown key of 10 000 characters was echoed whole (the README: a quoted input is cut at
    40 characters)."""
    doc = {"format": "trunkplan-scene/1", "name": "x", "robot": "octarm-vi",
           "queries": [{"name": "q", "mode": "posture", "goal": {"tip": [0.1, 0, 0.9], "k" * 10_000: 1}}]}
    with pytest.raises(InputError) as e:
        scene_from_mapping(doc, ROOT / "scenes", "s.yaml")
    assert e.value.field == "queries[0].goal." + "k" * 39 + "…" and "unknown field" in e.value.problem
    assert len(str(e.value)) < 200


def test_yaml_dates_are_text_binary_is_refused_and_kinds_are_said_in_document_words(tmp_path):
    base = "format: trunkplan-scene/1\nrobot: octarm-vi\nqueries: []\n"
    (tmp_path / "date.yaml").write_text("name: 2024-01-01\n" + base)
    assert load_scene(tmp_path / "date.yaml").name == "2024-01-01"  # not datetime.date(2024, 1, 1)
    (tmp_path / "bin.yaml").write_text("name: !!binary aGVsbG8=\n" + base)
    with pytest.raises(InputError, match=r"a binary value \(!!binary\) is not part of a trunkplan document"):
        load_scene(tmp_path / "bin.yaml")
    (tmp_path / "empty.yaml").write_text("")
    with pytest.raises(InputError, match=r"expected a scene mapping, got nothing \(an empty document, or null\)$"):
        load_scene(tmp_path / "empty.yaml")


def test_a_posture_plan_reads_back():
    """A posture plan is written with the planner "posture-search": every reader must take it."""
    from trunkplan.formats import plan_from_dict
    from trunkplan.planner.plan import plan as make_plan
    from trunkplan.planner.scene import query_from_mapping

    scene = load_scene(ROOT / "scenes" / "fig1-hold-tip.yaml")
    q = query_from_mapping({"mode": "posture", "goal": {"tip": [0.2, 0.1, 0.9], "tolerance": 0.002}}, scene.robot)
    doc = json.loads(make_plan(scene, q, seed=1).to_json())
    assert doc["status"] == "SUCCESS" and doc["planner"] == "posture-search", doc["detail"]
    assert plan_from_dict(doc, "posture.json").planner == "posture-search"
