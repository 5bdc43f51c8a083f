"""Geometry the viewer and renderer draw, and operator mode: exact facts and round trips."""

import math

import numpy as np
import pytest
from tests.view_helpers import BENT
from trunkplan.formats import load_robot
from trunkplan.kinematics import UnreachableError, forward, r1_bounds, solve
from trunkplan.viewer.geometry import posture_geometry, section_violations, straight_posture, tube_mesh
from trunkplan.viewer.operator import Operator


@pytest.fixture(scope="module")
def octarm():
    return load_robot("octarm-vi")


def test_posture_geometry_matches_forward_kinematics(octarm):
    g = posture_geometry(octarm, BENT, samples=9)
    fw = forward([tuple(r) for r in BENT], octarm.dead_lengths, 8)
    np.testing.assert_allclose(g.boundaries, fw.boundaries, atol=1e-12)
    np.testing.assert_allclose(g.bending_ends, fw.bending_ends, atol=1e-12)
    np.testing.assert_allclose(g.tip, fw.tip, atol=1e-12)
    # the same backbone as forward(): base, arc samples, dead-piece ends
    np.testing.assert_allclose(g.backbone, fw.backbone, atol=1e-12)
    # each section starts where the previous one ends, and each frame's z axis is the arc tangent
    for a, b in zip(g.curves[:-1], g.curves[1:], strict=True):
        np.testing.assert_allclose(a.points[-1], b.points[0], atol=1e-12)
    for c in g.curves:
        d = np.diff(c.points, axis=0)
        chord_dir = d / np.linalg.norm(d, axis=1, keepdims=True)
        mid_tangent = 0.5 * (c.frames[:-1, :, 2] + c.frames[1:, :, 2])
        mid_tangent /= np.linalg.norm(mid_tangent, axis=1, keepdims=True)
        # on a circular arc the chord between samples is parallel to the mean of the end tangents
        np.testing.assert_allclose(chord_dir, mid_tangent, atol=1e-9)


def test_tube_rings_lie_at_the_radius_around_the_backbone(octarm):
    g = posture_geometry(octarm, BENT, samples=7)
    for c in g.curves:
        v, f = tube_mesh(c, around=10, caps=True)
        rings = v[:-2].reshape(len(c.points), 10, 3)
        off = rings - c.points[:, None, :]
        np.testing.assert_allclose(np.linalg.norm(off, axis=-1), c.radius, rtol=1e-12)
        # rings are perpendicular to the tangent
        np.testing.assert_allclose(np.einsum("mkj,mj->mk", off, c.frames[:, :, 2]), 0.0, atol=1e-12)
        assert f.min() >= 0 and f.max() < len(v)
        # closed surface: every edge is shared by exactly two faces
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        assert np.all(counts == 2)


def test_straight_posture_is_mid_range_and_within_limits(octarm):
    secs = straight_posture(octarm)
    assert not any(section_violations(octarm, secs))
    g = posture_geometry(octarm, secs)
    expected = sum(s.s for s in secs) + octarm.dead_lengths.sum()
    np.testing.assert_allclose(g.tip, [0, 0, expected], atol=1e-12)
    bad = [(0.2, 0.0, 0.0), (0.35, 9.0, 0.0), (0.3, 0.0, 0.0)]  # s below s_min, κ above κ_max, ok
    assert section_violations(octarm, bad) == [True, True, False]


@pytest.mark.parametrize("name", ["octarm-vi", "duo-trunk", "quad-trunk"])
def test_operator_round_trips_and_holds_the_tip(name):
    robot = load_robot(name)
    start = np.array([[0.4, 1.0, 0.3], [0.35, 1.5, 2.0], [0.3, 2.0, -1.0], [0.25, 1.0, 1.0]][: robot.n])
    op = Operator(robot, start)
    np.testing.assert_allclose(op.tip, forward([tuple(r) for r in start], robot.dead_lengths).tip, atol=1e-12)
    op.set_redundancy()  # the redundancy read back reproduces the posture
    np.testing.assert_allclose(np.array(op.sections), start, atol=1e-9)
    tip = op.tip.copy()
    op.set_redundancy(u=np.full(robot.n - 2, 0.3), dihedrals=op.dihedrals + 0.4)
    fw = forward(op.sections, robot.dead_lengths)
    np.testing.assert_allclose(fw.tip, tip, atol=1e-12)  # self-motion: the tip stays
    np.testing.assert_allclose(np.linalg.norm(np.diff(np.vstack([np.zeros(3), fw.boundaries]), axis=0), axis=1),
                               op.links, atol=1e-12)  # and so do the links
    new_tip = tip + [-0.03, 0.02, -0.04]
    op.set_tip(new_tip)
    np.testing.assert_allclose(forward(op.sections, robot.dead_lengths).tip, new_tip, atol=1e-12)


def test_operator_reads_a_stretched_trunk_as_mid_slider_and_keeps_it(octarm):
    # straight sections: the chain is stretched, every radius interval has collapsed to a point
    op = Operator(octarm, straight_posture(octarm))
    assert op.u.tolist() == [0.5] * (octarm.n - 2)  # the one rule of kinematics.normalized_from_radii
    lo, hi = op.radius_bounds()[0]
    assert hi - lo <= 1e-12
    op.set_redundancy()  # and the posture it reads back is the one it holds
    np.testing.assert_allclose(forward(op.sections, octarm.dead_lengths).tip, op.tip, atol=1e-12)
    assert all(sec.kappa <= 1e-9 for sec in op.sections)


def test_operator_r1_is_normalized_to_eq4(octarm):
    op = Operator(octarm, BENT)
    lo, hi = r1_bounds(op.tip, op.links)
    assert op.radius_bounds()[0] == pytest.approx((lo, hi))
    for u in (0.0, 0.25, 1.0):
        op.set_redundancy(u=[u], dihedrals=[0.7, -0.4])
        assert op.radii[0] == pytest.approx(lo + u * (hi - lo))
        assert np.linalg.norm(op.endpoints[1]) == pytest.approx(op.radii[0], abs=1e-12)  # r1 = |p2|
        # the same posture as the paper's solver called directly with the un-normalized r1
        ref = solve(op.tip, op.links, op.radii[0], 0.7, -0.4, octarm.dead_lengths)
        np.testing.assert_allclose(np.array(op.sections), np.array(ref.sections), atol=1e-12)


def test_operator_rejects_unreachable_tip_and_keeps_its_state(octarm):
    op = Operator(octarm, BENT)
    before = np.array(op.sections)
    with pytest.raises(UnreachableError, match="out of reach"):
        op.set_tip([0.0, 0.0, 5.0])
    np.testing.assert_array_equal(np.array(op.sections), before)
    with pytest.raises(ValueError, match="two or more sections"):
        Operator(type(octarm)("one", octarm.sections[:1]), [(0.4, 0.0, 0.0)])
    assert math.isfinite(op.dihedrals[0])
