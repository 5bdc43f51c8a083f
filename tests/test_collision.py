"""Trunk-tube collision: exact geometric facts, the conservative property, both code paths agreeing."""

from __future__ import annotations

import math

import fcl
import numpy as np
import pytest
import trimesh
from trunkplan import kinematics as K
from trunkplan.formats import load_robot
from trunkplan.kinematics import ActuatorSpec, Robot, SectionSpec
from trunkplan.planner.collision import TrunkChecker
from trunkplan.planner.scene import Obstacle, quaternion_from_rotation
from trunkplan.planner.tube import Tube

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def ob(name, shape, dims, pos, q=IDENTITY, mesh=None) -> Obstacle:
    return Obstacle(name, shape, tuple(dims), np.asarray(pos, float), np.asarray(q, float), mesh)


def one_section(radius=0.05, s=(0.2, 0.8), kmax=4.0, dead=0.0) -> Robot:
    return Robot("one", (SectionSpec("s1", s[0], s[1], kmax, radius, dead),))


@pytest.fixture(scope="module")
def octarm() -> Robot:
    return load_robot("octarm-vi")


def straight(robot, s=None):
    s = s or [0.5 * (x.s_min + x.s_max) for x in robot.sections]
    return np.array([[v, 0.0, 0.0] for v in s])


def test_straight_trunk_against_sphere_at_known_distances(octarm):
    # straight octarm at s = (0.38, 0.35, 0.33): section 2 spans z = 0.41 … 0.76 with radius 0.045
    post = np.array([[0.38, 0, 0], [0.35, 0, 0], [0.33, 0, 0]])
    for gap in (0.2, 0.05, 0.01, 0.001):
        ch = TrunkChecker(octarm, [ob("ball", "sphere", [0.1], [0.1 + 0.045 + gap, 0.0, 0.6])])
        r = ch.check(post)
        assert gap - 2e-5 <= r.min_clearance <= gap  # the model's 10 µm safety pad (tube.PAD) only makes it closer
        assert (r.nearest_obstacle, r.section, r.in_collision) == ("ball", 2, False)
        assert ch.is_valid(*post.T)
    ch = TrunkChecker(octarm, [ob("ball", "sphere", [0.1], [0.1 + 0.045 - 0.01, 0.0, 0.6])])
    r = ch.check(post)
    assert r.in_collision and not ch.is_valid(*post.T)
    assert r.min_clearance == pytest.approx(-0.01, abs=2e-5)  # signed penetration for primitives
    # beside the base section (radius 0.055) and above the tip (tip at z = 1.135, tip radius 0.035)
    r = TrunkChecker(octarm, [ob("ball", "sphere", [0.05], [0.3, 0.0, 0.2])]).check(post)
    assert r.min_clearance == pytest.approx(0.3 - 0.05 - 0.055, abs=2e-5) and r.section == 1
    r = TrunkChecker(octarm, [ob("ball", "sphere", [0.05], [0.0, 0.0, 1.3])]).check(post)
    assert r.min_clearance == pytest.approx(1.3 - 0.05 - 1.135 - 0.035, abs=2e-5) and r.section == 3


def test_bent_section_against_box_face():
    # one section bent towards +x by θ = π/2: backbone x grows monotonically to (1 − cos θ)/κ at the tip
    robot = one_section(radius=0.05)
    kappa, s = 2.5, (math.pi / 2) / 2.5
    x_tip = (1 - math.cos(kappa * s)) / kappa
    tube = Tube(robot)
    e_max = float(tube.max_inflation.max())
    post = np.array([[s, kappa, 0.0]])
    for gap in (0.1, 0.02, 0.005):
        face = x_tip + 0.05 + gap  # box face normal to x, far side out of reach
        ch = TrunkChecker(robot, [ob("wall", "box", [0.2, 1.0, 2.0], [face + 0.1, 0.0, 0.0])])
        r = ch.check(post)
        # the ball-swept tube is exactly `gap` away; the capsule model may only be closer, by at most its inflation
        assert gap - e_max - 2e-5 <= r.min_clearance <= gap
        assert not r.in_collision and ch.is_valid(*post.T)
    ch = TrunkChecker(robot, [ob("wall", "box", [0.2, 1.0, 2.0], [x_tip + 0.05 - 0.002 + 0.1, 0.0, 0.0])])
    assert ch.check(post).in_collision and not ch.is_valid(*post.T)
    # bending the other way (φ = π) moves away from the wall
    assert ch.is_valid(np.array([s]), np.array([kappa]), np.array([math.pi]))


