"""Analytic capsule-primitive signed distance: equal to fcl where fcl is sound, and finite
(and fast) where fcl's GJK/EPA loops forever."""

import math
import time

import fcl
import numpy as np
import pytest
from trunkplan.planner.scene import rotation_from_quaternion
from trunkplan.planner.signed_distance import capsule_signed_distance

SHAPES = {
    "sphere": ((0.08,), lambda d: fcl.Sphere(*d)),
    "box": ((0.2, 0.1, 0.3), lambda d: fcl.Box(*d)),
    "cylinder": ((0.05, 0.3), lambda d: fcl.Cylinder(*d)),
    "capsule": ((0.04, 0.2), lambda d: fcl.Capsule(*d)),
}


def _fcl_capsule(a, b, r):
    axis = (b - a) / np.linalg.norm(b - a)
    v = np.cross([0, 0, 1.0], axis)
    angle = math.acos(np.clip(axis[2], -1, 1))
    if np.linalg.norm(v) < 1e-12:
        R = np.eye(3) if axis[2] > 0 else np.diag([1.0, -1, -1])
    else:
        k = v / np.linalg.norm(v)
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
    return fcl.CollisionObject(fcl.Capsule(r, np.linalg.norm(b - a)), fcl.Transform(R, (a + b) / 2))


@pytest.mark.parametrize("shape", list(SHAPES))
def test_separated_pairs_match_fcl_distance(rng, shape):
    dims, make = SHAPES[shape]
    for _ in range(60):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = rotation_from_quaternion(q)
        pos = rng.uniform(-0.2, 0.2, 3)
        a = pos + rng.normal(size=3) * 0.4
        b = a + rng.normal(size=3) * 0.1
        r = 0.02
        mine = capsule_signed_distance(a, b, r, shape, dims, pos, R)
        if mine <= 1e-4:
            continue
        ob = fcl.CollisionObject(make(dims), fcl.Transform(R, pos))
        theirs = fcl.distance(_fcl_capsule(a, b, r), ob, fcl.DistanceRequest(), fcl.DistanceResult())
        # ours is the distance at an actual point of the segment, so an upper bound of the truth:
        # never above fcl's, and within fcl's own GJK tolerance of it (fcl overshoots on boxes)
        assert mine <= theirs + 1e-9
        assert mine == pytest.approx(theirs, abs=5e-5)


def test_known_penetrations():
    # capsule axis through a sphere's centre: depth = r_sphere + r_capsule
    d = capsule_signed_distance([0, 0, -1], [0, 0, 1], 0.05, "sphere", (0.1,), [0, 0, 0.2], np.eye(3))
    assert d == pytest.approx(-0.15)
    # segment grazing a box face from inside by 1 cm
    d = capsule_signed_distance([-1, 0, 0.09], [1, 0, 0.09], 0.0, "box", (0.2, 0.2, 0.2), [0, 0, 0], np.eye(3))
    assert d == pytest.approx(-0.01)


def test_the_pose_that_hangs_fcl_returns_at_once():
    """fcl.distance(..., enable_signed_distance=True) never returns for this pair (seen with python-fcl 0.7)."""
    q = np.array([-0.019940325830073175, -0.1661979534538037, 0.0, 0.9858907767463685])  # fcl's w-first, reordered
    R = rotation_from_quaternion(q / np.linalg.norm(q))
    centre = np.array([-0.3420191274945349, 0.01723885142435381, 0.5241396689917213])
    half = 0.5 * 0.0632381124230382 * R[:, 2]
    t0 = time.perf_counter()
    d = capsule_signed_distance(centre - half, centre + half, 0.046513035748251594, "sphere", (0.03,),
                                [-0.3316573711989502, 0.015995654426965985, 0.4942925052503572], np.eye(3))
    assert time.perf_counter() - t0 < 1.0  # fcl never returned; ours takes microseconds (a bound a busy machine keeps)
    assert math.isfinite(d) and d < -0.03


def test_checker_reports_depth_for_a_sphere_on_the_tube_axis():
    """The posture that froze the viewer: a sphere centred on the trunk's axis. Run in a
    subprocess so that a regression fails the test instead of hanging the suite."""
    import subprocess
    import sys

    code = """
import numpy as np
from trunkplan.formats import load_robot
from trunkplan.planner.scene import Obstacle
from trunkplan.planner.collision import TrunkChecker
robot = load_robot("octarm-vi")
ball = Obstacle("ball", "sphere", (0.03,), np.array([0.0, 0.0, 0.2]), np.array([0.0, 0.0, 0.0, 1.0]))
res = TrunkChecker(robot, [ball]).check([(0.375, 0.0, 0.0), (0.35, 0.0, 0.0), (0.33, 0.0, 0.0)])
print(res.in_collision, res.min_clearance, res.section)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    hit, depth, section = out.stdout.split()
    assert hit == "True" and section == "1"
    assert float(depth) == pytest.approx(-(0.03 + 0.055), abs=0.01)  # tube radius 5.5 cm plus its inflation
