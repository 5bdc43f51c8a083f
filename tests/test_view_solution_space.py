"""The solution-space sampler agrees with the validity function and with the scalar solver."""

import math

import numpy as np
import pytest
from tests.view_helpers import BENT, scene
from trunkplan.kinematics import forward, r1_bounds, solve
from trunkplan.planner.collision import TrunkChecker
from trunkplan.viewer.operator import Operator
from trunkplan.viewer.solution_space import (
    COLLISION,
    LIMITS,
    NO_IK,
    VALID,
    sample_solution_space,
    slice_positions,
)


@pytest.fixture(scope="module")
def sampled(tmp_path_factory):
    sc = scene(tmp_path_factory.mktemp("space"))
    checker = TrunkChecker(sc.robot, sc.obstacles)
    op = Operator(sc.robot, BENT)
    space = sample_solution_space(sc.robot, checker, op.tip, op.links, u=[0.05, 0.5, 0.95], angles=14,
                                  show_progress=False)
    return sc, checker, op, space


def test_every_sample_agrees_with_the_full_checker(sampled):
    sc, checker, _, space = sampled
    k, a, b = space.status.shape
    assert (k, a, b) == (3, 14, 14)
    seen = set()
    for idx in np.ndindex(k, a, b):
        cls = int(space.status[idx])
        seen.add(cls)
        secs = space.sections[idx]
        if cls == NO_IK:
            assert np.all(np.isnan(secs))
            continue
        # the broadphase check path of the collision module (not the batch fast path the sampler uses)
        res = checker.check(secs)
        assert res.valid == (cls == VALID), (idx, res)
        assert res.within_limits == (cls != LIMITS), (idx, res)
        if cls == VALID:
            assert space.clearance[idx] == pytest.approx(res.min_clearance, abs=1e-9)
        else:
            assert math.isnan(space.clearance[idx])
    # this tip goal has collision-free postures, colliding ones, and ones out of limits
    assert {VALID, COLLISION, LIMITS} <= seen
    assert sum(space.fraction(c) for c in (NO_IK, LIMITS, COLLISION, VALID)) == pytest.approx(1.0)


def test_samples_reach_the_tip_with_the_sampled_redundancy(sampled):
    sc, _, op, space = sampled
    lo, hi = r1_bounds(op.tip, op.links)
    assert space.r1_bounds == pytest.approx((lo, hi))
    np.testing.assert_allclose(space.r1, lo + np.array([0.05, 0.5, 0.95]) * (hi - lo))
    rng = np.random.default_rng(7)
    for _ in range(25):
        k, i, j = (int(rng.integers(n)) for n in space.status.shape)
        if space.status[k, i, j] == NO_IK:
            continue
        secs = space.sections[k, i, j]
        fw = forward([tuple(r) for r in secs], sc.robot.dead_lengths)
        np.testing.assert_allclose(fw.tip, op.tip, atol=1e-9)
        assert np.linalg.norm(fw.boundaries[1]) == pytest.approx(space.r1[k], abs=1e-9)  # r1 = |p2|
        ref = solve(op.tip, op.links, space.r1[k], space.theta1[i], space.theta2[j], sc.robot.dead_lengths)
        np.testing.assert_allclose(secs, np.array(ref.sections), atol=1e-9)


def test_slices_and_errors(sampled):
    sc, checker, op, _ = sampled
    np.testing.assert_allclose(slice_positions(4), [0.125, 0.375, 0.625, 0.875])
    np.testing.assert_allclose(slice_positions(4, 0.3), [0.125, 0.3, 0.625, 0.875])
    with pytest.raises(ValueError, match=">= 1"):
        slice_positions(0)
    duo = type(sc.robot)("duo", sc.robot.sections[:2])
    with pytest.raises(ValueError, match="3-section trunk"):
        sample_solution_space(duo, checker, op.tip, op.links[:2])
