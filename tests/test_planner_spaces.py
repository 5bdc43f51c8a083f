"""Search spaces: state <-> posture round trips, normalized radii, chord bounds, backbones."""

from __future__ import annotations

import math

import numpy as np
import pytest
from trunkplan.formats import load_robot
from trunkplan.kinematics import (
    Section,
    chain_radius_bounds,
    chord_bounds,
    forward,
    radii_from_normalized,
    radii_from_normalized_many,
    solve_chain,
    solve_chain_many,
)
from trunkplan.planner.spaces import Polyline, TrunkSpace, backbones

ROBOTS = ("duo-trunk", "octarm-vi", "quad-trunk")


def _random_states(space: TrunkSpace, rng, B: int) -> np.ndarray:
    b = space.real_bounds()
    real = rng.uniform(b[:, 0], b[:, 1], (B, len(b)))
    return np.concatenate([real, rng.uniform(-math.pi, math.pi, (B, space.n_angles))], axis=1)


@pytest.mark.parametrize("name", ROBOTS)
def test_state_posture_round_trip(name):
    robot = load_robot(name)
    tip = np.array([0.12, -0.08, 0.8 * sum(s.s_max for s in robot.sections)])
    space = TrunkSpace(robot, tip=tip)
    rng = np.random.default_rng(1)
    X = _random_states(space, rng, 400)
    sol = space.solve(X)
    assert sol.exists.sum() > 50
    for i in np.nonzero(sol.exists)[0][:60]:
        secs = [Section(sol.s[i, j], sol.kappa[i, j], sol.phi[i, j]) for j in range(robot.n)]
        fw = forward(secs, robot.dead_lengths)
        np.testing.assert_allclose(fw.tip, tip, atol=1e-9)
        x = space.state_from_sections(secs)
        d = np.remainder(x - X[i] + math.pi, 2 * math.pi) - math.pi
        d[: space.n_real] = x[: space.n_real] - X[i, : space.n_real]
        assert np.abs(d).max() < 1e-7


def _numpy_solve(space: TrunkSpace, X: np.ndarray):
    """The states' IK by kinematics' numpy batch functions (the independent reference)."""
    tips, links, u, theta = space.split(X)
    radii, ok = radii_from_normalized_many(tips, links, u)
    sol = solve_chain_many(tips, links, radii, theta, space.robot.dead_lengths, space.robot.limits)
    return sol, ok


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("head", ["none", "tip", "progress"])
def test_compiled_solve_equals_numpy_and_scalar_solves(name, head):
    """TrunkSpace.solve (a compiled loop) against kinematics' numpy batch solve and the scalar
    solve_chain, on random states of every head, free and fixed links: the same masks, the same
    sections to round-off, NaN where no solution exists."""
    robot = load_robot(name)
    reach = sum(s.s_max for s in robot.sections)
    rng = np.random.default_rng(2)
    without = 0
    for fixed in (None, chord_bounds(robot).mean(axis=1)):
        kw = {"fixed_links": fixed}
        if head == "none":
            space = TrunkSpace(robot, tip=np.array([0.12, -0.08, 0.7 * reach]), **kw)
        elif head == "tip":
            space = TrunkSpace(robot, "tip", tip_bounds=np.array([[-0.3, 0.3], [-0.3, 0.3], [0.3, 0.9]]) * reach, **kw)
        else:
            space = TrunkSpace(robot, "progress", path=Polyline(np.array([[0, 0, 0.9], [0.2, 0, 0.6]]) * reach), **kw)
        X = _random_states(space, rng, 3000)
        got = space.solve(X)
        ref, ok = _numpy_solve(space, X)
        exists = ref.exists & ok
        assert exists.sum() > 50
        without += int((~exists).sum())
        assert np.array_equal(got.exists, exists)
        assert np.array_equal(got.within_limits, ref.within_limits & exists[:, None])
        assert np.array_equal(got.valid, ref.valid & ok) and got.valid.any()
        for a, b in ((got.s, ref.s), (got.kappa, ref.kappa), (got.endpoints, ref.endpoints)):
            np.testing.assert_allclose(a[exists], b[exists], rtol=0, atol=1e-11)
        # φ is free on a straight section: compare it weighted by the bend
        dphi = np.abs(np.remainder(got.phi - ref.phi + math.pi, 2 * math.pi) - math.pi)[exists]
        assert (dphi * np.minimum(1.0, (got.kappa * got.s)[exists])).max() < 1e-11
        assert np.isnan(got.s[~exists]).all() and np.isnan(got.endpoints[~exists]).all()
        tips, links, u, theta = space.split(X)
        for i in np.nonzero(exists)[0][:25]:  # the scalar solver, element by element
            r, _ = radii_from_normalized(tips[i].tolist(), links[i].tolist(), u[i].tolist(), check=False)
            one = solve_chain(tips[i].tolist(), links[i].tolist(), r, theta[i].tolist(), robot.dead_lengths.tolist(),
                              robot.limits, check=False)
            np.testing.assert_allclose([sec.s for sec in one.sections], got.s[i], atol=1e-11)
            assert bool(np.all(one.within_limits)) == bool(got.valid[i])
    assert without > 50  # states without a solution are exercised too


