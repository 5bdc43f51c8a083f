"""Time parameterization: actuator limits hold waypoint to waypoint; time-optimality against Ruckig."""

from __future__ import annotations

import numpy as np
import pytest
from ruckig import InputParameter, Ruckig, Trajectory
from trunkplan.formats import load_robot
from trunkplan.planner.timing import actuator_paths, finite_rates, time_parameterize


def _ruckig_duration(start, goal, vmax, amax) -> float:
    dof = len(start)
    inp = InputParameter(dof)
    inp.current_position, inp.target_position = list(start), list(goal)
    inp.max_velocity, inp.max_acceleration = [vmax] * dof, [amax] * dof
    inp.max_jerk = [1e9] * dof  # acceleration-limited, as TOPP-RA is
    traj = Trajectory(dof)
    Ruckig(dof).calculate(inp, traj)
    return traj.duration


def test_straight_extension_is_time_optimal_like_ruckig():
    robot = load_robot("octarm-vi")
    m = 80
    s = np.tile([0.32, 0.33, 0.31], (m, 1))
    s[:, 0] = np.linspace(0.32, 0.42, m)  # extend the base section by 10 cm, straight
    kappa, phi = np.zeros_like(s), np.zeros_like(s)
    t = time_parameterize(robot, s, kappa, phi)
    L = actuator_paths(robot, s, kappa, phi)
    want = _ruckig_duration(L[0], L[-1], robot.actuators.speed, robot.actuators.acceleration)
    assert want == pytest.approx(0.1 / 0.1 + 0.1 / 0.5, rel=1e-6)  # d/v + v/a: trapezoid, closed form
    assert t[-1] == pytest.approx(want, rel=0.03)
    assert np.all(np.diff(t) > 0)


def test_bending_path_respects_speed_and_acceleration():
    robot = load_robot("octarm-vi")
    u = np.linspace(0.0, 1.0, 120)[:, None]
    s = 0.35 + 0.05 * np.sin(np.pi * u) * np.array([1.0, -0.5, 0.3])
    kappa = np.abs(3.0 * np.sin(2 * np.pi * u) * np.array([1.0, 0.8, 0.6]))
    phi = np.pi * u * np.array([1.0, -1.0, 2.0])
    t = time_parameterize(robot, s, kappa, phi)
    L = actuator_paths(robot, s, kappa, phi)
    v, a = finite_rates(L, t)
    assert v <= robot.actuators.speed * (1 + 1e-5)
    assert a <= robot.actuators.acceleration * (1 + 1e-5)
    # and not absurdly slow: within 2x of the lower bound set by the largest actuator travel at full speed
    travel = np.abs(np.diff(L, axis=0)).sum(axis=0).max()
    assert travel / robot.actuators.speed <= t[-1] <= 2.5 * travel / robot.actuators.speed + 1.0


def test_a_robot_without_actuators_is_timed_by_virtual_ones_that_feel_a_swing():
    # the proxy [s, s·κ] did not depend on φ: a swing about the axis at constant bend (a fixed-link
    # self-motion) was timed 1.8 µs for 9 cm of motion
    import dataclasses

    robot = dataclasses.replace(load_robot("duo-trunk"), actuators=None)
    m = 60
    s = np.tile([0.40, 0.32], (m, 1))
    kappa = np.tile([1.0, 3.7], (m, 1))
    phi = np.stack([np.zeros(m), np.linspace(0.0, np.pi, m)], axis=1)  # only the tip section turns
    t = time_parameterize(robot, s, kappa, phi)
    # independently: actuators at 0/120/240 degrees on the tube radius, l = s (1 − κ r cos(α − φ))
    alpha = np.radians([0.0, 120.0, 240.0])
    r = robot.radii[1]
    L = s[:, 1:2] * (1 - kappa[:, 1:2] * r * np.cos(alpha[None, :] - phi[:, 1:2]))
    travel = np.abs(np.diff(L, axis=0)).sum(axis=0).max()
    assert travel > 0.01
    v, a = finite_rates(L, t)
    assert v <= 0.05 * (1 + 1e-5) and a <= 0.5 * (1 + 1e-5)
    assert t[-1] >= travel / 0.05


def test_single_waypoint_and_standstill():
    robot = load_robot("quad-trunk")
    s = np.tile([0.3, 0.25, 0.2, 0.2], (3, 1))
    z = np.zeros_like(s)
    assert time_parameterize(robot, s[:1], z[:1], z[:1]).tolist() == [0.0]
    assert time_parameterize(robot, s, z, z).tolist() == [0.0, 0.0, 0.0]


def test_fallback_trapezoid_matches_closed_form():
    from trunkplan.planner.timing import _trapezoid_times

    L = np.linspace(0.0, 0.1, 50)[:, None] * np.ones((1, 3))
    t = _trapezoid_times(L, 0.1, 0.5)
    assert t[-1] == pytest.approx(0.1 / 0.1 + 0.1 / 0.5, rel=1e-9)
    short = _trapezoid_times(np.linspace(0.0, 0.01, 20)[:, None], 0.1, 0.5)
    assert short[-1] == pytest.approx(2 * np.sqrt(0.01 / 0.5), rel=1e-9)  # triangle: never reaches full speed
    assert np.all(np.diff(t) > 0)