def test_mesh_and_primitive_give_the_same_verdict(octarm):
    rng = np.random.default_rng(3)
    R = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
    q = quaternion_from_rotation(R)
    box = trimesh.creation.box(extents=[0.25, 0.15, 0.3])
    prim = TrunkChecker(octarm, [ob("b", "box", [0.25, 0.15, 0.3], [0.3, 0.1, 0.7], q)])
    mesh = TrunkChecker(octarm, [ob("b", "mesh", [1, 1, 1], [0.3, 0.1, 0.7], q, box)])
    S, Kp, P = random_postures(octarm, 400, rng)
    v_prim, v_mesh = prim.is_valid_many(S, Kp, P), mesh.is_valid_many(S, Kp, P)
    assert 0.1 < v_prim.mean() < 0.95  # both verdicts occur
    np.testing.assert_array_equal(v_prim, v_mesh)
    for i in np.nonzero(v_prim)[0][:20]:
        post = np.stack([S[i], Kp[i], P[i]], -1)
        assert mesh.check(post).min_clearance == pytest.approx(prim.check(post).min_clearance, abs=1e-5)


def test_trunk_inside_a_watertight_mesh_is_in_collision(octarm):
    big = trimesh.creation.box(extents=[4, 4, 4])
    ch = TrunkChecker(octarm, [ob("hall", "mesh", [1, 1, 1], [0.0, 0.0, 0.5], IDENTITY, big)])
    post = straight(octarm)
    assert ch.buried.tolist() == [True]
    assert not ch.is_valid(*post.T)
    r = ch.check(post)
    assert r.in_collision and r.nearest_obstacle == "hall" and r.min_clearance < 0


def random_postures(robot, n, rng, kappa_scale=1.0):
    lo = np.array([x.s_min for x in robot.sections])
    hi = np.array([x.s_max for x in robot.sections])
    km = np.array([x.kappa_max for x in robot.sections])
    return (rng.uniform(lo, hi, (n, robot.n)), rng.uniform(0, km * kappa_scale, (n, robot.n)),
            rng.uniform(-math.pi, math.pi, (n, robot.n)))


def _point_distance(shape, dims, pos, R, pts):
    """Exact distance from points to a primitive (negative inside for sphere only: clipped at 0 for all)."""
    local = (pts - pos) @ R
    if shape == "sphere":
        return np.linalg.norm(local, axis=-1) - dims[0]
    if shape == "box":
        q = np.abs(local) - np.asarray(dims) / 2
        return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0)
    r, h = dims
    if shape == "capsule":
        z = np.clip(local[:, 2], -h / 2, h / 2)
        return np.linalg.norm(local - np.c_[np.zeros_like(z), np.zeros_like(z), z], axis=-1) - r
    rho = np.hypot(local[:, 0], local[:, 1])
    d = np.c_[rho - r, np.abs(local[:, 2]) - h / 2]
    return np.linalg.norm(np.maximum(d, 0), axis=-1) + np.minimum(d.max(axis=-1), 0)


