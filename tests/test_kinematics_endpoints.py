import math

import numpy as np
import pytest
from trunkplan.kinematics import (
    RedundancyOutOfBounds,
    UnreachableError,
    chain_endpoints_from_redundancy,
    chain_radius_bounds,
    chain_redundancy_from_endpoints,
    endpoints_from_redundancy,
    r1_bounds,
    redundancy_from_endpoints,
)

FIG7 = dict(tip=[1.0, 1.0, 1.0], links=[5.0, 4.0, 3.0], theta1=2 * math.pi / 3, theta2=0.0)


def assert_constraints(ends, tip, links, r1=None, atol=1e-9):
    p = np.vstack([np.zeros(3), ends])
    assert np.allclose(ends[-1], tip, atol=atol)
    assert np.allclose(np.linalg.norm(np.diff(p, axis=0), axis=1), links, atol=atol)
    if r1 is not None:
        assert np.linalg.norm(ends[1]) == pytest.approx(r1, abs=atol)


def test_eq4_bounds_fig7():
    lo, hi = r1_bounds(FIG7["tip"], FIG7["links"])
    r2 = math.sqrt(3)
    assert lo == pytest.approx(max(abs(r2 - 3), 1.0))
    assert hi == pytest.approx(min(r2 + 3, 9.0))


def test_fig7_constraints_across_whole_r1_range():
    lo, hi = r1_bounds(FIG7["tip"], FIG7["links"])
    for r1 in np.linspace(lo, hi, 101):
        ends = endpoints_from_redundancy(FIG7["tip"], FIG7["links"], r1, FIG7["theta1"], FIG7["theta2"])
        assert_constraints(ends, FIG7["tip"], FIG7["links"], r1)
        assert np.all(np.isfinite(ends))


def test_printed_gamma2_violates_l1_for_unequal_links():
    """The paper's printed γ2 = acos((r1² + l2² − l1²)/(2 r1 l2)) is the angle at p2:
    used with d2 = l1 cos γ2 it misses |p1| = l1. The corrected angle at O satisfies it."""
    l1, l2, r1 = 5.0, 4.0, 3.0
    printed = math.acos((r1**2 + l2**2 - l1**2) / (2 * r1 * l2))
    p1 = np.array([0, l1 * math.sin(printed), l1 * math.cos(printed)])
    p2 = np.array([0, 0, r1])
    assert abs(np.linalg.norm(p1 - p2) - l2) > 0.5
    corrected = math.acos((r1**2 + l1**2 - l2**2) / (2 * r1 * l1))
    p1 = np.array([0, l1 * math.sin(corrected), l1 * math.cos(corrected)])
    assert np.linalg.norm(p1 - p2) == pytest.approx(l2)


def test_fig7_theta_zero_puts_p2_in_plane_of_reference_frame():
    # θ1 = 0: p2' lies in the y'z' plane, so p2 has no component along e1 = Rz(α)Ry(β) x
    lo, hi = r1_bounds(FIG7["tip"], FIG7["links"])
    ends = endpoints_from_redundancy(FIG7["tip"], FIG7["links"], (lo + hi) / 2, 0.0, 0.0)
    k = np.array(FIG7["tip"]) / math.sqrt(3)
    a, b = math.atan2(k[1], k[0]), math.acos(k[2])
    e1 = np.array([math.cos(a) * math.cos(b), math.sin(a) * math.cos(b), -math.sin(b)])
    assert abs(ends[1] @ e1) < 1e-12


def test_random_unequal_links_and_inverse(rng):
    for _ in range(300):
        links = rng.uniform(0.1, 1.0, 3)
        tip = rng.normal(size=3)
        tip *= rng.uniform(0.05, 0.95) * links.sum() / np.linalg.norm(tip)
        try:
            lo, hi = r1_bounds(tip, links)
        except UnreachableError:
            continue
        r1 = rng.uniform(lo, hi)
        th1, th2 = rng.uniform(-math.pi, math.pi, 2)
        ends = endpoints_from_redundancy(tip, links, r1, th1, th2)
        assert_constraints(ends, tip, links, r1)
        back = redundancy_from_endpoints(ends)
        assert back.r1 == pytest.approx(r1)
        again = endpoints_from_redundancy(tip, links, *back)
        assert np.allclose(again, ends, atol=1e-9)
        if hi - lo > 1e-3 and min(r1 - lo, hi - r1) > 1e-4:  # dihedrals defined off flat triangles
            assert np.angle(np.exp(1j * (back.theta1 - th1))) == pytest.approx(0, abs=1e-6)
            assert np.angle(np.exp(1j * (back.theta2 - th2))) == pytest.approx(0, abs=1e-6)


