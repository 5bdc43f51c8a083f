"""Robot and scene files: the shipped files load, and every error path names file, field and problem."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from trunkplan.formats import InputError, load_robot, robot_from_mapping
from trunkplan.planner.scene import (
    PathGoal,
    RedundancyGoal,
    SectionEndGoal,
    TipGoal,
    load_scene,
    scene_from_mapping,
)

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def base_scene(**over) -> dict:
    d = {"format": "trunkplan-scene/1", "name": "t", "robot": "octarm-vi",
         "obstacles": [{"name": "b", "shape": "box", "size": [0.1, 0.1, 0.1], "position": [0.3, 0, 0.5]}]}
    d.update(over)
    return d


def write(tmp_path: Path, data, name="scene.yaml") -> Path:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data), encoding="utf-8")
    return p


def error_of(tmp_path: Path, data, **kw) -> str:
    p = write(tmp_path, data)
    with pytest.raises(InputError) as info:
        load_scene(p, **kw)
    msg = str(info.value)
    assert msg.startswith(str(p) + ": "), msg  # names the file
    assert "Traceback" not in msg
    return msg


def test_shipped_robots_load_with_their_numbers():
    r = load_robot("octarm-vi")
    assert r.n == 3
    assert (r.sections[0].s_min, r.sections[0].s_max, r.sections[0].kappa_max) == (0.30, 0.45, 4.5)
    assert r.radii.tolist() == [0.055, 0.045, 0.035]
    assert r.actuators.angles_deg == (90, 210, 330)
    assert r.actuators.calibration["model"] == "affine"  # the raw mapping is kept for hardware/
    assert "assumptions" in r.extra
    assert load_robot("duo-trunk").n == 2
    assert load_robot("quad-trunk").n == 4
    assert load_robot(SCENES / "robots" / "quad-trunk.yaml").name == "quad-trunk"


def test_every_shipped_scene_loads():
    files = sorted(SCENES.glob("*.yaml"))
    assert len(files) >= 8
    queries = 0
    for f in files:
        s = load_scene(f)
        assert s.path == f
        queries += len(s.queries)
    assert queries >= 15


def test_scene_domain_types(tmp_path):
    s = load_scene(SCENES / "fig1-hold-tip.yaml")
    q = s.query("hold-tip-bend-section-2")
    assert q.mode == "self_motion" and q.links == "free" and q.planner == "RRTConnect"
    assert isinstance(q.goal, SectionEndGoal) and q.goal.section == 2
    assert q.start[0].s == 0.38 and q.expect.status == "SUCCESS" and q.expect.max_tip_error == 0.001
    assert isinstance(s.query("reach-past-the-ball").goal, TipGoal)
    g = load_scene(SCENES / "fig7-paper-units.yaml").query("dihedral-to-fig7").goal
    assert isinstance(g, RedundancyGoal) and g.r1 == 3.0 and g.theta1 == pytest.approx(2 * math.pi / 3)
    assert isinstance(load_scene(SCENES / "ring-insertion.yaml").queries[0].goal, PathGoal)
    assert load_scene(SCENES / "quad-curl.yaml").queries[0].goal.dihedrals == (1.5159, -2.3728, -2.4644)
    with pytest.raises(KeyError, match="no query"):
        s.query("nope")


def test_quaternion_is_normalized_and_mesh_scaled(tmp_path):
    m = trimesh.creation.box(extents=[1, 1, 1])
    (tmp_path / "meshes").mkdir()
    m.export(tmp_path / "meshes" / "cube.stl")
    d = base_scene(obstacles=[
        {"name": "b", "shape": "box", "size": [0.1, 0.2, 0.3], "orientation": [0, 0, 2, 2]},
        {"name": "m", "shape": "mesh", "file": "meshes/cube.stl", "scale": [0.1, 0.2, 0.3]},
    ])
    s = load_scene(write(tmp_path, d))
    q = s.obstacles[0].orientation
    assert np.allclose(q, [0, 0, math.sqrt(0.5), math.sqrt(0.5)])
    assert np.allclose(s.obstacles[0].rotation @ [1, 0, 0], [0, 1, 0])  # 90° about z
    assert np.allclose(s.obstacles[1].mesh.extents, [0.1, 0.2, 0.3])


def test_inline_robot():
    d = base_scene(robot={"format": "trunkplan-robot/1", "name": "inline", "sections": [
        {"length": [0.2, 0.3], "max_curvature": 3.0, "radius": 0.05}]})
    s = scene_from_mapping(d)
    assert s.robot.name == "inline" and s.robot.sections[0].name == "section1"


@pytest.mark.parametrize(("change", "field", "problem"), [
    ({"obstacles": [{"name": "b", "shape": "cone", "radius": 0.1}]}, "obstacles[0].shape", "'box'"),
    ({"obstacles": [{"name": "b", "shape": "box"}]}, "obstacles[0]", "needs 'size'"),
    ({"obstacles": [{"name": "b", "shape": "cylinder", "radius": 0.1}]}, "obstacles[0]", "needs 'length'"),
    ({"obstacles": [{"name": "b", "shape": "box", "size": [0.1, -0.1, 0.1]}]}, "obstacles[0].size[1]",
     "greater than 0"),
    ({"obstacles": [{"name": "b", "shape": "sphere", "radius": 0.0}]}, "obstacles[0].radius", "greater than 0"),
    ({"obstacles": [{"name": "b", "shape": "sphere", "radius": float("nan")}]}, "obstacles[0].radius", "finite"),
    ({"obstacles": [{"name": "b", "shape": "sphere", "radius": 0.1, "position": [0, float("inf"), 0]}]},
     "obstacles[0].position[1]", "finite"),
    ({"obstacles": [{"name": "b", "shape": "sphere", "radius": 0.1, "orientation": [0, 0, 0, 0]}]},
     "obstacles[0]", "cannot normalize"),
    # a norm of 1e308s overflowed to inf and passed, and the obstacle silently had no rotation
    ({"obstacles": [{"name": "b", "shape": "sphere", "radius": 0.1, "orientation": [1e308, 1e308, 0, 0]}]},
     "obstacles[0].orientation[0]", "less than or equal to 100"),
    ({"obstacles": [{"name": "b", "shape": "sphere", "radius": 0.1, "size": [1, 1, 1]}]}, "obstacles[0]",
     "does not apply"),
    ({"queries": [{"name": "q", "mode": "live", "hold": "tip", "tolerance": 1e308,
                   "moving": [{"obstacle": "o", "waypoints": [[0, 0, 1]], "speed": 0.1}]}]},
     "queries[0].tolerance", "less than or equal to 1"),
    ({"obstacles": [{"name": "b", "shape": "sphere", "radius": 0.1}, {"name": "b", "shape": "sphere", "radius": 0.1}]},
     "obstacles", "duplicate obstacle name"),
    ({"robot": "no-such-robot"}, "robot", "unknown robot 'no-such-robot'"),
    ({"format": "trunkplan-scene/2"}, "format", "trunkplan-scene/1"),
    ({"colour": "red"}, "colour", "unknown field"),
    ({"queries": [{"name": "q", "mode": "goal", "goal": {"tip": [0, 0, 1]}}]}, "queries[0].start",
     "needs a start posture"),
    ({"queries": [{"name": "q", "mode": "posture", "goal": {"path": [[0, 0, 1], [0, 0, 1.1]]}}]}, "queries[0].goal",
     "takes a goal with tip"),
    ({"queries": [{"name": "q", "mode": "posture", "goal": {"tip": [0, 0, 1], "redundancy": {"r1": 1, "theta1": 0,
                                                                                             "theta2": 0}}}]},
     "queries[0].goal", "exactly one of"),
    ({"queries": [{"name": "q", "mode": "posture", "goal": {"tip": [0, 0, 1]},
                   "start": {"sections": [{"s": 0.3, "kappa": 0}]}}]}, "queries[0].start.sections", "has 3 sections"),
    ({"queries": [{"name": "q", "mode": "posture", "goal": {"tip": [0, 0, 1]}, "expect": {"status": "GREAT"}}]},
     "queries[0].expect.status", "SUCCESS"),
    ({"robot": {"format": "trunkplan-robot/1", "name": "x",
                "sections": [{"length": [0.3, 0.2], "max_curvature": 1, "radius": 0.05}]}},
     "robot.sections[0]", "s_min <= s_max"),
    ({"robot": {"format": "trunkplan-robot/1", "name": "x",
                "sections": [{"length": [0.2, 0.3], "max_curvature": 30, "radius": 0.05}]}},
     "robot.sections[0]", "bend radius"),
])
def test_scene_error_paths(tmp_path, change, field, problem):
    msg = error_of(tmp_path, base_scene(**change))
    assert f": {field}: " in msg, msg
    assert problem in msg, msg


def test_malformed_yaml(tmp_path):
    msg = error_of(tmp_path, "format: trunkplan-scene/1\nobstacles: [\n  - name: x\n")
    assert "malformed YAML at line" in msg


SPHERE_SCENE = """format: trunkplan-scene/1
name: t
robot: octarm-vi
obstacles:
  - name: ball
    shape: sphere
    radius: {radius}
    position: [0.3, 0.0, 0.5]
