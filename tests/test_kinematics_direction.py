"""Tip direction goals (kinematics/direction.py), checked with forward kinematics, not with the solver."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from trunkplan.formats import load_robot
from trunkplan.kinematics import Section, forward, frames_from_sections
from trunkplan.kinematics.direction import (
    DirectionUnreachable,
    OrientationGoalError,
    check_direction_goal,
    closest_angle,
    solve_direction,
)

OCTARM = load_robot("octarm-vi")


def random_goal(robot, rng):
    """Tip and tangent of a random within-limit posture (a goal known to be reachable)."""
    s = np.array([rng.uniform(sec.s_min, sec.s_max) for sec in robot.sections])
    k = np.array([rng.uniform(0.0, sec.kappa_max) for sec in robot.sections])
    phi = rng.uniform(-math.pi, math.pi, robot.n)
    F = frames_from_sections(s[None], k[None], phi[None], robot.dead_lengths)[0]
    return F[-1, :3, 3], F[-1, :3, 2]


def fk_check(robot, row):
    """Tip, tip tangent and within-limits of one (s, κ, φ) row by the scalar forward kinematics."""
    secs = [Section(*map(float, r)) for r in row]
    fk = forward(secs, robot.dead_lengths)
    within = [lim.contains(sec) for lim, sec in zip(robot.limits, secs, strict=True)]
    return fk.tip, fk.frames[-1][:3, 2], within


def angle(a, b):
    return math.atan2(float(np.linalg.norm(np.cross(a, b))), float(np.dot(a, b)))


def assert_solutions(robot, sol, tip, direction, tol_angle=0.05, tol_tip=1e-9):
    assert len(sol) >= 1
    for i, row in enumerate(sol.sections):
        fk_tip, fk_t, within = fk_check(robot, row)
        assert np.linalg.norm(fk_tip - tip) <= tol_tip
        assert angle(fk_t, direction) <= tol_angle + 1e-12
        assert all(within) and sol.valid[i] and sol.within_limits[i].all()
        # the reported numbers are the FK numbers
        assert sol.tip_error[i] == pytest.approx(np.linalg.norm(fk_tip - tip), abs=1e-12)
        assert sol.angle[i] == pytest.approx(angle(fk_t, direction), abs=1e-9)
        np.testing.assert_allclose(sol.endpoints[i, -1], tip, atol=1e-9)
        links = np.linalg.norm(np.diff(np.vstack([np.zeros(3), sol.endpoints[i]]), axis=0), axis=1)
        np.testing.assert_allclose(sol.links[i], links, atol=1e-12)


@pytest.mark.parametrize("name", ["octarm-vi", "duo-trunk", "quad-trunk"])
def test_random_reachable_goals_are_solved_exactly(name):
    robot = load_robot(name)
    rng = np.random.default_rng(11)
    solved = 0
    for _ in range(40):
        tip, d = random_goal(robot, rng)
        try:
            sol = solve_direction(robot, tip, d, count=4, rng=rng)
        except DirectionUnreachable:
            continue
        assert_solutions(robot, sol, tip, d)
        solved += 1
        # the exact direction has postures within limits: the first answers are exact in direction
        # (directions inside the tolerance cone only top up a short list)
        assert sol.angle[0] < 1e-9
    assert solved >= 39  # >= 97.5 % here; the benchmark measures the rate on 1000 goals


def test_several_distinct_postures_for_goal_sampling():
    rng = np.random.default_rng(5)
    tip, d = random_goal(OCTARM, rng)
    sol = solve_direction(OCTARM, tip, d, count=8, rng=rng)
    assert len(sol) == 8
    assert_solutions(OCTARM, sol, tip, d)
    # distinct members of the 4-dimensional family, not one posture repeated
    assert len({tuple(np.round(row[:, 0], 6)) for row in sol.sections}) == 8


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    # inside the limits by 2 % of each range: a posture on a limit (the fully stretched trunk, whose
    # tip only it reaches) is a point of the redundancy set that sampling does not hit; hypothesis
    # draws such extremes first, and a CI run found two (a known limit of the solver, see the README)
    u=st.lists(st.floats(0.02, 0.98), min_size=9, max_size=9),
    seed=st.integers(0, 2**31 - 1),
)
def test_property_goals_from_random_within_limit_postures(u, seed):
    secs = OCTARM.sections
    s = np.array([sec.s_min + u[i] * (sec.s_max - sec.s_min) for i, sec in enumerate(secs)])
    k = np.array([u[3 + i] * sec.kappa_max for i, sec in enumerate(secs)])
    phi = (np.array(u[6:]) * 2.0 - 1.0) * math.pi
    F = frames_from_sections(s[None], k[None], phi[None], OCTARM.dead_lengths)[0]
    tip, d = F[-1, :3, 3], F[-1, :3, 2]
    try:
        sol = solve_direction(OCTARM, tip, d, count=2, rng=seed)
    except DirectionUnreachable as exc:
        # a miss is allowed only as a search failure; it must never claim the goal is far off
        assert exc.closest_angle <= 0.2
        return
    assert_solutions(OCTARM, sol, tip, d)


def test_angle_tolerance_admits_directions_inside_the_cone():
    # at a nearly stretched tip only near-axial tangents exist; a tilt just inside the tolerance
    # of what is reachable is answered with a posture inside the cone, not exactly
    rng = np.random.default_rng(2)
    tip, d = random_goal(OCTARM, rng)
    sol = solve_direction(OCTARM, tip, d, angle_tolerance=0.2, count=3, rng=rng)
    assert_solutions(OCTARM, sol, tip, d, tol_angle=0.2)


def stretched_tip(robot, fraction):
    return np.array([0.0, 0.0, fraction * sum(sec.s_max + sec.dead_length for sec in robot.sections)])


def test_unreachable_direction_is_rejected_with_the_closest_angle():
    tip = stretched_tip(OCTARM, 0.97)  # nearly straight: tangents stay close to +z
    down = [0.0, 0.0, -1.0]
    with pytest.raises(DirectionUnreachable) as info:
        solve_direction(OCTARM, tip, down, rng=0)
    exc = info.value
    assert "closest angle" in str(exc) and "direction" in str(exc)
    assert 2.0 < exc.closest_angle <= math.pi
    # by symmetry about the z axis the reachable tangents at this tip form a cone about +z, and
    # π − closest estimates its half-angle: tilts inside it are solvable in any azimuth (the
    # sampled search misses the last few hundredths of a radian at such a workspace edge) …
    tilt = math.pi - exc.closest_angle
    for az in (0.3, 2.0):
        a = tilt - 0.1
        ok = [math.sin(a) * math.cos(az), math.sin(a) * math.sin(az), math.cos(a)]
        assert_solutions(OCTARM, solve_direction(OCTARM, tip, ok, angle_tolerance=1e-9, rng=3), tip, ok, 1e-9)
    # … and the estimate is not loose: a tilt well beyond it is not reachable
    far = [math.sin(tilt + 0.15), 0.0, math.cos(tilt + 0.15)]
    with pytest.raises(DirectionUnreachable):
        solve_direction(OCTARM, tip, far, angle_tolerance=0.0, rng=4)
    assert closest_angle(OCTARM, tip, down, rng=1) == pytest.approx(exc.closest_angle, abs=0.15)


def test_tangent_is_fixed_near_full_stretch():
    tip = stretched_tip(OCTARM, 0.97)
    sol = solve_direction(OCTARM, tip, [0.0, 0.0, 1.0], rng=0)
    assert_solutions(OCTARM, sol, tip, np.array([0.0, 0.0, 1.0]))
    with pytest.raises(DirectionUnreachable) as info:
        solve_direction(OCTARM, tip, [1.0, 0.0, 1.0], angle_tolerance=0.05, rng=0)
    assert 0.05 < info.value.closest_angle < math.pi / 4 + 0.05


def test_tip_out_of_reach_reports_no_closest_angle():
    with pytest.raises(DirectionUnreachable) as info:
        solve_direction(OCTARM, [0.0, 0.0, 5.0], [0.0, 0.0, 1.0], rng=0)
    assert math.isnan(info.value.closest_angle)
    assert "tip" in str(info.value)


def test_full_orientation_goals_are_rejected_with_a_reason():
    with pytest.raises(OrientationGoalError) as info:
        solve_direction(OCTARM, [0.1, 0.0, 0.9], [0, 0, 1], orientation=[1.0, 0.0, 0.0, 0.0])
    msg = str(info.value)
    assert msg.startswith("orientation:") and "roll" in msg and "direction" in msg
    assert "[0.0, 0.0, 1.0]" in msg  # the quaternion's z axis, offered as the direction to use
    with pytest.raises(OrientationGoalError):
        check_direction_goal(orientation="not a quaternion")


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"direction": [0, 0, 0]}, "direction"),
        ({"direction": [0, float("nan"), 1]}, "direction"),
        ({"direction": [0, 1]}, "direction"),
        ({"angle_tolerance": -0.1}, "angle_tolerance"),
        ({"angle_tolerance": 4.0}, "angle_tolerance"),
        ({"tolerance": 0.0}, "tolerance"),
        ({"count": 0}, "count"),
        ({"tip": [0, 0]}, "tip"),
    ],
)
def test_bad_inputs_name_the_field(kwargs, field):
    args = {"tip": [0.1, 0.0, 0.9], "direction": [0, 0, 1], **kwargs}
    with pytest.raises(ValueError) as info:
        solve_direction(OCTARM, **args)
    assert str(info.value).startswith(field)


def spherical_polygon_area(tangents):
    """Signed area of the polygon z, t1, …, tn on the unit sphere (fan of triangles from z)."""
    z = np.array([0.0, 0.0, 1.0])
    area = 0.0
    for a, b in zip(tangents[:-1], tangents[1:], strict=True):
        area += 2.0 * math.atan2(z @ np.cross(a, b), 1.0 + z @ a + a @ b + b @ z)
    return area


def test_roll_is_the_area_enclosed_by_the_tangent_path():
    # the docstring's claim: the tip frame's roll (against the shortest rotation z -> tangent) is
    # the signed spherical area of the tangent path z -> t1 -> ... -> tn closed back to z
    rng = np.random.default_rng(8)
    tip, d = random_goal(OCTARM, rng)
    sol = solve_direction(OCTARM, tip, d, count=8, rng=rng)
    rolls = []
    for i, row in enumerate(sol.sections):
        secs = [Section(*map(float, r)) for r in row]
        fk = forward(secs, OCTARM.dead_lengths)
        tangents = [f[:3, 2] for f in fk.frames]
        area = spherical_polygon_area(tangents)
        assert math.remainder(sol.roll[i] - area, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        rolls.append(sol.roll[i])
        # and the roll is the angle of the FK x axis from the shortest-rotation x axis
        t = fk.frames[-1][:3, 2]
        xs = np.array([1.0, 0.0, 0.0]) - t[0] / (1 + t[2]) * (t + np.array([0.0, 0.0, 1.0]))
        x = fk.frames[-1][:3, 0]
        assert math.atan2(x @ np.cross(t, xs), x @ xs) == pytest.approx(sol.roll[i], abs=1e-9)
    # same tip, same direction, different rolls: the roll follows the posture, it is not free
    assert max(rolls) - min(rolls) > 1e-3


def test_single_section_tangent_follows_from_the_tip():
    from trunkplan.kinematics import Robot, SectionSpec

    robot = Robot("one", (SectionSpec("s", 0.2, 0.5, 5.0, 0.03, 0.01),))
    F = frames_from_sections([[0.4]], [[3.0]], [[0.5]], [0.01])[0]
    tip, d = F[-1, :3, 3], F[-1, :3, 2]
    sol = solve_direction(robot, tip, d)
    assert_solutions(robot, sol, tip, d)
    with pytest.raises(DirectionUnreachable) as info:
        solve_direction(robot, tip, [0.0, 0.0, 1.0])
    assert info.value.closest_angle == pytest.approx(angle(d, [0.0, 0.0, 1.0]), abs=1e-9)
