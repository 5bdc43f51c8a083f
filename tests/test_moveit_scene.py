"""MoveIt .scene import (both layouts) and export, round trips."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from trunkplan.formats import InputError
from trunkplan.planner.collision import TrunkChecker
from trunkplan.planner.moveit_scene import load_moveit_scene, moveit_from_scene, scene_from_moveit
from trunkplan.planner.scene import load_scene, save_scene

SCENES = Path(__file__).resolve().parents[1] / "scenes"

OLD = """old layout
* table
1
box
1.0 0.5 0.02
0.6 0 0.4
0 0 0 1
0.5 0.5 0.5 1
* can
1
cylinder
0.04 0.12
0.5 0.1 0.47
0 0 0.7071068 0.7071068
0 0 0 0
.
"""

NEW = """new layout
* fixture
0.5 0 0.5
0 0 0.7071068 0.7071068
2
sphere
0.05
0.1 0 0
0 0 0 1
1 0 0 1
cone
0.1 0.2
0 0 0.3
0 0 0 1
0 0 0 0
1
grip
0 0 0.1
0 0 0 1
* tri
0 0 0
0 0 0 1
1
mesh
3 1
0 0 0
0.1 0 0
0 0.1 0
0 1 2
0 0 0
0 0 0 1
0 0 0 0
0
.
"""


def test_old_layout():
    s = scene_from_moveit(OLD, "octarm-vi")
    assert s.name == "old layout" and [o.name for o in s.obstacles] == ["table", "can"]
    table, can = s.obstacles
    assert table.shape == "box" and table.dims == (1.0, 0.5, 0.02) and np.allclose(table.position, [0.6, 0, 0.4])
    assert can.shape == "cylinder" and can.dims == (0.04, 0.12)
    assert np.allclose(can.rotation @ [1, 0, 0], [0, 1, 0], atol=1e-7)


def test_new_layout_composes_object_and_shape_poses():
    s = scene_from_moveit(NEW, "octarm-vi")
    assert [o.name for o in s.obstacles] == ["fixture.1", "fixture.2", "tri"]
    ball, cone, tri = s.obstacles
    # object pose: at (0.5, 0, 0.5) turned 90° about z, so the shape's +x offset becomes +y
    assert np.allclose(ball.position, [0.5, 0.1, 0.5], atol=1e-7)
    assert np.allclose(cone.position, [0.5, 0.0, 0.8], atol=1e-7)
    assert cone.shape == "mesh"
    z = cone.mesh.vertices[:, 2]
    assert z.min() == pytest.approx(-0.1) and z.max() == pytest.approx(0.1)  # centred like MoveIt's cone
    assert tri.shape == "mesh" and len(tri.mesh.faces) == 1
    as_cyl = scene_from_moveit(NEW, "octarm-vi", cone="cylinder")
    assert as_cyl.obstacles[1].shape == "cylinder" and as_cyl.obstacles[1].dims == (0.1, 0.2)


@pytest.mark.parametrize(("text", "problem"), [
    ("s\n* a\n1\nplane\n0 0 1 0\n0 0 0\n0 0 0 1\n0 0 0 0\n.\n", "plane"),
    ("s\n* a\n1\ntorus\n1 2\n.\n", "unknown shape 'torus'"),
    ("s\n* a\n1\nbox\n1 1 x\n", "expected a number for box size"),
    ("s\n* a\n1\nbox\n1 1 -1\n0 0 0\n0 0 0 1\n0 0 0 0\n.\n", "sizes must be > 0"),
    ("s\n* a\n1\nbox\n1 1 1\n0 0 0\n0 0 0 0\n0 0 0 0\n.\n", "cannot normalize"),
    ("s\n* a\n1\nsphere\n1\n0 0 0\n0 0 0 1\n0 0 0 0\n", "unexpected end of file"),
    ("s\n# a\n.\n", "unknown marker"),
    ("", "scene name"),
])
def test_import_errors(text, problem):
    with pytest.raises(InputError, match=problem) as info:
        scene_from_moveit(text, "octarm-vi", source="x.scene")
    assert str(info.value).startswith("x.scene: line ")


def test_round_trip_keeps_every_obstacle(tmp_path):
    for f in ("cluttered-shelf.yaml", "mesh-obstacles.yaml", "narrow-window.yaml"):
        scene = load_scene(SCENES / f)
        back = scene_from_moveit(moveit_from_scene(scene), scene.robot)
        by_name = {o.name: o for o in back.obstacles}
        for ob in scene.obstacles:
            if ob.shape == "capsule":  # exported as cylinder + two spheres: the same solid
                parts = [by_name[f"{ob.name}.{k}"] for k in (1, 2, 3)]
                assert [p.shape for p in parts] == ["cylinder", "sphere", "sphere"]
                assert parts[0].dims == ob.dims
                ends = sorted(float(np.dot(p.position - ob.position, ob.rotation[:, 2])) for p in parts[1:])
                assert ends == pytest.approx([-ob.dims[1] / 2, ob.dims[1] / 2])
                continue
            got = by_name[ob.name]
            assert got.shape == ob.shape
            np.testing.assert_allclose(got.position, ob.position, atol=1e-15)
            q_err = min(np.abs(got.orientation - ob.orientation).max(), np.abs(got.orientation + ob.orientation).max())
            assert q_err < 1e-12
            if ob.shape == "mesh":
                np.testing.assert_array_equal(got.mesh.faces, ob.mesh.faces)
                np.testing.assert_allclose(got.mesh.vertices, ob.mesh.vertices, atol=0)
            else:
                assert got.dims == ob.dims


def test_imported_scene_checks_like_the_original(tmp_path):
    scene = load_scene(SCENES / "cluttered-shelf.yaml")
    path = tmp_path / "shelf.scene"
    path.write_text(moveit_from_scene(scene))
    back = load_moveit_scene(path, "octarm-vi")
    saved = load_scene(save_scene(back, tmp_path / "out" / "shelf.yaml"))  # through YAML and STL files as well
    rng = np.random.default_rng(0)
    S = rng.uniform([0.3, 0.28, 0.26], [0.45, 0.42, 0.4], (300, 3))
    K = rng.uniform(0, [4.5, 5.5, 7.0], (300, 3))
    P = rng.uniform(-math.pi, math.pi, (300, 3))
    a = TrunkChecker(scene.robot, scene.obstacles).is_valid_many(S, K, P)
    b = TrunkChecker(saved.robot, saved.obstacles).is_valid_many(S, K, P)
    np.testing.assert_array_equal(a, b)
    assert 0.05 < a.mean() < 0.95
