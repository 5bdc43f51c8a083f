import math

import numpy as np
import pytest
from trunkplan.kinematics import (
    Section,
    SectionLimits,
    UnreachableError,
    endpoints_from_redundancies,
    endpoints_from_redundancy,
    r1_bounds,
    redundancies_from_endpoints,
    redundancy_from_endpoints,
    section_from_point,
    sections_from_points,
    solve,
    solve_chain,
    solve_chain_many,
    solve_many,
    tip_from_section,
    tips_from_sections,
)

LEADS = [(), (1,), (7,), (2, 3)]
LIMITS = [SectionLimits(0.30, 0.45, 4.5), SectionLimits(0.25, 0.40, 6.0), SectionLimits(0.20, 0.35, 8.0)]
LINKS = np.array([0.38, 0.33, 0.28])
DEAD = np.array([0.03, 0.025, 0.02])


@pytest.mark.parametrize("lead", LEADS)
def test_tips_and_points(rng, lead):
    s = rng.uniform(0.1, 1, lead)
    k = rng.uniform(0, 5, lead)
    p = rng.uniform(-3, 3, lead)
    tips = tips_from_sections(s, k, p)
    assert tips.shape == lead + (3,)
    d = 0.05
    for idx in np.ndindex(*lead):
        assert np.allclose(tips[idx], tip_from_section(Section(s[idx], k[idx], p[idx])))
    pts = tips + 0.0
    S, K, P = sections_from_points(pts)
    S2, K2, P2 = sections_from_points(pts + 0.0, dead_lengths=d)
    for idx in np.ndindex(*lead):
        one = section_from_point(pts[idx])
        assert (S[idx], K[idx], P[idx]) == pytest.approx((one.s, one.kappa, one.phi), rel=1e-12, abs=1e-12)
        one = section_from_point(pts[idx], dead_length=d)
        assert (S2[idx], K2[idx], P2[idx]) == pytest.approx((one.s, one.kappa, one.phi), rel=1e-12, abs=1e-12)


def test_points_special_cases():
    S, K, P = sections_from_points([[0, 0, 0.5], [1e-3, 0, 0.5]], phi_hint=0.4)
    assert (S[0], K[0], P[0]) == (0.5, 0.0, 0.4)
    with pytest.raises(UnreachableError, match=r"points\[1\]"):
        sections_from_points([[0, 0, 0.5], [0, 0, -1.0]])


def _redundancy_batch(rng, lead):
    tip0 = np.array([0.15, -0.1, 0.85])
    tips = tip0 + rng.uniform(-0.05, 0.05, lead + (3,))
    r1 = np.empty(lead)
    for idx in np.ndindex(*lead):
        lo, hi = r1_bounds(tips[idx], LINKS)
        r1[idx] = rng.uniform(lo, hi)
    return tips, r1, rng.uniform(-math.pi, math.pi, lead), rng.uniform(-math.pi, math.pi, lead)


@pytest.mark.parametrize("lead", LEADS)
def test_solve_many_equals_solve(rng, lead):
    tips, r1, t1, t2 = _redundancy_batch(rng, lead)
    batch = solve_many(tips, LINKS, r1, t1, t2, dead_lengths=DEAD, limits=LIMITS)
    assert batch.s.shape == lead + (3,) and batch.endpoints.shape == lead + (3, 3)
    assert batch.valid.shape == lead
    for idx in np.ndindex(*lead):
        one = solve(tips[idx], LINKS, r1[idx], t1[idx], t2[idx], dead_lengths=DEAD, limits=LIMITS)
        assert batch.exists[idx]
        assert np.allclose(batch.endpoints[idx], one.endpoints, atol=1e-12)
        assert np.allclose(batch.s[idx], [x.s for x in one.sections], rtol=1e-10)
        assert np.allclose(batch.kappa[idx], [x.kappa for x in one.sections], rtol=1e-9, atol=1e-12)
        assert tuple(batch.within_limits[idx]) == one.within_limits
        assert batch.valid[idx] == one.valid


@pytest.mark.parametrize("lead", LEADS)
def test_endpoint_batches_equal_single(rng, lead):
    tips, r1, t1, t2 = _redundancy_batch(rng, lead)
    ends, ok = endpoints_from_redundancies(tips, LINKS, r1, t1, t2)
    assert ok.all()
    R1, T1, T2 = redundancies_from_endpoints(ends)
    for idx in np.ndindex(*lead):
        one = endpoints_from_redundancy(tips[idx], LINKS, r1[idx], t1[idx], t2[idx])
        assert np.allclose(ends[idx], one, atol=1e-12)
        red = redundancy_from_endpoints(one)
        assert (R1[idx], T1[idx], T2[idx]) == pytest.approx(tuple(red), abs=1e-9)


def test_out_of_bounds_entries_are_masked_not_raised():
    tips = np.array([[0.1, 0.0, 0.8], [0.0, 0.0, 5.0], [0.1, 0.0, 0.8]])
    r1 = np.array([0.6, 0.6, 10.0])
    batch = solve_many(tips, LINKS, r1, 0.0, 0.0, limits=LIMITS)
    assert batch.exists.tolist() == [True, False, False]
    assert not batch.valid[1:].any()
    assert np.isnan(batch.s[1:]).all()


@pytest.mark.parametrize("n", [2, 4, 5])
def test_chain_many_equals_single(rng, n):
    links = rng.uniform(0.2, 0.4, n)
    tips = np.tile([0.05, 0.02, 0.6 * links.sum()], (6, 1)) + rng.uniform(-0.02, 0.02, (6, 3))
    from trunkplan.kinematics import chain_radius_bounds

    radii = np.empty((6, max(n - 2, 0)))
    for b in range(6):
        outer = []
        for _ in range(n - 2):
            lo, hi = chain_radius_bounds(tips[b], links, outer)
            outer.append(rng.uniform(lo, hi))
        radii[b] = outer[::-1]
    dih = rng.uniform(-3, 3, (6, n - 1))
    batch = solve_chain_many(tips, links, radii, dih)
    for b in range(6):
        one = solve_chain(tips[b], links, radii[b], dih[b])
        assert np.allclose(batch.endpoints[b], one.endpoints, atol=1e-12)
        assert np.allclose(batch.s[b], [x.s for x in one.sections])


def test_bad_batch_inputs_name_the_field():
    with pytest.raises(ValueError, match="tips"):
        solve_many(np.zeros((2, 2)), LINKS, 0.5, 0, 0)
    with pytest.raises(ValueError, match="tips"):
        solve_many([[np.nan, 0, 1]], LINKS, 0.5, 0, 0)