def test_conservative_against_dense_backbone_samples(octarm):
    rng = np.random.default_rng(11)
    obstacles = []
    for i in range(12):
        rr, ang, z = rng.uniform(0.25, 0.8), rng.uniform(-math.pi, math.pi), rng.uniform(0.2, 1.1)
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        shape = ["box", "sphere", "cylinder", "capsule"][i % 4]
        dims = {"box": rng.uniform(0.05, 0.25, 3), "sphere": [rng.uniform(0.04, 0.12)],
                "cylinder": [rng.uniform(0.03, 0.08), rng.uniform(0.1, 0.4)],
                "capsule": [rng.uniform(0.03, 0.08), rng.uniform(0.1, 0.4)]}[shape]
        obstacles.append(ob(f"{shape}{i}", shape, dims, [rr * math.cos(ang), rr * math.sin(ang), z], q))
    ch = TrunkChecker(octarm, obstacles)
    S, Kp, P = random_postures(octarm, 300, rng)
    valid = ch.is_valid_many(S, Kp, P)
    touching = 0
    for b in range(len(S)):
        secs = [K.Section(*x) for x in zip(S[b], Kp[b], P[b], strict=True)]
        f = K.forward(secs, octarm.dead_lengths, points_per_section=200)
        radius = octarm.radii[f.backbone_section]
        true_min = min(float(np.min(_point_distance(o.shape, o.dims, o.position, o.rotation, f.backbone) - radius))
                       for o in obstacles)
        if true_min < 0:
            touching += 1
            assert not valid[b], f"posture {b} touches an obstacle by {-true_min:.4f} m but was reported free"
        if b % 10 == 0:  # the clearance is conservative too: never larger than the sampled one
            assert ch.check(np.stack([S[b], Kp[b], P[b]], -1)).min_clearance <= true_min
    assert touching > 30  # the test exercised contacts


def test_capsules_contain_the_backbone(octarm):
    rng = np.random.default_rng(5)
    S, Kp, P = random_postures(octarm, 50, rng)
    caps = Tube(octarm).capsules(S, Kp, P)
    for b in range(50):
        f = K.forward([K.Section(*x) for x in zip(S[b], Kp[b], P[b], strict=True)], octarm.dead_lengths, 100)
        p0, p1 = caps.start[b], caps.end[b]
        d = p1 - p0
        t = np.clip(np.einsum("ncj,cj->nc", f.backbone[:, None] - p0, d) / np.maximum((d * d).sum(-1), 1e-300), 0, 1)
        dist = np.linalg.norm(f.backbone[:, None] - (p0 + t[..., None] * d), axis=-1)  # (points, capsules)
        inflation = caps.radius[b] - octarm.radii[caps.section]
        assert np.all(np.min(dist - inflation, axis=1) <= 1e-12)  # every sample lies in some capsule's core
        np.testing.assert_allclose(p1[-1], f.tip, atol=1e-12)
    assert caps.start.shape == (50, Tube(octarm).size, 3)


def test_self_collision_of_a_curled_trunk():
    sec = SectionSpec("s", 0.2, 0.35, 6.0, 0.03, 0.0)
    robot = Robot("curl", (sec,) * 4)
    ch = TrunkChecker(robot, [])
    curled = np.array([[0.3, 5.5, 0.0]] * 4)  # 6.6 rad of turning in one plane: the tip comes back past the base
    assert ch.check(curled).self_collision and not ch.is_valid(*curled.T)
    assert ch.check(np.array([[0.3, 0.0, 0.0]] * 4)) .valid
    half = np.array([[0.3, 2.6, 0.0]] * 4)  # 3.1 rad: a C curve, no part close to another
    assert not ch.check(half).self_collision and ch.is_valid(*half.T)
    rng = np.random.default_rng(2)  # planar curls of 4.8 … 7.2 rad: some touch themselves, some do not
    S = rng.uniform(0.2, 0.35, (300, 4))
    Kp = rng.uniform(4.0, 6.0, (300, 4))
    P = np.zeros((300, 4))
    many = ch.is_valid_many(S, Kp, P)
    np.testing.assert_array_equal(many, [ch.check(np.stack([S[b], Kp[b], P[b]], -1)).valid for b in range(300)])
    assert 0.05 < many.mean() < 0.95


