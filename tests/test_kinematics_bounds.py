"""Batch bounds and limit checks against their scalar forms: eq. (4), chain radii, normalized
radii, chord ranges, check_sections and within_limits_many."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from trunkplan.kinematics import (
    Robot,
    Section,
    SectionLimits,
    SectionSpec,
    UnreachableError,
    chain_endpoints_from_redundancy,
    chain_radius_bounds,
    chain_radius_bounds_many,
    chain_redundancies_from_endpoints,
    chain_redundancy_from_endpoints,
    check_sections,
    chord_bounds,
    forward,
    normalized_from_radii,
    normalized_from_radii_many,
    r1_bounds,
    r1_bounds_many,
    radii_from_normalized,
    radii_from_normalized_many,
    within_limits_many,
)

coord = st.floats(-1.0, 1.0, allow_nan=False)
length = st.floats(0.05, 0.6, allow_nan=False)
unit = st.floats(0.0, 1.0, allow_nan=False)


@given(st.lists(st.tuples(coord, coord, coord), min_size=1, max_size=6), st.lists(length, min_size=3, max_size=3))
def test_r1_bounds_many_equals_the_scalar_form(tips, links):
    lo, hi, ok = r1_bounds_many(np.array(tips), np.array(links))
    for i, tip in enumerate(tips):
        try:
            want = r1_bounds(tip, links)
        except UnreachableError:
            assert not ok[i] and math.isnan(lo[i]) and math.isnan(hi[i])
            continue
        assert ok[i]
        assert (lo[i], hi[i]) == pytest.approx(want, abs=1e-15)


def test_r1_bounds_many_is_eq4_for_a_known_case():
    # |tip| = 0.5, l = (0.3, 0.25, 0.2): max(|0.5 − 0.2|, |0.3 − 0.25|) = 0.3, min(0.5 + 0.2, 0.55) = 0.55
    lo, hi, ok = r1_bounds_many([[0.0, 0.3, 0.4]], [0.3, 0.25, 0.2])
    assert ok[0] and lo[0] == pytest.approx(0.3) and hi[0] == pytest.approx(0.55)
    # out of reach: |tip| = 2 > l1 + l2 + l3
    lo, hi, ok = r1_bounds_many([[0.0, 0.0, 2.0], [0.0, 0.0, 0.0]], [0.3, 0.25, 0.2])
    assert not ok.any() and np.isnan(lo).all()


@given(
    st.tuples(coord, coord, st.floats(0.2, 1.2)),
    st.lists(length, min_size=3, max_size=6),
    st.lists(unit, min_size=4, max_size=4),
)
def test_normalized_radii_equal_a_loop_over_chain_radius_bounds(tip, links, u):
    n = len(links)
    u = np.array(u[: n - 2])
    radii, ok = radii_from_normalized_many(np.array(tip), np.array(links), u)
    outer, feasible = [], True
    for k in range(n - 3, -1, -1):  # r_{n-2} first, as the scalar form takes them
        lo, hi = chain_radius_bounds(tip, links, outer)
        feasible &= lo <= hi + 1e-9 * max(1.0, hi)
        want = lo + u[k] * max(hi - lo, 0.0)
        assert radii[k] == pytest.approx(want, abs=1e-15)
        outer.append(radii[k])
    assert bool(ok) == feasible
    if feasible:
        # the inverse reproduces u wherever the interval is open, and 0.5 where it collapsed
        back, ok2 = normalized_from_radii_many(np.array(tip), np.array(links), radii)
        assert ok2
        lo, hi, _ = chain_radius_bounds_many(np.array(tip), np.array(links), radii)
        for k in range(n - 2):
            if hi[k] - lo[k] > 1e-9:
                assert back[k] == pytest.approx(u[k], abs=1e-6)
            elif hi[k] - lo[k] <= 1e-12:
                assert back[k] == 0.5
    if feasible and np.all(radii > 1e-6):  # (a zero radius puts a boundary at the base: undefined)
        # the chain built from these radii meets every link length
        pts = chain_endpoints_from_redundancy(tip, links, radii.tolist(), [0.3] * (n - 1))
        got = np.linalg.norm(np.diff(np.vstack([np.zeros(3), pts]), axis=0), axis=1)
        np.testing.assert_allclose(got, links, atol=1e-9)


@given(st.tuples(coord, coord, st.floats(0.2, 1.2)), st.lists(length, min_size=3, max_size=6), st.data())
def test_chain_radius_bounds_many_equals_the_scalar_form(tip, links, data):
    n = len(links)
    radii = np.array(data.draw(st.lists(st.floats(0.01, 1.5), min_size=n - 2, max_size=n - 2)))
    lo, hi, ok = chain_radius_bounds_many(np.array([tip, tip]), np.array(links), np.array([radii, radii]))
    assert lo.shape == (2, n - 2)
    for k in range(n - 2):
        outer = radii[k + 1 :][::-1].tolist()  # outermost first
        wlo, whi = chain_radius_bounds(tip, links, outer)
        if wlo <= whi + 1e-9 * max(1.0, whi):
            assert ok[1, k] and lo[1, k] == pytest.approx(wlo, abs=1e-15)
            assert hi[1, k] == pytest.approx(max(wlo, whi), abs=1e-15)
        else:
            assert not ok[1, k] and math.isnan(lo[1, k])


@given(
    st.lists(st.tuples(coord, coord, st.floats(0.0, 1.2)), min_size=1, max_size=5),
    st.lists(length, min_size=2, max_size=6),
    st.data(),
)
def test_normalized_maps_many_equal_their_scalar_forms(tips, links, data):
    n = len(links)
    U = np.array([data.draw(st.lists(unit, min_size=n - 2, max_size=n - 2)) for _ in tips]).reshape(len(tips), n - 2)
    radii, ok = radii_from_normalized_many(np.array(tips), np.array(links), U)
    for b, tip in enumerate(tips):
        r, good = radii_from_normalized(tip, links, U[b])
        assert good == bool(ok[b])
        assert r == pytest.approx(radii[b].tolist(), abs=1e-15)
    W = radii + np.array([data.draw(st.lists(st.floats(-0.05, 0.05), min_size=n - 2, max_size=n - 2))
                          for _ in tips]).reshape(len(tips), n - 2)
    u, ok = normalized_from_radii_many(np.array(tips), np.array(links), W)
    for b, tip in enumerate(tips):
        v, good = normalized_from_radii(tip, links, W[b])
        assert good == bool(ok[b])
        assert v == pytest.approx(u[b].tolist(), abs=1e-12)


def test_collapsed_interval_maps_to_one_half_and_back_to_its_radius():
    # a fully stretched 3-link chain: |tip| = l1 + l2 + l3, so r1 = l1 + l2 exactly
    links = np.array([0.3, 0.25, 0.2])
    tip = np.array([0.0, 0.0, links.sum()])
    u, ok = normalized_from_radii_many(tip, links, [0.55])
    assert ok and u.tolist() == [0.5]
    assert normalized_from_radii(tip, links, [0.55]) == ([0.5], True)  # the scalar form: the same rule
    for v in (0.0, 0.5, 1.0):
        r, ok = radii_from_normalized_many(tip, links, [v])
        assert ok and r[0] == pytest.approx(0.55, abs=1e-15)


def test_normalized_from_radii_flags_radii_outside_their_bounds():
    links = np.array([0.3, 0.25, 0.2])
    tip = np.array([0.0, 0.3, 0.4])  # r1 in [0.3, 0.55]
    u, ok = normalized_from_radii_many(np.stack([tip] * 3), links, [[0.2], [0.4], [0.7]])
    assert ok.tolist() == [False, True, False]
    assert u[:, 0].tolist() == pytest.approx([0.0, 0.4, 1.0])


def test_batch_redundancy_from_endpoints_equals_the_scalar_form(rng):
    for n in (2, 3, 4, 5):
        secs = [[Section(rng.uniform(0.2, 0.4), rng.uniform(0, 6), rng.uniform(-3, 3)) for _ in range(n)]
                for _ in range(20)]
        E = np.array([forward(s).boundaries for s in secs])
        links, radii, dih = chain_redundancies_from_endpoints(E)
        for i in range(len(E)):
            wl, wr, wd = chain_redundancy_from_endpoints(E[i])
            np.testing.assert_allclose(links[i], wl, atol=1e-14)
            np.testing.assert_allclose(radii[i], wr, atol=1e-14)
            np.testing.assert_allclose(dih[i], wd, atol=1e-12)


ROBOT = Robot(
    "test-trunk",
    (
        SectionSpec("base", 0.30, 0.45, 4.5, 0.05, 0.03),
        SectionSpec("mid", 0.25, 0.40, 6.0, 0.04, 0.0),
        SectionSpec("tip", 0.20, 0.20, 8.0, 0.03, 0.02),
    ),
)


def test_chord_bounds_by_forward_kinematics():
    cb = chord_bounds(ROBOT)
    for i, sec in enumerate(ROBOT.sections):
        assert cb[i, 1] == pytest.approx(sec.s_max + sec.dead_length, abs=1e-12)  # straight, longest
        # every in-limit posture's chord lies within the bounds (independent: forward kinematics)
        for s in np.linspace(sec.s_min, sec.s_max, 7):
            for k in np.linspace(0, sec.kappa_max, 7):
                c = np.linalg.norm(forward([Section(s, k, 0.4)], [sec.dead_length]).tip)
                assert cb[i, 0] - 1e-12 <= c <= cb[i, 1] + 1e-12
        # and the shortest one is reached by an in-limit posture (at κ_max)
        chords = [np.linalg.norm(forward([Section(s, sec.kappa_max, 0.0)], [sec.dead_length]).tip)
                  for s in np.linspace(sec.s_min, sec.s_max, 61)]
        assert min(chords) == pytest.approx(cb[i, 0], rel=1e-9)
    chord_bounds(ROBOT)[0, 0] = -1.0  # a copy: the cache is not changed through it
    assert chord_bounds(ROBOT)[0, 0] > 0


def test_chord_bounds_equal_the_one_section_frames_bit_for_bit():
    """The chord grid without 4 x 4 frames gives exactly what frames_from_sections gives (so link
    bounds, and with them the sampled postures of a seed, are unchanged)."""
    from trunkplan.formats import load_robot, robot_names
    from trunkplan.kinematics import bounds
    from trunkplan.kinematics.batch import frames_from_sections

    for robot in [ROBOT, *(load_robot(name) for name in robot_names())]:
        want = np.empty((robot.n, 2))
        for i, sec in enumerate(robot.sections):
            s = np.linspace(sec.s_min, sec.s_max, bounds.CHORD_GRID)[:, None]
            k = np.linspace(0.0, sec.kappa_max, bounds.CHORD_GRID)[None, :]
            s, k = np.broadcast_arrays(s, k)
            F = frames_from_sections(s[..., None], k[..., None], np.zeros_like(s)[..., None], [sec.dead_length])
            chord = np.linalg.norm(F[..., 0, :3, 3], axis=-1)
            want[i] = chord.min(), chord.max()
        np.testing.assert_array_equal(chord_bounds(robot), want)


s_val = st.floats(0.0, 0.6)
k_val = st.floats(-1.0, 10.0)


@given(st.lists(st.tuples(s_val, k_val), min_size=3, max_size=3))
def test_check_sections_agrees_with_contains_and_the_batch_form(rows):
    secs = [Section(s, k, 0.0) for s, k in rows]
    res = check_sections(ROBOT, secs)
    flags = [lim.contains(sec) for lim, sec in zip(ROBOT.limits, secs, strict=True)]
    assert list(res.within_limits) == flags
    assert res.ok == all(flags)
    batch = within_limits_many(ROBOT, np.array([[s for s, _ in rows]]), np.array([[k for _, k in rows]]))
    assert batch[0].tolist() == flags
    for v in res.violations:
        spec = ROBOT.sections[v.section]
        assert not flags[v.section]
        if v.field == "s":
            assert not spec.s_min <= v.value <= spec.s_max
        else:
            assert not 0.0 <= v.value <= spec.kappa_max


def test_check_sections_names_the_section_and_field():
    res = check_sections(ROBOT, [(0.2, 0.0, 0.0), (0.3, 9.0, 1.0), (0.2, 0.0, 0.0)])
    assert res.within_limits == (False, False, True)
    assert [(v.section, v.name, v.field) for v in res.violations] == [(0, "base", "s"), (1, "mid", "kappa")]
    assert "section 2 (mid): kappa = 9 1/m is outside [0, 6] 1/m" in str(res)
    # limit-exact values pass (the slack LIMIT_REL), values just past a limit do not
    assert check_sections(ROBOT, [(0.45 * (1 + 1e-12), 4.5, 0), (0.25, 6.0, 0), (0.2, 8.0, 0)]).ok
    assert not check_sections(ROBOT, [(0.45 * (1 + 1e-6), 0, 0), (0.25, 0, 0), (0.2, 0, 0)]).ok
    with pytest.raises(ValueError, match="sections: the robot has 3 sections, got 2"):
        check_sections(ROBOT, [(0.3, 0, 0), (0.3, 0, 0)])


def test_within_limits_many_over_leading_axes(rng):
    S = rng.uniform(0.1, 0.5, (4, 5, 3))
    K = rng.uniform(-0.5, 9.0, (4, 5, 3))
    K[0, 0, 0] = np.nan
    got = within_limits_many(ROBOT.limits, S, K)
    assert got.shape == (4, 5, 3) and not got[0, 0, 0]
    for idx in np.ndindex(4, 5):
        want = [lim.contains(Section(S[idx][j], K[idx][j])) for j, lim in enumerate(ROBOT.limits)]
        assert got[idx].tolist() == want
    rows = [[lim.s_min, lim.s_max, lim.kappa_max] for lim in ROBOT.limits]
    assert (within_limits_many(rows, S, K) == got).all()
    assert within_limits_many([SectionLimits(0.1, 0.2, 1.0)], [[0.15]], [[-1e-3]]).tolist() == [[False]]
