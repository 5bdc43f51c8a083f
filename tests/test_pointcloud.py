"""Point-cloud obstacles (planner/pointcloud.py) against a dense point-to-capsule oracle."""

import math

import fcl
import numpy as np
import pytest
import trimesh
from trunkplan import locations
from trunkplan.formats import load_robot
from trunkplan.planner.collision import TrunkChecker
from trunkplan.planner.pointcloud import (
    KEY_OFFSET,
    PointCloudError,
    cloud_collision_objects,
    load_cloud_obstacles,
    load_points,
    octree_geometry,
    point_capsule_clearance,
    voxel_keys,
)

OCTARM = load_robot("octarm-vi")


def shelf_like_cloud(rng, n=6000):
    """Points on a few surfaces in front of the trunk: a wall, a board and a ball."""
    wall = np.column_stack([np.full(n // 3, 0.42), rng.uniform(-0.3, 0.3, n // 3), rng.uniform(0.2, 1.1, n // 3)])
    board = np.column_stack([rng.uniform(0.2, 0.42, n // 3), rng.uniform(-0.3, 0.3, n // 3), np.full(n // 3, 0.6)])
    d = rng.normal(size=(n - 2 * (n // 3), 3))
    ball = np.array([0.25, -0.2, 0.85]) + 0.06 * d / np.linalg.norm(d, axis=1, keepdims=True)
    return np.vstack([wall, board, ball]) + rng.normal(0.0, 0.001, (n, 3))


def random_postures(rng, B):
    S = np.column_stack([rng.uniform(s.s_min, s.s_max, B) for s in OCTARM.sections])
    K = np.column_stack([rng.uniform(0, s.kappa_max, B) for s in OCTARM.sections])
    P = rng.uniform(-math.pi, math.pi, (B, 3))
    return S, K, P


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    pts = shelf_like_cloud(rng)
    model = cloud_collision_objects(pts, 0.02, "scan", chunk=8)
    return pts, model, TrunkChecker(OCTARM, model.chunks)


def test_octree_distance_to_single_voxels_is_exact():
    # one occupied voxel [0, r)^3 at the origin: distance and contact of a capsule are box facts
    r = 0.05
    o = KEY_OFFSET
    tree = octree_geometry(np.array([[o, o, o], [o + 3, o, o]]), r)
    ot = fcl.CollisionObject(tree, fcl.Transform())
    cap = fcl.CollisionObject(fcl.Capsule(0.01, 0.1), fcl.Transform(np.array([0.025, 0.025, 0.3])))
    d = fcl.distance(cap, ot, fcl.DistanceRequest(), fcl.DistanceResult())
    assert d == pytest.approx(0.24 - r, abs=1e-6)  # capsule bottom at z = 0.3 - 0.05 - 0.01, box top at r
    cap.setTranslation(np.array([0.175, 0.025, -0.2]))  # under the second voxel [0.15, 0.2)
    d = fcl.distance(cap, ot, fcl.DistanceRequest(), fcl.DistanceResult())
    assert d == pytest.approx(0.2 - 0.05 - 0.01, abs=1e-6)  # capsule top at z = -0.14, box bottom at 0
    cap.setTranslation(np.array([0.1, 0.025, 0.025]))  # between the voxels: 0.05 to each side, radius 0.01
    assert not fcl.collide(cap, ot, fcl.CollisionRequest(), fcl.CollisionResult())
    cap.setTranslation(np.array([0.055, 0.025, 0.025]))
    assert fcl.collide(cap, ot, fcl.CollisionRequest(), fcl.CollisionResult())


def test_voxel_keys_follow_octomap_and_reject_far_points():
    keys = voxel_keys(np.array([[0.0, -0.001, 0.019], [0.0, 0.0, 0.0]]), 0.01)
    assert keys.tolist() == sorted([[KEY_OFFSET, KEY_OFFSET - 1, KEY_OFFSET + 1], [KEY_OFFSET, KEY_OFFSET, KEY_OFFSET]])
    with pytest.raises(PointCloudError, match="^resolution"):
        voxel_keys(np.array([[400.0, 0.0, 0.0]]), 0.01)


def test_verdicts_and_clearance_against_the_dense_oracle(scene):
    pts, model, checker = scene
    rng = np.random.default_rng(1)
    S, K, P = random_postures(rng, 120)
    fast = checker.is_valid_many(S, K, P)
    caps = checker.capsules(S, K, P)
    bound = model.error_bound
    near = 0
    for b in range(len(S)):
        res = checker.check(np.stack([S[b], K[b], P[b]], axis=-1))
        truth = float(point_capsule_clearance(pts, caps.start[b], caps.end[b], caps.radius[b]).min())
        assert res.in_collision == (not fast[b])  # fast path and full answer agree
        if truth <= 0:
            assert res.in_collision  # a point inside the tube is never missed
        elif truth > bound:
            assert not res.in_collision  # outside the error bound the verdicts agree
        else:
            near += 1
        if not res.in_collision:
            # conservative, and within the voxel diagonal of the truth
            assert truth - bound - 1e-6 <= res.min_clearance <= truth + 1e-9
    assert 0 < fast.sum() < len(S)  # both verdicts occur among these postures
    assert near < len(S) // 4


def test_clearance_follows_a_capsule_moving_towards_the_wall():
    # straight trunk, tip section bent towards the wall at x = 0.42: clearance drops to contact
    rng = np.random.default_rng(2)
    pts = shelf_like_cloud(rng)
    model = cloud_collision_objects(pts, 0.01, "scan")
    checker = TrunkChecker(OCTARM, model.chunks)
    last = math.inf
    for kappa in np.linspace(0.0, 4.0, 9):
        S = np.array([[0.3, 0.3, 0.3]])
        K = np.array([[kappa, 0.0, 0.0]])
        P = np.zeros((1, 3))
        res = checker.check(np.stack([S[0], K[0], P[0]], axis=-1))
        caps = checker.capsules(S, K, P)
        truth = float(point_capsule_clearance(pts, caps.start[0], caps.end[0], caps.radius[0]).min())
        if not res.in_collision:
            assert truth - model.error_bound - 1e-6 <= res.min_clearance <= truth + 1e-9
            assert res.min_clearance <= last + model.error_bound
            last = res.min_clearance
        else:
            assert truth <= model.error_bound


def write_pcd(path, pts, mode, extra_field=False):
    fields = "x y z" + (" intensity" if extra_field else "")
    k = 4 if extra_field else 3
    data = np.column_stack([pts, np.arange(len(pts))]) if extra_field else pts
    head = (f"# .PCD v0.7\nVERSION 0.7\nFIELDS {fields}\nSIZE {' '.join(['4'] * k)}\nTYPE {' '.join(['F'] * k)}\n"
            f"COUNT {' '.join(['1'] * k)}\nWIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\n"
            f"DATA {mode}\n")
    if mode == "ascii":
        body = "\n".join(" ".join(f"{v:.7g}" for v in row) for row in data).encode() + b"\n"
    else:
        body = data.astype("<f4").tobytes()
    path.write_bytes(head.encode() + body)


@pytest.mark.parametrize("fmt", ["npy", "ply", "pcd-ascii", "pcd-binary", "pcd-binary-fields"])
def test_readers_round_trip(tmp_path, fmt):
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1, 1, (500, 3)).astype(np.float32).astype(np.float64)
    pts[7] = np.nan  # a missing depth, as organized clouds have
    if fmt == "npy":
        path = tmp_path / "c.npy"
        np.save(path, pts)
    elif fmt == "ply":
        path = tmp_path / "c.ply"
        trimesh.PointCloud(np.delete(pts, 7, axis=0)).export(path)
    else:
        path = tmp_path / "c.pcd"
        write_pcd(path, pts, "ascii" if fmt == "pcd-ascii" else "binary", extra_field=fmt.endswith("fields"))
    got, dropped = load_points(path)
    expect = np.delete(pts, 7, axis=0)
    np.testing.assert_allclose(got, expect, atol=1e-6)
    assert dropped == (0 if fmt == "ply" else 1)


@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        ("c.xyz", b"1 2 3\n", "expected a .npy, .ply or .pcd"),
        ("c.pcd", b"VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nPOINTS 1\nDATA ascii\n1 2\n",
         "no field 'z'"),
        ("c.pcd", b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 5\nDATA binary\n\x00",
         "shorter than 5 points"),
        ("c.pcd", b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA binary_compressed\n", "not supported"),
        ("c.pcd", b"FIELDS x y z\nSIZE 4 4 4\n", "no DATA line"),
        ("c.npy", b"not numpy", "not a readable .npy"),
    ],
)
def test_bad_files_name_the_field_and_not_the_folder(tmp_path, name, content, match):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(PointCloudError, match=match) as info:
        load_points(path, "obstacles[3].file")
    msg = str(info.value)
    assert msg.startswith("obstacles[3].file:") and str(tmp_path) not in msg


def test_bad_array_shapes_and_resolutions(tmp_path):
    np.save(tmp_path / "flat.npy", np.zeros((4, 2)))
    with pytest.raises(PointCloudError, match=r"\(N, 3\)"):
        load_points(tmp_path / "flat.npy")
    with pytest.raises(PointCloudError, match="^resolution"):
        cloud_collision_objects(np.zeros((3, 3)), 0.0)
    with pytest.raises(PointCloudError, match="no such point cloud"):
        load_points(tmp_path / "missing.npy")


def test_shipped_scan_models_the_shelf():
    path = locations.shipped_scenes_dir() / "clouds" / "shelf-scan.npy"
    assert path.stat().st_size < 2_000_000
    model = load_cloud_obstacles(path, 0.01, "shelf-scan")
    meta = model.metadata()
    assert meta["points"] > 100_000 and meta["dropped_points"] == 0
    # the scan sees the shelf of cluttered-shelf.yaml: front at x = 0.33, back board at x = 0.65-0.67
    assert 0.31 <= model.lo[0] <= 0.34 and 0.65 <= model.hi[0] <= 0.69
    assert meta["clearance_error_bound"] == pytest.approx(math.sqrt(3) * 0.01)