def test_fast_path_agrees_with_managers_including_meshes(octarm):
    rng = np.random.default_rng(7)
    torus = trimesh.creation.torus(major_radius=0.3, minor_radius=0.04)
    obstacles = [ob("ring", "mesh", [1, 1, 1], [0, 0, 0.7], IDENTITY, torus),
                 ob("ball", "sphere", [0.1], [0.35, 0.0, 0.5]),
                 ob("can", "cylinder", [0.05, 0.3], [-0.3, 0.2, 0.8]),
                 ob("bar", "capsule", [0.03, 0.5], [0.0, -0.4, 0.6], [0.7071068, 0, 0, 0.7071068]),
                 ob("crate", "box", [0.2, 0.2, 0.2], [0.2, 0.4, 1.0])]
    ch = TrunkChecker(octarm, obstacles)
    S, Kp, P = random_postures(octarm, 400, rng)
    fast = ch.is_valid_many(S, Kp, P)
    full = [ch.check(np.stack([S[b], Kp[b], P[b]], -1)) for b in range(400)]
    np.testing.assert_array_equal(fast, [r.valid for r in full])
    assert 0.1 < fast.mean() < 0.9
    for r in full:
        assert (r.min_clearance <= 0) == r.in_collision
        assert r.nearest_obstacle in {o.name for o in obstacles}
        assert r.section in (1, 2, 3)
    single = np.array([ch.is_valid(S[b], Kp[b], P[b]) for b in range(50)])
    np.testing.assert_array_equal(single, fast[:50])


def test_limits_and_inputs(octarm):
    ch = TrunkChecker(octarm, [])
    post = straight(octarm)
    r = ch.check(post)
    assert r.valid and r.min_clearance == math.inf and r.nearest_obstacle is None
    assert r.as_dict()["min_clearance"] is None
    long = post.copy()
    long[0, 0] = 0.46
    bent = post.copy()
    bent[2, 1] = 7.5
    assert not ch.check(long).within_limits and not ch.is_valid(*long.T)
    assert not ch.check(bent).within_limits
    assert ch.check([K.Section(0.38, 0, 0), {"s": 0.35, "kappa": 0.0}, (0.33, 0.0, 0.0)]).valid
    with pytest.raises(ValueError, match="expected 3"):
        ch.check(post[:2])
    with pytest.raises(ValueError, match="finite"):
        ch.check([[0.38, 0, 0], [0.35, float("nan"), 0], [0.33, 0, 0]])
    with pytest.raises(ValueError, match=r"\(B, 3\)"):
        ch.is_valid_many(post, post, post[:, :2])


def test_mount_floor_does_not_count(octarm):
    floor = ob("floor", "box", [2.0, 2.0, 0.1], [0.0, 0.0, -0.05])  # top face at z = 0, where the trunk is mounted
    ch = TrunkChecker(octarm, [floor])
    assert ch.mount_obstacles.tolist() == [True]
    post = straight(octarm)
    assert ch.is_valid(*post.T) and not ch.check(post).in_collision
    # bent down to the floor: section 1 curls by ~2 rad, section 2 and 3 point downwards
    down = np.array([[0.45, 4.5, 0.0], [0.42, 5.5, 0.0], [0.40, 3.0, 0.0]])
    f = K.forward([K.Section(*x) for x in down], octarm.dead_lengths)
    assert f.backbone[:, 2].min() < 0  # the backbone itself goes through the floor
    assert not ch.is_valid(*down.T) and ch.check(down).in_collision


def test_capsule_counts_follow_the_chord_bound():
    for radius, kmax, smax in [(0.05, 4.0, 0.6), (0.03, 8.0, 0.3), (0.1, 1.0, 2.0)]:
        robot = Robot("r", (SectionSpec("s", 0.1, smax, kmax, radius),), ActuatorSpec((0, 120, 240), (radius / 2,),
                                                                                      (0, 1), 1, 1))
        tube = Tube(robot)
        m = tube.counts[0]
        sag = [(1 - math.cos(kmax * smax / (2 * k))) / kmax for k in (max(m - 1, 1), m)]
        assert sag[1] <= 0.1 * radius + 1e-12 and (m == 1 or sag[0] > 0.1 * radius)


