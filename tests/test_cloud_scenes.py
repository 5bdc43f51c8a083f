"""Point-cloud obstacles in scene files (issue 14 §3): the form, its errors, the hash, saving,
and a plan through the shipped depth scan checked against the raw points."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from tests._planner_common import cloud_clearances
from trunkplan.formats import InputError
from trunkplan.kinematics import Section
from trunkplan.planner.collision import TrunkChecker
from trunkplan.planner.plan import plan
from trunkplan.planner.pointcloud import point_capsule_clearance
from trunkplan.planner.scene import load_scene, save_scene, scene_from_mapping

ROOT = Path(__file__).resolve().parents[1]
SCAN = ROOT / "scenes" / "shelf-scan.yaml"


def cloud_doc(**ob):
    o = {"name": "scan", "shape": "pointcloud", "file": "clouds/c.npy", "resolution": 0.02, **ob}
    return {"format": "trunkplan-scene/1", "name": "c", "robot": "octarm-vi", "obstacles": [o]}


@pytest.fixture
def folder(tmp_path):
    (tmp_path / "clouds").mkdir()
    rng = np.random.default_rng(0)
    wall = np.column_stack([np.full(2000, 0.4), rng.uniform(-0.3, 0.3, 2000), rng.uniform(0.2, 1.0, 2000)])
    np.save(tmp_path / "clouds" / "c.npy", wall)
    return tmp_path


def test_a_cloud_becomes_octree_chunks_placed_by_its_pose(folder):
    s = scene_from_mapping(cloud_doc(), folder)
    assert set(s.clouds) == {"scan"} and all(o.shape == "octree" and o.cloud == "scan" for o in s.obstacles)
    assert sum(len(o.keys) for o in s.obstacles) == s.clouds["scan"].model.voxels
    pts = np.load(folder / "clouds" / "c.npy")
    cen = np.vstack([o.voxel_centres() for o in s.obstacles])
    # every point lies in an occupied voxel (the model contains the points)
    keys = {tuple(k) for k in np.floor(cen / 0.02).astype(int)}
    assert {tuple(k) for k in np.floor(pts / 0.02).astype(int)} <= keys
    # a pose moves the points: 90° about z, then +0.1 m in z
    moved = scene_from_mapping(cloud_doc(position=[0.0, 0.0, 0.1], orientation=[0.0, 0.0, 0.7071068, 0.7071068]),
                               folder)
    cen2 = np.vstack([o.voxel_centres() for o in moved.obstacles])
    assert np.abs(cen2[:, 1] - 0.4).max() <= 0.02 and cen2[:, 2].min() >= 0.3 - 0.02


def test_the_hash_covers_the_cloud_bytes_and_the_resolution(folder):
    a = scene_from_mapping(cloud_doc(), folder).hash
    assert scene_from_mapping(cloud_doc(), folder).hash == a
    assert scene_from_mapping(cloud_doc(resolution=0.03), folder).hash != a
    p = folder / "clouds" / "c.npy"
    pts = np.load(p)
    pts[0, 0] += 1e-9
    np.save(p, pts)
    assert scene_from_mapping(cloud_doc(), folder).hash != a


@pytest.mark.parametrize(("ob", "field", "match"), [
    ({"resolution": 0.001}, "obstacles[0].resolution", "expected a voxel size of 0.002 … 0.5 m"),
    ({"resolution": 0.8}, "obstacles[0].resolution", "0.5 m"),
    ({"resolution": None}, "obstacles[0]", "needs 'resolution'"),
    ({"file": None}, "obstacles[0]", "needs 'file'"),
    ({"file": "clouds/c.txt"}, "obstacles[0].file", ".npy, .ply, .pcd"),
    ({"size": [1.0, 1.0, 1.0]}, "obstacles[0]", "'size' does not apply to shape pointcloud"),
    ({"file": "../outside.npy"}, "obstacles[0].file", "leaves the scene's folder"),
    ({"file": "clouds/none.npy"}, "obstacles[0].file", "not found"),
    ({"file": "clouds/bad.npy"}, "obstacles[0].file", "cannot read point cloud"),
])
def test_bad_cloud_obstacles_name_the_field(folder, ob, field, match):
    np.save(folder / "clouds" / "bad.npy", np.zeros((5, 2)))
    (folder.parent / "outside.npy").write_bytes(b"x")
    doc = cloud_doc(**ob)
    doc["obstacles"][0] = {k: v for k, v in doc["obstacles"][0].items() if v is not None}
    with pytest.raises(InputError) as e:
        scene_from_mapping(doc, folder, "s.yaml")
    assert e.value.field == field, e.value
    assert match in e.value.problem
    assert str(folder) not in str(e.value)  # no server paths
    assert "obstacles[0]" not in e.value.problem, "the field once, before the problem"


def test_save_writes_one_pointcloud_obstacle(folder):
    s = scene_from_mapping(cloud_doc(position=[0.0, 0.0, 0.05]), folder)
    assert len(s.obstacles) > 1
    back = load_scene(save_scene(s, folder / "saved.yaml"))
    assert back.hash == load_scene(folder / "saved.yaml").hash
    assert [(o.name, o.file, o.resolution) for o in back.clouds.values()] == [("scan", "clouds/c.npy", 0.02)]
    assert [o.name for o in back.obstacles] == [o.name for o in s.obstacles]
    assert all(np.array_equal(a.keys, b.keys) and np.allclose(a.position, b.position)
               for a, b in zip(s.obstacles, back.obstacles, strict=True))


def test_a_plan_through_the_shipped_scan_is_clear_of_every_point():
    scene = load_scene(SCAN)
    assert scene.clouds["scan"].model.points > 100_000
    q = scene.query("reach-into-scanned-shelf")
    res = plan(scene, q)
    assert res.status == "SUCCESS", res.detail
    pts = np.load(SCAN.parent / "clouds" / "shelf-scan.npy").astype(np.float64)
    secs = [tuple(Section(**s) for s in w.sections) for w in res.trajectory]
    S, K, P = (np.array([[getattr(x, a) for x in sec] for sec in secs]) for a in ("s", "kappa", "phi"))
    caps = TrunkChecker(scene.robot, ()).capsules(S, K, P)
    truth = cloud_clearances(pts, caps)  # exact, through a k-d tree; the dense oracle on three postures:
    for b in (0, len(secs) // 2, len(secs) - 1):
        dense = point_capsule_clearance(pts, caps.start[b], caps.end[b], caps.radius[b]).min()
        assert truth[b] == pytest.approx(dense, abs=1e-12)
    assert truth.min() > 0.0  # every waypoint posture clears the raw points
    assert res.metrics["min_clearance"] <= truth.min() + 1e-9  # the octree's clearance is conservative
    assert truth.min() - res.metrics["min_clearance"] <= scene.clouds["scan"].model.error_bound + 1e-9
    tip = np.array(res.trajectory[-1].tip)
    assert np.linalg.norm(tip - np.asarray(q.goal.tip)) <= q.goal.tolerance
    # and the trunk really went in between the scanned boards (the scan has points above and below the tip)
    col = pts[(np.abs(pts[:, 0] - tip[0]) < 0.05) & (np.abs(pts[:, 1] - tip[1]) < 0.3)]
    assert (col[:, 2] > tip[2]).any() and (col[:, 2] < tip[2]).any()


def test_shipped_scan_scene_copied_elsewhere_keeps_its_hash(tmp_path):
    shutil.copytree(ROOT / "scenes" / "clouds", tmp_path / "clouds")
    shutil.copy(SCAN, tmp_path / "shelf-scan.yaml")
    assert load_scene(tmp_path / "shelf-scan.yaml", robots_dir=ROOT / "scenes" / "robots").hash == \
        load_scene(SCAN).hash


def test_the_viewer_draws_a_cloud_as_a_bounded_set_of_boxes_covering_its_voxels():
    from trunkplan.viewer.geometry import CLOUD_BOXES, drawable_obstacles, obstacle_meshes

    scene = load_scene(SCAN)
    drawn = drawable_obstacles(scene.obstacles)
    assert [d.name for d in drawn] == ["scan"]
    prev = drawn[0]
    assert len(prev.centres) <= CLOUD_BOXES
    vox = np.vstack([o.voxel_centres() for o in scene.obstacles])
    # every voxel centre lies inside a drawn box
    cells = {tuple(k) for k in np.floor(prev.centres / prev.cell).astype(int)}
    assert {tuple(k) for k in np.floor(vox / prev.cell).astype(int)} <= cells
    (name, v, f), = obstacle_meshes(scene.obstacles)
    assert name == "scan" and len(f) == 12 * len(prev.centres)


def test_a_cloud_scattered_into_too_many_blocks_is_refused_naming_the_resolution(folder):
    """500 000 points over ±50 m at 2 mm: a block (an fcl OcTree) a point, out of memory before;
    refused at once, naming the resolution; the same points at 1 m are fine."""
    from trunkplan.planner.pointcloud import MAX_CHUNKS

    np.save(folder / "clouds" / "c.npy", np.random.default_rng(1).uniform(-50, 50, (MAX_CHUNKS * 3, 3)))
    with pytest.raises(InputError) as e:
        scene_from_mapping(cloud_doc(resolution=0.002), folder, "s.yaml")
    assert e.value.field == "obstacles[0].resolution" and f"more than the {MAX_CHUNKS} held" in e.value.problem
    assert len(scene_from_mapping(cloud_doc(resolution=0.5), folder, "s.yaml").obstacles) <= MAX_CHUNKS


def test_a_point_far_beyond_the_grid_is_refused_without_a_numpy_warning(folder, recwarn):
    pts = np.random.default_rng(2).uniform(-0.5, 0.5, (100, 3))
    pts[0, 0] = 1e300  # no int64 holds its voxel index: numpy warned "invalid value encountered in cast"
    np.save(folder / "clouds" / "c.npy", pts)
    with pytest.raises(InputError) as e:
        scene_from_mapping(cloud_doc(resolution=0.02), folder, "s.yaml")
    assert e.value.field == "obstacles[0].resolution" and "some points lie farther" in e.value.problem
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]