"""


def test_exponent_numbers_are_numbers(tmp_path):
    """``8e-2`` is a number in YAML 1.2 (and JSON); PyYAML's YAML 1.1 rules read it as a string."""
    for text, value in (("8e-2", 0.08), ("8E-2", 0.08), ("+8e-2", 0.08), ("1e-1", 0.1), ("8.0e-2", 0.08)):
        scene = load_scene(write(tmp_path, SPHERE_SCENE.format(radius=text)))
        assert scene.obstacles[0].dims == (value,), text
    assert "valid number" in error_of(tmp_path, SPHERE_SCENE.format(radius="'8e-2'"))  # quoted: a string still


def test_a_key_given_twice_is_an_error(tmp_path):
    """PyYAML keeps the last of two equal keys silently: a radius written twice was its second."""
    msg = error_of(tmp_path, SPHERE_SCENE.format(radius="0.08\n    radius: 0.5"))
    assert msg.endswith("malformed YAML at line 8, column 5: the key 'radius' is given twice"), msg


def test_a_file_too_large_for_a_document_is_refused_before_parsing(tmp_path):
    big = tmp_path / "big.yaml"
    with big.open("wb") as f:
        f.truncate(17 * 2**20)  # sparse: the size is what is checked, nothing is read
    with pytest.raises(InputError, match=r"the file is 17.0 MiB, over the limit of 16 MiB for a trunkplan document"):
        load_scene(big)