def test_clearance_search_equals_manager_distance(octarm):
    rng = np.random.default_rng(12)
    torus = trimesh.creation.torus(major_radius=0.32, minor_radius=0.04)
    obstacles = [ob("ring", "mesh", [1, 1, 1], [0, 0, 0.7], IDENTITY, torus),
                 ob("ball", "sphere", [0.1], [0.4, 0, 0.5]),
                 ob("crate", "box", [0.2, 0.3, 0.2], [-0.3, 0.3, 1.0], [0.2, 0.1, 0.0, 0.9746794])]
    ch = TrunkChecker(octarm, obstacles)
    S, Kp, P = random_postures(octarm, 120, rng)
    compared = 0
    for b in range(120):
        r = ch.check(np.stack([S[b], Kp[b], P[b]], -1))
        if r.in_collision:
            continue
        # the coarse tube's distance from the managers' traversal (the trunk manager holds this posture)
        d, j, _ = ch._nearest_by_managers()
        assert ch._nearest(ch.tube.capsules(S[b][None], Kp[b][None], P[b][None]))[0] == pytest.approx(d, abs=1e-12)
        # the reported clearance is the fine tube's: every fine capsule against every obstacle, by brute force
        fine = ch.fine.capsules(S[b][None], Kp[b][None], P[b][None])
        brute = min((fcl.distance(ch._place(fine, 0, c, fine=True), ch._ob_obj[k], fcl.DistanceRequest(),
                                  fcl.DistanceResult()), k)
                    for c in range(ch.fine.size) for k in range(len(obstacles)) if not ch._fine_exempt[c, k])
        assert r.min_clearance == pytest.approx(brute[0], abs=1e-12) and r.nearest_obstacle == obstacles[brute[1]].name
        # the fine tube lies in the coarse one dilated by its chord error, the coarse one within twice its own
        assert d - ch.fine.max_inflation.max() - 1e-9 <= r.min_clearance <= d + 2 * ch.tube.max_inflation.max() + 1e-4
        compared += 1
    assert compared > 20


def test_conservative_for_meshes_against_trimesh_distances(octarm):
    from trimesh.proximity import ProximityQuery

    rng = np.random.default_rng(21)
    torus = trimesh.creation.torus(major_radius=0.3, minor_radius=0.05, major_sections=40, minor_sections=16)
    blob = trimesh.creation.icosphere(subdivisions=2, radius=0.12)
    obstacles = [ob("ring", "mesh", [1, 1, 1], [0.05, 0.0, 0.75], [0.2588190, 0, 0, 0.9659258], torus),
                 ob("blob", "mesh", [1, 1, 1], [0.3, 0.2, 0.5], IDENTITY, blob)]
    queries = [ProximityQuery(o.world_mesh()) for o in obstacles]
    ch = TrunkChecker(octarm, obstacles)
    S, Kp, P = random_postures(octarm, 60, rng)
    valid = ch.is_valid_many(S, Kp, P)
    touching = 0
    for b in range(len(S)):
        f = K.forward([K.Section(*x) for x in zip(S[b], Kp[b], P[b], strict=True)], octarm.dead_lengths, 80)
        radius = octarm.radii[f.backbone_section]
        true_min = min(float(np.min(-q.signed_distance(f.backbone) - radius)) for q in queries)  # trimesh: + inside
        if true_min < 0:
            touching += 1
            assert not valid[b]
        elif valid[b]:
            assert ch.check(np.stack([S[b], Kp[b], P[b]], -1)).min_clearance <= true_min
    assert touching >= 10