def test_flat_triangles_are_defined():
    """Fig. 8–9: at the ends of the r1 interval the triangles are flat, still exact."""
    tip, links = [0.0, 0.3, 0.9], [0.5, 0.4, 0.3]
    lo, hi = r1_bounds(tip, links)
    for r1 in (lo, hi):
        ends = endpoints_from_redundancy(tip, links, r1, 1.0, 2.0)
        assert_constraints(ends, tip, links, r1)
    # r1 = l1 + l2 (Fig. 9): p1 on the segment O p2
    tip = [0.0, 0.0, 1.0]
    links = [0.4, 0.3, 0.5]
    lo, hi = r1_bounds(tip, links)
    assert hi == pytest.approx(0.7)
    ends = endpoints_from_redundancy(tip, links, hi, 0.4, 0.9)
    assert np.allclose(np.cross(ends[0], ends[1]), 0, atol=1e-12)
    assert_constraints(ends, tip, links, hi)
    # fully stretched (Fig. 8a): the only solution is the straight line
    ends = endpoints_from_redundancy([0, 0, 1.2], links, 0.7, 0.3, 0.2)
    assert np.allclose(ends, [[0, 0, 0.4], [0, 0, 0.7], [0, 0, 1.2]], atol=1e-6)


def test_tip_on_z_axis_defined():
    ends = endpoints_from_redundancy([0, 0, -0.5], [0.5, 0.4, 0.3], 0.5, 0.3, 0.1)
    assert_constraints(ends, [0, 0, -0.5], [0.5, 0.4, 0.3], 0.5)
    ends = endpoints_from_redundancy([0, 0, 0.6], [0.5, 0.4, 0.3], 0.5, 0.3, 0.1)
    assert_constraints(ends, [0, 0, 0.6], [0.5, 0.4, 0.3], 0.5)


def test_errors():
    with pytest.raises(UnreachableError, match="out of reach|cannot be reached"):
        r1_bounds([0, 0, 5.0], [1, 1, 1])
    with pytest.raises(UnreachableError):
        endpoints_from_redundancy([0, 0, 5.0], [1, 1, 1], 1.0, 0, 0)
    with pytest.raises(RedundancyOutOfBounds, match="r1"):
        endpoints_from_redundancy([0, 0, 1.0], [0.5, 0.4, 0.3], 0.1, 0, 0)
    with pytest.raises(UnreachableError, match="base"):
        r1_bounds([0, 0, 0], [1, 1, 1])
    with pytest.raises(ValueError, match="links"):
        r1_bounds([0, 0, 1], [1, -1, 1])
    with pytest.raises(ValueError, match="theta1"):
        endpoints_from_redundancy([0, 0, 1.0], [0.5, 0.4, 0.3], 0.5, float("nan"), 0)


def _random_chain(rng, n):
    links = rng.uniform(0.1, 1.0, n)
    pts = [np.zeros(3)]
    for link in links:
        d = rng.normal(size=3)
        d[2] = abs(d[2]) + 0.3
        pts.append(pts[-1] + link * d / np.linalg.norm(d))
    return np.array(pts[1:]), links


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_chain_round_trip(rng, n):
    for _ in range(100):
        ends, links = _random_chain(rng, n)
        got_links, radii, dihedrals = chain_redundancy_from_endpoints(ends)
        assert len(radii) == max(n - 2, 0) and len(dihedrals) == max(n - 1, 0)
        assert np.allclose(got_links, links)
        again = chain_endpoints_from_redundancy(ends[-1], links, radii, dihedrals)
        assert np.allclose(again, ends, atol=1e-8)


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_chain_random_redundancy_satisfies_constraints(rng, n):
    for _ in range(100):
        ends, links = _random_chain(rng, n)
        tip = ends[-1]
        outer_first = []
        for _k in range(n - 2):
            lo, hi = chain_radius_bounds(tip, links, outer_first)
            outer_first.append(rng.uniform(lo, hi))
        radii = outer_first[::-1]
        dihedrals = rng.uniform(-math.pi, math.pi, n - 1)
        got = chain_endpoints_from_redundancy(tip, links, radii, dihedrals)
        assert_constraints(got, tip, links)
        for k, r in enumerate(radii):
            assert np.linalg.norm(got[k + 1]) == pytest.approx(r)


def test_chain_3_equals_paper_solver(rng):
    tip, links = [0.2, -0.1, 0.9], [0.5, 0.4, 0.3]
    lo, hi = r1_bounds(tip, links)
    assert (lo, hi) == pytest.approx(chain_radius_bounds(tip, links))
    a = endpoints_from_redundancy(tip, links, 0.7, 0.5, -1.0)
    b = chain_endpoints_from_redundancy(tip, links, [0.7], [0.5, -1.0])
    assert np.array_equal(a, b)