def test_not_a_mapping_and_missing_file(tmp_path):
    assert "expected a scene mapping" in error_of(tmp_path, "- 1\n- 2\n")
    with pytest.raises(InputError, match="file not found"):
        load_scene(tmp_path / "absent.yaml")


def test_mesh_errors(tmp_path):
    (tmp_path / "meshes").mkdir()
    trimesh.creation.icosphere(subdivisions=2).export(tmp_path / "meshes" / "ball.stl")
    (tmp_path / "meshes" / "junk.stl").write_bytes(b"not a mesh at all")
    outside = tmp_path.parent / f"{tmp_path.name}-outside.stl"
    trimesh.creation.icosphere(subdivisions=1).export(outside)

    def mesh(file, **kw):
        return base_scene(obstacles=[{"name": "m", "shape": "mesh", "file": file, **kw}])

    assert ": obstacles[0].file: mesh file not found" in error_of(tmp_path, mesh("meshes/absent.stl"))
    assert "leaves the scene's folder" in error_of(tmp_path, mesh(f"../{outside.name}"))
    assert "must be relative to the scene's folder" in error_of(tmp_path, mesh(str(outside)))
    assert "over the limit of 100" in error_of(tmp_path, mesh("meshes/ball.stl"), max_faces=100)
    assert ": obstacles[0].file: " in error_of(tmp_path, mesh("meshes/junk.stl"))
    assert ": obstacles[0].scale" in error_of(tmp_path, mesh("meshes/ball.stl", scale=-1))
    assert len(load_scene(write(tmp_path, mesh("meshes/ball.stl"))).obstacles[0].mesh.faces) == 320