def test_min_clearance_of_many_postures_equals_the_smallest_single_clearance(octarm):
    """The bounded search over postures (result metrics) finds exactly what querying every posture finds."""
    rng = np.random.default_rng(21)
    torus = trimesh.creation.torus(major_radius=0.32, minor_radius=0.04)
    obstacles = [ob("ring", "mesh", [1, 1, 1], [0, 0, 0.7], IDENTITY, torus),
                 ob("ball", "sphere", [0.1], [0.4, 0, 0.5]),
                 ob("crate", "box", [0.2, 0.3, 0.2], [-0.3, 0.3, 1.0], [0.2, 0.1, 0.0, 0.9746794])]
    ch = TrunkChecker(octarm, obstacles)
    S, Kp, P = random_postures(octarm, 200, rng)
    single = np.array([ch.clearance(S[b], Kp[b], P[b]) for b in range(200)])
    free = single > 0
    assert free.sum() > 20 and (~free).sum() > 0  # both kinds in the sample
    for rows in (np.nonzero(free)[0], np.arange(200), np.nonzero(free)[0][:1]):
        assert ch.min_clearance(S[rows], Kp[rows], P[rows]) == single[rows].min()
    # a contact between the anchors (every stride-th posture and the last), all of them free: found by the bounds
    between = np.r_[np.nonzero(free)[0][:1], np.nonzero(~free)[0][:1], np.nonzero(free)[0][1:20]]
    assert ch.min_clearance(S[between], Kp[between], P[between]) == single[between].min() <= 0
    valid = np.nonzero(ch.is_valid_many(S, Kp, P))[0]  # checked already: no contact test again
    assert len(valid) > 20 and ch.min_clearance(S[valid], Kp[valid], P[valid], valid=True) == single[valid].min()
    # primitives only: the all-postures search without patch bounds, and the anchors' way (contacts)
    prim = TrunkChecker(octarm, obstacles[1:])
    single = np.array([prim.clearance(S[b], Kp[b], P[b]) for b in range(200)])
    free = single > 0
    assert free.sum() > 20 and (~free).sum() > 0
    for rows in (np.nonzero(free)[0], np.arange(200), np.nonzero(free)[0][:1]):
        assert prim.min_clearance(S[rows], Kp[rows], P[rows]) == single[rows].min()
    between = np.r_[np.nonzero(free)[0][:1], np.nonzero(~free)[0][:1], np.nonzero(free)[0][1:20]]
    assert prim.min_clearance(S[between], Kp[between], P[between]) == single[between].min() <= 0
    assert TrunkChecker(octarm, []).min_clearance(S, Kp, P) == math.inf
    assert ch.min_clearance(S[:0], Kp[:0], P[:0]) == math.inf


def test_mesh_patch_bounds_never_exceed_the_distance_and_beat_the_box(octarm):
    """The patch-sphere bounds that prune the path clearance search are below every capsule's fcl
    distance to the mesh, and positive for capsules inside the mesh's AABB (where the box bound is 0)."""
    rng = np.random.default_rng(5)
    torus = trimesh.creation.torus(major_radius=0.32, minor_radius=0.04)
    ch = TrunkChecker(octarm, [ob("ring", "mesh", [1, 1, 1], [0.02, 0, 0.7], [0.2588190, 0, 0, 0.9659258], torus)])
    S, Kp, P = random_postures(octarm, 40, rng)
    caps = ch.fine.capsules_flat(S, Kp, P)
    centres, radii = ch._patches[0]
    bound = ch._patch_bounds(caps, 0, centres, radii)
    tighter = 0
    for b in range(len(S)):
        for f in range(ch.fine.size):
            obj = ch._place(caps, b, f, fine=True)
            d = fcl.distance(obj, ch._ob_obj[0], fcl.DistanceRequest(), fcl.DistanceResult())
            if d > 0:
                assert bound[b, f] <= d
                inside = np.all(caps.start[b, f] > ch._ob_lo[0]) and np.all(caps.start[b, f] < ch._ob_hi[0])
                tighter += bool(inside and bound[b, f] > 0.01)
    assert tighter > 20


def test_grouped_self_prefilter_finds_the_same_pairs():
    """The group pre-filter of long tubes skips only pairs the plain sphere test would also skip."""
    from trunkplan import locations
    from trunkplan.planner import _kernels
    from trunkplan.planner.scene import load_scene

    robot = load_scene(locations.scene_file("fig7-paper-units")).robot  # 85 capsules
    ch = TrunkChecker(robot, [])
    assert ch._grouped and ch._n_groups > 2
    rng = np.random.default_rng(5)
    S, Kp, P = random_postures(robot, 300, rng, kappa_scale=1.0)
    caps = ch.tube.capsules_flat(*(np.ascontiguousarray(v) for v in (S, Kp, P)))
    rows = np.arange(300, dtype=np.int64)
    plain = _kernels.self_candidates(caps.start, caps.end, caps.radius, caps.length, ch._pi, ch._pj, rows)
    grouped = ch._self_candidates(caps, rows)
    assert len(plain) > 0
    assert sorted(map(tuple, plain.tolist())) == sorted(map(tuple, grouped.tolist()))
    # and the verdicts: the fast path against one full check a posture
    fast = ch.is_valid_many(S, Kp, P)
    slow = np.array([ch.check(np.stack([S[b], Kp[b], P[b]], -1)).valid for b in range(300)])
    np.testing.assert_array_equal(fast, slow)
    assert (~fast).any()


