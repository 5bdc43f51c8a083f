"""State and motion validity: IK, limits, collision, and the tube-displacement resolution."""

from __future__ import annotations

import numpy as np
import pytest
from _planner_common import STRAIGHT, octarm_scene, sphere
from trunkplan.kinematics import Section, forward
from trunkplan.planner.collision import TrunkChecker
from trunkplan.planner.spaces import TrunkSpace, backbones
from trunkplan.planner.validity import Validity


def _space_and_validity(*obstacles, resolution=0.01):
    scene = octarm_scene(*obstacles)
    space = TrunkSpace(scene.robot, tip=np.array([0.0, 0.0, 1.0]))
    return space, Validity(space, TrunkChecker(scene.robot, scene.obstacles), resolution)


def _bent_state(space, phi):
    """A state of the fixed tip whose middle boundary is pushed sideways, at dihedral phi."""
    robot = space.robot
    x = np.array([0.42, 0.37, 0.34, 0.8, phi, 0.0])  # within limits for every phi (searched once)
    assert space.solve(x[None]).valid[0]
    return x, robot


def test_edge_subdivision_meets_the_resolution():
    space, validity = _space_and_validity(resolution=0.004)
    xa, _ = _bent_state(space, 0.0)
    xb, _ = _bent_state(space, 2.5)
    e = validity.edge(xa, xb, 0.004)
    assert e.ok
    P = backbones(space.robot, e.sol.s, e.sol.kappa, e.sol.phi, m=16)  # finer than the check's own samples
    step = np.linalg.norm(np.diff(P, axis=0), axis=-1).max()
    assert step <= 0.004 * 1.05  # 16 samples a section vs the checker's 4: a small excess of the arc between
    assert len(e.X) > 10


def test_motion_through_a_small_obstacle_is_rejected_and_around_it_accepted():
    # the middle boundary sweeps from +x to -x through +y; a ball sits on that sweep
    space, validity = _space_and_validity()
    xa, _ = _bent_state(space, 0.0)
    xm, _ = _bent_state(space, 1.5)
    sol = space.solve(xm[None])
    mid = forward(
        [Section(sol.s[0, i], sol.kappa[0, i], sol.phi[0, i]) for i in range(3)], space.robot.dead_lengths
    ).boundaries[1]
    space2, blocked = _space_and_validity(sphere("ball", mid, 0.01))
    assert validity.motion(xa, xm)
    assert blocked.state(xa)
    assert not blocked.state(xm)
    assert not blocked.motion(xa, xm)


def test_states_rejects_out_of_limit_states():
    space, validity = _space_and_validity()
    rng = np.random.default_rng(0)
    b = space.real_bounds()
    X = np.concatenate([rng.uniform(b[:, 0], b[:, 1], (400, len(b))), rng.uniform(-3, 3, (400, 2))], axis=1)
    sol = space.solve(X)
    out = np.nonzero(sol.exists & ~sol.valid)[0]
    assert len(out) > 10
    assert not validity.states(X[out]).any()
    for i in out[:20]:  # independently: some section breaks its s or κ limit
        secs = [Section(sol.s[i, j], sol.kappa[i, j]) for j in range(3)]
        assert not all(lim.contains(sec) for lim, sec in zip(space.robot.limits, secs, strict=True))


@pytest.mark.parametrize("monotone", [True, False])
def test_follow_motions_must_not_go_back(monotone):
    from trunkplan.planner.spaces import Polyline

    scene = octarm_scene()
    path = Polyline(np.array([[0.0, 0.0, 1.095], [0.0, 0.0, 0.95]]))
    space = TrunkSpace(scene.robot, "progress", path=path)
    validity = Validity(space, TrunkChecker(scene.robot, ()), monotone=monotone)
    x0 = space.state_from_sections(STRAIGHT, 0.0)
    x1 = x0.copy()
    x1[0] = 0.3
    assert validity.motion(x0, x1)
    assert validity.motion(x1, x0) is (not monotone)


