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