def test_robot_file_errors(tmp_path):
    with pytest.raises(InputError, match=r"unknown robot 'nope' \(known: .*octarm-vi"):
        load_robot("nope")
    bad = {"format": "trunkplan-robot/1", "name": "x", "sections": [{"length": [0.2, 0.3], "max_curvature": 2,
                                                                     "radius": 0.05}],
           "actuators": {"angles_deg": [0, 120, 240], "ring_radius": [0.02, 0.02], "pressure_kpa": [0, 100],
                         "speed": 0.1, "acceleration": 0.5}}
    with pytest.raises(InputError, match=r"actuators.ring_radius: expected 1 radii"):
        robot_from_mapping(bad, "x.yaml")
    bad["sections"] = []
    with pytest.raises(InputError, match=r"x.yaml: sections: "):
        robot_from_mapping(bad, "x.yaml")
    p = tmp_path / "other.yaml"
    p.write_text(yaml.safe_dump({"format": "trunkplan-robot/1", "name": "x", "sections": [
        {"length": [0.2, 0.3], "max_curvature": 2, "radius": 0.05}]}))
    assert load_robot(p).name == "x"
    with pytest.raises(InputError, match="unknown robot"):
        load_robot("other", robots_dir=tmp_path / "none")


def test_save_and_reload_every_shipped_scene(tmp_path):
    from trunkplan.planner.scene import save_scene

    for f in sorted(SCENES.glob("*.yaml")):
        scene = load_scene(f)
        (tmp_path / f.stem / "meshes").mkdir(parents=True)
        for ob in scene.obstacles:  # keep the scene's mesh paths valid beside the copy
            if ob.file:
                (tmp_path / f.stem / ob.file).parent.mkdir(parents=True, exist_ok=True)  # meshes/, clouds/
                (tmp_path / f.stem / ob.file).write_bytes((f.parent / ob.file).read_bytes())
        again = load_scene(save_scene(scene, tmp_path / f.stem / f.name, robot_by_name=f.stem != "fig7-paper-units"))
        assert again.name == scene.name and again.description == scene.description
        assert (again.robot.name, again.robot.sections, again.robot.actuators) == (
            scene.robot.name, scene.robot.sections, scene.robot.actuators)
        assert again.queries == scene.queries
        for a, b in zip(again.obstacles, scene.obstacles, strict=True):
            assert (a.name, a.shape, a.dims, a.file) == (b.name, b.shape, b.dims, b.file)
            np.testing.assert_array_equal(a.position, b.position)
            np.testing.assert_array_equal(a.orientation, b.orientation)


@pytest.mark.parametrize("text, field, words", [
    ("format: trunkplan-scene/1\nrobot: octarm-vi\nobstacles:\n"
     "  - {name: b, shape: sphere, radius: -1, position: [0, 0, 1]}\nqueries: []\n",
     "name", "(and 1 more problem: obstacles[0].radius)"),  # the other problems are named
    ("format: trunkplan-scene/1\nname: t\nrobot: octarm-vi\nobstacles: []\n"
     "queries:\n  - {name: q, mode: goal, tip: [0.3, 0, 0.9], tolerance: 0.002}\n",
     "queries[0].tip", "belongs in its goal"),  # a goal's field written beside the goal
], ids=["more problems", "goal field"])
def test_errors_say_what_else_is_wrong_and_where_a_field_belongs(tmp_path, text, field, words):
    f = tmp_path / "s.yaml"
    f.write_text(text)
    with pytest.raises(InputError) as err:
        load_scene(f)
    assert err.value.field == field and words in str(err.value)