def test_mesh_patch_prefilter_keeps_every_contact_and_drops_far_pairs(octarm):
    """The fast path's patch-sphere pre-filter of mesh pairs: the verdicts equal fcl's on every
    AABB candidate pair (no contact is lost), while pairs of a trunk inside a ring's AABB are
    dropped before fcl (here 40 %); a moved mesh's spheres move with it."""
    from trunkplan.planner import kernels

    rng = np.random.default_rng(8)
    torus = trimesh.creation.torus(major_radius=0.3, minor_radius=0.05)
    ch = TrunkChecker(octarm, [ob("ring", "mesh", [1, 1, 1], [0.0, 0.0, 0.75], IDENTITY, torus)])
    S, Kp, P = random_postures(octarm, 300, rng, kappa_scale=0.6)
    for at in ([0.0, 0.0, 0.75], [0.1, -0.05, 0.6]):
        ch.move_obstacle(0, at)
        caps = ch.tube.capsules_flat(S, Kp, P)
        rows = np.arange(len(S))
        every = kernels.obstacle_candidates(caps.start, caps.end, caps.radius, ch._ob_lo, ch._ob_hi, ch._ob_centre,
                                            ch._ob_bound, ch._checked, rows)
        kept = ch._obstacle_candidates(caps, rows)
        assert len(kept) < 0.8 * len(every)  # pairs inside the ring's AABB far from its surface are dropped
        touching = np.ones(len(S), dtype=bool)
        ch._narrow_obstacles(caps, every, touching)  # fcl on every candidate pair: the reference
        assert (~touching).sum() >= 10 and touching.sum() >= 10
        np.testing.assert_array_equal(ch.is_valid_many(S, Kp, P), touching & ch.within_limits_many(S, Kp))


def test_mesh_distance_by_patches_equals_the_whole_mesh(octarm):
    """A mesh distance measured patch by patch (small fcl meshes, in the order of their sphere gaps)
    is the whole mesh's fcl distance; with a cutoff it is exact below the cutoff and otherwise a
    lower bound no smaller than the cutoff."""
    rng = np.random.default_rng(9)
    torus = trimesh.creation.torus(major_radius=0.32, minor_radius=0.04)
    ch = TrunkChecker(octarm, [ob("ring", "mesh", [1, 1, 1], [0.02, 0, 0.7], [0.2588190, 0, 0, 0.9659258], torus)])
    assert len(ch._chunks[0]) > 10
    S, Kp, P = random_postures(octarm, 30, rng)
    caps = ch.fine.capsules_flat(S, Kp, P)
    req = fcl.DistanceRequest()
    below = above = 0
    for b in range(len(S)):
        for f in range(0, ch.fine.size, 3):
            obj = ch._place(caps, b, f, fine=True)
            whole = fcl.distance(obj, ch._ob_obj[0], req, fcl.DistanceResult())
            if whole <= 0:
                continue
            assert ch._distance(obj, 0, caps, b, f, math.inf, req) == pytest.approx(whole, abs=1e-12)
            kind = _distance_with_cutoff(ch, obj, 0, caps, b, f, whole, float(rng.uniform(0.0, 0.3)), req, 1e-12)
            below += kind == "below"
            above += kind != "below"
    assert below > 20 and above > 20


def _distance_with_cutoff(ch, obj, j, caps, b, f, exact, cutoff, req, tol) -> str:
    """Check ``ch._distance`` of a placed capsule to obstacle j with a cutoff against fcl's
    ``exact`` distance: within ``tol`` of it below the cutoff ("below"), else a lower bound no
    smaller than the cutoff, "exact" when it is fcl's distance all the same, "bound" when not."""
    got = ch._distance(obj, j, caps, b, f, cutoff, req)
    assert got <= exact + 1e-12
    if got < cutoff:
        assert abs(got - exact) <= tol
        return "below"
    assert got >= cutoff
    return "exact" if got == exact else "bound"