def test_normalized_radii_span_eq4_bounds():
    tip = np.array([0.1, 0.2, 0.9])
    links = np.array([0.42, 0.36, 0.33, 0.28])
    lo, hi = chain_radius_bounds(tip, links)
    for u, want in ((0.0, lo), (1.0, hi), (0.25, lo + 0.25 * (hi - lo))):
        radii, ok = radii_from_normalized_many(tip[None], links[None], np.array([[0.5, u]]))
        assert ok[0]
        assert radii[0, 1] == pytest.approx(want, abs=1e-12)
        lo2, hi2 = chain_radius_bounds(tip, links, (radii[0, 1],))
        assert radii[0, 0] == pytest.approx(lo2 + 0.5 * (hi2 - lo2), abs=1e-12)
        # the chain built from these radii meets every link length exactly
        pts = solve_chain(tip, links, radii[0].tolist(), [0.3, -1.0, 2.0]).endpoints
        got = np.linalg.norm(np.diff(np.vstack([np.zeros(3), pts]), axis=0), axis=1)
        np.testing.assert_allclose(got, links, atol=1e-10)


@pytest.mark.parametrize("name", ROBOTS)
def test_chord_bounds_are_reached_within_limits(name):
    robot = load_robot(name)
    cb = chord_bounds(robot)
    for i, sec in enumerate(robot.sections):
        # straight at s_max is the longest chord: s_max plus the dead piece
        assert cb[i, 1] == pytest.approx(sec.s_max + sec.dead_length, abs=1e-12)
        # the shortest one is reached by some in-limit (s, κ): check it by forward kinematics
        s = np.linspace(sec.s_min, sec.s_max, 61)
        chords = [np.linalg.norm(forward([Section(v, sec.kappa_max, 0.0)], [sec.dead_length]).tip) for v in s]
        assert min(chords) == pytest.approx(cb[i, 0], rel=1e-9)
        assert cb[i, 0] < sec.s_min + sec.dead_length


@pytest.mark.parametrize("name", ROBOTS)
def test_states_from_endpoints_inverts_solve(name):
    robot = load_robot(name)
    tip = np.array([0.05, 0.2, 0.75 * sum(s.s_max for s in robot.sections)])
    space = TrunkSpace(robot, tip=tip)
    X = _random_states(space, np.random.default_rng(4), 300)
    sol = space.solve(X)
    E = sol.endpoints[sol.exists]
    E[:, -1] = tip
    Y = space.states_from_endpoints(E)
    d = np.remainder(Y - X[sol.exists] + math.pi, 2 * math.pi) - math.pi
    assert np.abs(d).max() < 1e-9


def test_backbones_end_at_section_boundaries():
    robot = load_robot("octarm-vi")
    secs = [Section(0.4, 2.0, 0.3), Section(0.3, 4.0, -1.0), Section(0.3, 1.0, 2.5)]
    P = backbones(robot, *(np.array([[getattr(s, a) for s in secs]]) for a in ("s", "kappa", "phi")), m=4)
    fw = forward(secs, robot.dead_lengths)
    np.testing.assert_allclose(P[0, 3::4], fw.boundaries, atol=1e-12)


def test_polyline_progress_and_distance():
    line = Polyline(np.array([[0, 0, 1.0], [0, 0, 0.8], [0.2, 0, 0.8]]))
    assert line.length == pytest.approx(0.4)
    np.testing.assert_allclose(
        line.at(np.array([0.0, 0.5, 0.75, 1.0])), [[0, 0, 1.0], [0, 0, 0.8], [0.1, 0, 0.8], [0.2, 0, 0.8]], atol=1e-12
    )
    assert line.distance(np.array([[0.1, 0.05, 0.8], [0.0, 0.0, 0.9]])).tolist() == pytest.approx([0.05, 0.0])


def test_planner_kernels_ahead_of_time_equal_numba():
    """The planner's IK, backbone and bound loops compiled ahead of time answer bit for bit as
    numba's JIT of the same source (planner._kernels)."""
    from trunkplan.kinematics import limit_arrays
    from trunkplan.planner import _kernels, kernels

    if kernels.MODE != "aot":
        pytest.skip("no ahead-of-time module here: numba serves the kernels already")
    robot = load_robot("quad-trunk")
    space = TrunkSpace(robot, "tip", tip_bounds=np.array([[-0.4, 0.4], [-0.4, 0.4], [0.2, 1.0]]))
    X = _random_states(space, np.random.default_rng(6), 500)
    tips, links, u, theta = (np.ascontiguousarray(a, dtype=np.float64) for a in space.split(X))
    lim = [np.ascontiguousarray(v) for v in limit_arrays(robot)]
    dead = np.ascontiguousarray(robot.dead_lengths, dtype=np.float64)
    outs = []
    for mod in (kernels, _kernels):
        o = [np.empty((500, 4)), np.empty((500, 4)), np.empty((500, 4)), np.empty((500, 4, 3)),
             np.empty(500, dtype=bool), np.empty((500, 4), dtype=bool)]
        mod.solve_states(tips, links, u, theta, dead, *lim, *o)
        ok = o[4]
        pts = np.empty((int(ok.sum()), 32, 3))
        mod.backbone_points(*(np.ascontiguousarray(a[ok]) for a in o[:3]), dead, 8, pts)
        seg = np.ascontiguousarray(pts[:, :-1:4]), np.ascontiguousarray(pts[:, 1::4])
        rad = np.full(seg[0].shape[:2], 0.03)
        ctr, r = np.ascontiguousarray(pts[:20, 5]), np.linspace(0.01, 0.1, 20)
        box_lo, box_hi = ctr - r[:, None], ctr + r[:, None]
        o += [pts, mod.largest_moves(pts), mod.all_lower_bounds(*seg, rad, box_lo, box_hi, ctr, r),
              mod.sphere_gaps(*seg, rad, ctr, r), mod.segment_sphere_gaps(seg[0][0, 0], seg[1][0, 0], 0.03, ctr, r)]
        outs.append(o)
    assert outs[0][4].sum() > 50
    for a, b in zip(*outs, strict=True):
        np.testing.assert_array_equal(a, b)