def _knots(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = np.concatenate([[0.0], np.cumsum(10.0 ** rng.uniform(-3, 0, n - 1))])  # spacings over three decades
    return x, rng.normal(size=(n, 4))


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 9, 47, 301])
def test_numpy_spline_path_is_the_not_a_knot_cubic_spline(n):
    """The path TOPP-RA parameterizes: it interpolates, is C2, its third derivative is continuous at the
    second and the last but one knot (not-a-knot), and it equals scipy's CubicSpline (toppra's
    SplineInterpolator) at the knots, between them and beyond the ends."""
    from scipy.interpolate import CubicSpline
    from trunkplan.planner.timing import _spline_path

    x, y = _knots(n, n)
    path = _spline_path(x, y)
    assert path.dof == 4 and path.path_interval.tolist() == [x[0], x[-1]]
    np.testing.assert_allclose(path(x), y, rtol=0, atol=1e-10)  # the last knot by the polynomial of the last piece
    ref = CubicSpline(x, y)
    rng = np.random.default_rng(1)
    at = np.concatenate([x, rng.uniform(x[0], x[-1], 200), [x[0] - 0.1, x[-1] + 0.1]])
    for order in (0, 1, 2):
        want = ref(at, order)
        np.testing.assert_allclose(path(at, order), want, rtol=0, atol=1e-11 * np.abs(want).max())
    assert path(x[1], 1).shape == (4,) and path(x, 2).shape == (n, 4)
    if n >= 4:
        mid = 0.5 * (x[1:] + x[:-1])
        eps = 0.25 * np.diff(x)
        third = (path(mid + eps, 2) - path(mid - eps, 2)) / (2 * eps)[:, None]  # exact: f'' is linear per piece
        scale = np.abs(third).max()
        np.testing.assert_allclose(third[0], third[1], rtol=0, atol=1e-8 * scale)
        np.testing.assert_allclose(third[-1], third[-2], rtol=0, atol=1e-8 * scale)
        inner = x[1:-1]
        for order in (1, 2):  # continuity of f' and f'' at the interior knots, from both sides
            left = path(inner - 1e-9 * np.diff(x)[:-1], order)
            np.testing.assert_allclose(left, path(inner, order), rtol=0, atol=1e-6 * np.abs(path(x, order)).max())


def _plan_paths():
    """Actuator paths of real plans: the shipped scenes' first queries."""
    from trunkplan import locations
    from trunkplan.planner.plan import plan
    from trunkplan.planner.scene import load_scene

    out = []
    for name in ("quad-curl", "fig1-hold-tip", "narrow-window"):
        scene = load_scene(locations.scene_file(name))
        res = plan(scene, scene.queries[0], seed=1)
        assert res.status == "SUCCESS", (name, res.detail)
        S, K, P = (np.array([[sec[f] for sec in w.sections] for w in res.trajectory]) for f in ("s", "kappa", "phi"))
        out.append((name, scene.robot, actuator_paths(scene.robot, S, K, P)))
    return out


def _toppra_reference(L: np.ndarray, speed: float, accel: float) -> np.ndarray:
    """toppra's documented use, built afresh: SplineInterpolator (scipy) through the waypoints at
    their cumulative distances, new joint limit constraints, TOPPRA, times from the velocities."""
    import toppra
    import toppra.algorithm
    import toppra.constraint

    ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(L, axis=0), axis=1))])
    dof = L.shape[1]
    cons = [toppra.constraint.JointVelocityConstraint(np.tile([-speed, speed], (dof, 1))),
            toppra.constraint.JointAccelerationConstraint(np.tile([-accel, accel], (dof, 1)))]
    inst = toppra.algorithm.TOPPRA(cons, toppra.SplineInterpolator(ss, L), gridpoints=ss)
    sd = np.maximum(inst.compute_parameterization(0.0, 0.0)[1], 0.0)
    return np.concatenate([[0.0], np.cumsum(2.0 * np.diff(ss) / (sd[1:] + sd[:-1]))])


def test_toppra_times_with_the_numpy_path_equal_the_scipy_path():
    """TOPP-RA (seidel) on the numpy spline with the shared constraints, and toppra used afresh on
    its own SplineInterpolator (scipy): the same waypoint times on plans of shipped scenes and on
    the bending path above, call after call."""
    from trunkplan.planner.timing import _toppra_times

    paths = _plan_paths()
    robot = load_robot("octarm-vi")
    u = np.linspace(0.0, 1.0, 120)[:, None]
    s = 0.35 + 0.05 * np.sin(np.pi * u) * np.array([1.0, -0.5, 0.3])
    kappa = np.abs(3.0 * np.sin(2 * np.pi * u) * np.array([1.0, 0.8, 0.6]))
    phi = np.pi * u * np.array([1.0, -1.0, 2.0])
    paths.append(("bending", robot, actuator_paths(robot, s, kappa, phi)))
    for name, robot, L in paths:
        assert np.all(np.linalg.norm(np.diff(L, axis=0), axis=1) > 1e-12), name  # no duplicates to drop
        speed, accel = robot.actuators.speed, robot.actuators.acceleration
        fast = _toppra_times(L, speed, accel)
        ref = _toppra_reference(L, speed, accel)
        assert fast is not None and len(fast) == len(L) >= 10, name
        assert np.all(np.diff(fast) >= 0) and fast[-1] > 0, name
        np.testing.assert_allclose(fast, ref, rtol=1e-9, atol=1e-12, err_msg=name)
        np.testing.assert_array_equal(_toppra_times(L, speed, accel), fast)  # the shared constraints keep no state