def test_an_edge_is_subdivided_once_and_equals_a_fresh_subdivision():
    """Motion checks and densification share subdivided edges: the cached edge is the one a fresh
    Validity computes (kinematics only), and an edge cut short by the deadline is not kept."""
    import time

    space, validity = _space_and_validity()
    xa, _ = _bent_state(space, 0.0)
    xb, _ = _bent_state(space, 2.5)
    assert validity.motion(xa, xb)
    dense, ok = validity.densify(np.stack([xa, xb]), 0.01)
    e = validity.edge(xa, xb, 0.01)
    assert ok and validity.edge(xa.copy(), xb.copy(), 0.01) is e  # the same edge, from its values
    _, fresh = _space_and_validity()
    f = fresh._edge(xa, xb, 0.01)
    assert np.array_equal(f.X, e.X) and np.array_equal(f.sol.s, e.sol.s) and np.array_equal(dense, f.X)
    assert validity.edge(xa, xb, 0.005) is not e and len(validity.edge(xa, xb, 0.005).X) > len(e.X)

    late = Validity(space, validity.checker, deadline=time.perf_counter() - 1.0)
    assert not late.edge(xa, xb, 0.01).ok and late.expired
    late.deadline, late.expired = None, False
    assert late.edge(xa, xb, 0.01).ok  # computed again once there is time, not taken from a cut-short run


def test_compiled_backbones_and_moves_equal_numpy():
    """The edge subdivision's compiled backbone points and largest moves against spaces.backbones
    and numpy's differences, on the postures of a subdivided edge and of random states."""
    from trunkplan.planner import kernels

    space, validity = _space_and_validity()
    xa, _ = _bent_state(space, 0.0)
    xb, _ = _bent_state(space, 2.5)
    e = validity.edge(xa, xb, 0.01)
    rng = np.random.default_rng(4)
    b = space.real_bounds()
    X = np.concatenate([rng.uniform(b[:, 0], b[:, 1], (300, len(b))), rng.uniform(-3, 3, (300, 2))], axis=1)
    sol = space.solve(X)
    for S, K, P in ((e.sol.s, e.sol.kappa, e.sol.phi), (sol.s[sol.exists], sol.kappa[sol.exists], sol.phi[sol.exists])):
        ref = backbones(space.robot, S, K, P)
        got = validity._backbones(type(sol)(S, K, P, None, None, None, None))
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-13)
        moves = np.linalg.norm(np.diff(ref, axis=0), axis=-1).max(axis=-1)
        np.testing.assert_allclose(kernels.largest_moves(got), moves, rtol=0, atol=1e-13)
        assert len(moves) == len(S) - 1 and moves.max() > 0


def test_states_enough_checks_only_until_the_first_valid_ones():
    """``enough``: the first valid states in order are those of the full check, the rest answer
    False, and fewer states reach the collision checker."""
    space, _ = _space_and_validity(sphere("ball", [0.15, 0.0, 0.6], 0.12))
    scene = octarm_scene(sphere("ball", [0.15, 0.0, 0.6], 0.12))
    rng = np.random.default_rng(3)
    b = space.real_bounds()
    X = np.concatenate([rng.uniform(b[:, 0], b[:, 1], (1500, len(b))), rng.uniform(-3, 3, (1500, 2))], axis=1)
    checked = []

    class Counting(TrunkChecker):
        def is_valid_many(self, S, K, P):
            checked.append(len(S))
            return super().is_valid_many(S, K, P)

    full = Validity(space, Counting(scene.robot, scene.obstacles)).states(X)
    n_full = sum(checked)
    valid = np.nonzero(full)[0]
    assert len(valid) > 60 and (~full[space.solve(X).valid]).any()  # some collide
    checked.clear()
    some = Validity(space, Counting(scene.robot, scene.obstacles)).states(X, enough=48)
    assert np.array_equal(np.nonzero(some)[0], valid[:48])
    assert sum(checked) < n_full