def test_all_valid_answers_as_the_batch_check_does(octarm):
    """all_valid (motion checks: stops at the first invalid posture, coarse to fine) is
    is_valid_many(...).all() on batches with obstacle contacts, self-contacts, limit breaks and none."""
    from trunkplan.planner.collision import _bisection_order

    for B in (1, 2, 7, 64, 100):
        assert sorted(_bisection_order(B).tolist()) == list(range(B))
    rng = np.random.default_rng(14)
    torus = trimesh.creation.torus(major_radius=0.32, minor_radius=0.04)
    ch = TrunkChecker(octarm, [ob("ring", "mesh", [1, 1, 1], [0, 0, 0.7], IDENTITY, torus),
                               ob("ball", "sphere", [0.1], [0.4, 0, 0.5])])
    S, Kp, P = random_postures(octarm, 3000, rng, kappa_scale=1.4)
    valid = ch.is_valid_many(S, Kp, P)
    within = ch.within_limits_many(S, Kp)
    good, bad = np.nonzero(valid)[0], np.nonzero(~valid)[0]
    assert len(good) > 50 and (~within).any() and (within & ~valid).any()
    kinds = {"valid": 0, "invalid": 0}
    for _ in range(300):  # valid postures, half the time with one invalid one somewhere among them
        rows = rng.choice(good, int(rng.integers(1, 24)))
        if rng.random() < 0.5:
            rows = np.insert(rows, int(rng.integers(0, len(rows) + 1)), rng.choice(bad))
        want = bool(valid[rows].all())
        assert ch.all_valid(S[rows], Kp[rows], P[rows]) is want
        kinds["valid" if want else "invalid"] += 1
    assert min(kinds.values()) > 100
    ok = np.nonzero(valid)[0][:40]
    assert ch.all_valid(S[ok], Kp[ok], P[ok]) and ch.all_valid(S[:0], Kp[:0], P[:0])


def test_octree_distance_with_voxel_bounds_is_fcls_below_the_cutoff():
    """An octree chunk's distance behind its voxel-sphere bound: fcl's distance when below the
    cutoff, otherwise a lower bound no smaller than the cutoff (shelf-scan's point cloud)."""
    from trunkplan import locations
    from trunkplan.planner.checkers import checker_for
    from trunkplan.planner.scene import load_scene

    scene = load_scene(locations.scene_file("shelf-scan"))
    ch = checker_for(scene)
    octs = [j for j, o in enumerate(ch.obstacles) if o.shape == "octree"]
    assert octs and all(len(ch._voxels[j][0]) for j in octs)
    rng = np.random.default_rng(10)
    S, Kp, P = random_postures(scene.robot, 20, rng)
    caps = ch.fine.capsules_flat(S, Kp, P)
    req = fcl.DistanceRequest()
    below = skipped = 0
    for b in range(len(S)):
        for f in range(0, ch.fine.size, 7):
            obj = ch._place(caps, b, f, fine=True)
            for j in octs[::5]:
                exact = fcl.distance(obj, ch._ob_obj[j], req, fcl.DistanceResult())
                if exact <= 0:
                    continue
                kind = _distance_with_cutoff(ch, obj, j, caps, b, f, exact, float(rng.uniform(0.0, 0.4)), req, 0.0)
                below += kind == "below"
                skipped += kind == "bound"
    assert below > 10 and skipped > 10


def test_a_section_of_a_vanishing_curvature_limit_is_one_capsule():
    """max_curvature 1e-300: 1 − κ·tol rounds to 1 and acos to 0 (a ZeroDivisionError before); the
    chord's sagitta, κ s²/8, is nothing, so one capsule. Near it the count is unchanged."""
    from trunkplan.planner.tube import capsules_for_section

    assert capsules_for_section(0.3, 1e-300, 0.02) == 1
    assert capsules_for_section(0.3, 5e-324, 0.02) == 1
    assert capsules_for_section(0.3, 1e-12, 0.02) == 1
    assert capsules_for_section(0.4, 4.5, 0.055) == capsules_for_section(0.4, 4.5 * (1 + 1e-15), 0.055)
