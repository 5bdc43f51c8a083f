"""OctArm model: actuator layouts, pressures and calibration, limits, robot files."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from trunkplan.formats import InputError, load_robot
from trunkplan.hardware.demo import example_robot
from trunkplan.hardware.errors import LimitViolation
from trunkplan.hardware.model import OctArmModel
from trunkplan.kinematics import ActuatorSpec, Robot, SectionSpec

LAYOUTS = [(90, 210, 330), (0, 120, 240), (0, 90, 180, 270), (10, 100, 250)]


def robot_with(angles, calibration=None) -> Robot:
    base = example_robot()
    act = base.actuators
    return Robot(base.name, base.sections, ActuatorSpec(tuple(angles), act.ring_radius, act.pressure_kpa,
                                                        act.speed, act.acceleration, calibration))


def random_postures(robot: Robot, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = np.empty((count, robot.n, 3))
    for i, sec in enumerate(robot.sections):
        q[:, i, 0] = rng.uniform(sec.s_min, sec.s_max, count)
        q[:, i, 1] = rng.uniform(0.05, sec.kappa_max, count)
        q[:, i, 2] = rng.uniform(-math.pi, math.pi, count)
    return q


@pytest.mark.parametrize("angles", LAYOUTS, ids=lambda a: "/".join(map(str, a)))
def test_round_trip_through_lengths(angles):
    model = OctArmModel(robot_with(angles))
    q = random_postures(model.robot, 200, seed=len(angles))
    L = model.lengths_from_sections(q)
    assert L.shape == (200, 3, len(angles))
    back = model.sections_from_lengths(L)
    np.testing.assert_allclose(back[..., :2], q[..., :2], rtol=0, atol=1e-12)
    dphi = np.angle(np.exp(1j * (back[..., 2] - q[..., 2])))
    np.testing.assert_allclose(dphi, 0.0, atol=1e-9)


@pytest.mark.parametrize("angles", LAYOUTS, ids=lambda a: "/".join(map(str, a)))
def test_round_trip_through_straight(angles):
    """Bend in direction φ, pass straight, bend the other way: lengths and inverse are continuous."""
    model = OctArmModel(robot_with(angles))
    lam = np.linspace(-1.0, 1.0, 21)  # lam = 0 is exactly straight
    phi = 0.7
    theta = 0.9 * lam  # signed bending angle of each section along direction phi
    q = np.zeros((lam.size, 3, 3))
    q[..., 0] = [0.36, 0.31, 0.27]
    q[..., 1] = (np.abs(theta)[:, None] / q[..., 0])
    q[..., 2] = np.where(theta >= 0, phi, phi + math.pi)[:, None]
    L = model.lengths_from_sections(q)
    # l is linear in (s, θ cos φ, θ sin φ), which is linear in lam here: second differences vanish.
    np.testing.assert_allclose(np.diff(L, 2, axis=0), 0.0, atol=1e-15)
    back = model.sections_from_lengths(L, phi_hint=[0.25, 0.25, 0.25])
    straight = back[10]
    np.testing.assert_allclose(straight[:, 0], [0.36, 0.31, 0.27], atol=1e-15)
    np.testing.assert_array_equal(straight[:, 1], 0.0)
    np.testing.assert_array_equal(straight[:, 2], 0.25)  # φ undefined: the hint is kept
    np.testing.assert_allclose(back[..., 1], q[..., 1], atol=1e-12)


def test_lengths_match_geometry_of_a_bend_toward_an_actuator():
    """Bending toward σ1 = 90°: actuator 1 is inside the bend, s(1 − κd); the others s(1 + κd/2)."""
    model = OctArmModel(robot_with((90, 210, 330)))
    s, kappa, d = 0.4, 2.0, 0.033
    q = np.array([[s, kappa, math.pi / 2], [0.3, 0.0, 0.0], [0.25, 0.0, 0.0]])
    L = model.lengths_from_sections(q)
    np.testing.assert_allclose(L[0], [s * (1 - kappa * d), s * (1 + kappa * d / 2), s * (1 + kappa * d / 2)],
                               rtol=1e-14)
    np.testing.assert_allclose(L[1:], [[0.3] * 3, [0.25] * 3], rtol=1e-15)


def test_default_calibration_maps_length_range_onto_pressure_range():
    model = OctArmModel(example_robot())
    assert model.calibration.assumed
    # base: s in [0.30, 0.45], κ_max 4.5, d 0.033 -> lengths in [0.30·(1 − 0.1485), 0.45·(1 + 0.1485)]
    lmin, lmax = 0.30 * (1 - 4.5 * 0.033), 0.45 * (1 + 4.5 * 0.033)
    np.testing.assert_allclose([model.length_min[0, 0], model.length_max[0, 0]], [lmin, lmax], rtol=1e-14)
    p = model.pressures_from_lengths(np.array([[lmin] * 3, [0.3] * 3, [0.25] * 3]))
    np.testing.assert_allclose(p[0], 0.0, atol=1e-9)
    straight_mid = model.pressures_from_lengths(np.full((3, 3), 0.3))
    np.testing.assert_allclose(straight_mid[0], 800 * (0.3 - lmin) / (lmax - lmin), rtol=1e-12)
    L = model.lengths_from_pressures(model.pressures_from_lengths(np.full((3, 3), 0.31)))
    np.testing.assert_allclose(L, 0.31, rtol=1e-14)


def test_pressures_saturate_to_the_range():
    model = OctArmModel(example_robot())
    at_max = model.lengths_from_pressures(np.full((3, 3), 800.0))
    np.testing.assert_allclose(model.lengths_from_pressures(np.full((3, 3), 950.0)), at_max)
    np.testing.assert_allclose(model.lengths_from_pressures(np.full((3, 3), -50.0)), model.length_min.repeat(3, 1))
    too_long = model.length_max.repeat(3, 1) + 0.01
    assert np.all(model.pressures_from_lengths(too_long) > 800)
    np.testing.assert_array_equal(model.pressures_from_lengths(too_long, saturate=True), 800.0)


def test_calibration_from_robot_file_per_section_and_per_actuator():
    cal = {"model": "affine", "gain_kpa_per_m": [2000.0, 2500.0, 3000.0],
           "offset_kpa": [[-500.0, -510.0, -520.0], [-400.0, -400.0, -400.0], [-300.0, -300.0, -300.0]]}
    model = OctArmModel(robot_with((90, 210, 330), cal))
    assert not model.calibration.assumed
    p = model.pressures_from_lengths(np.full((3, 3), 0.4))
    np.testing.assert_allclose(p[0], [300.0, 290.0, 280.0])
    np.testing.assert_allclose(p[1:, 0], [600.0, 900.0])


@pytest.mark.parametrize(("cal", "message"), [
    ({"gain_kpa_per_m": [1.0, 2.0], "offset_kpa": 0.0}, "gain_kpa_per_m: expected a number, 3 numbers"),
    ({"gain_kpa_per_m": -1.0, "offset_kpa": 0.0}, "expected positive gains"),
    ({"gain_kpa_per_m": 1.0}, "offset_kpa: missing"),
    ({"model": "spline", "gain_kpa_per_m": 1.0, "offset_kpa": 0.0}, "only 'affine'"),
])
def test_bad_calibration_names_the_field(cal, message):
    with pytest.raises(ValueError, match=message):
        OctArmModel(robot_with((90, 210, 330), cal))


def test_limit_checks_name_the_actuator():
    model = OctArmModel(example_robot())
    L = np.full((5, 3, 3), 0.3)
    L[3, 1, 2] = 0.5  # middle section, actuator 3 (330°), too long
    with pytest.raises(LimitViolation, match=r"waypoint 3: section 2 actuator 3 \(330°\): length 0.5000 m"):
        model.check_lengths(L, "waypoint")
    P = np.full((3, 3), 100.0)
    P[0, 1] = 812.5
    with pytest.raises(LimitViolation, match=r"section 1 actuator 2 \(210°\): pressure 812.5 kPa outside \[0, 800\]"):
        model.check_pressures(P)
    q = np.array([[[0.38, 0.0, 0.0], [0.33, 6.5, 0.0], [0.28, 0.0, 0.0]]])
    with pytest.raises(LimitViolation, match=r"waypoint 0: section 2: kappa = 6.5000 1/m outside \[0, 6\]"):
        model.check_sections(q)
    ok = [[x.limits.s_min, 0.0, 0.0] for x in model.robot.sections]
    q2 = np.array([ok, ok[:2] + [[9.0, 99.0, 0.0]]])
    with pytest.raises(LimitViolation, match=r"waypoint 1: section 3: s = 9.0000 m outside"):
        model.check_sections(q2)  # both fields out: the arc length is named first
    lim = [sec.limits for sec in model.robot.sections]
    model.check_sections(np.array([[[x.s_max, x.kappa_max, 1.0] for x in lim]]))  # limit-exact is allowed
    t = np.array([0.0, 0.1])
    L2 = np.stack([np.full((3, 3), 0.3), np.full((3, 3), 0.3)])
    L2[1, 2, 0] += 0.02  # 0.2 m/s against 0.10 m/s
    with pytest.raises(LimitViolation, match=r"waypoint 0->1 .*section 3 actuator 1 \(90°\): speed 0.200 m/s"):
        model.check_speeds(t, L2)
    model.check_lengths(model.length_max.repeat(3, 1))  # limit-exact is allowed


def test_robot_file_round_trip_and_errors(tmp_path):
    robot = example_robot()
    doc = {"format": "trunkplan-robot/1", "name": robot.name,
           "sections": [{"name": s.name, "length": [s.s_min, s.s_max], "max_curvature": s.kappa_max,
                         "radius": s.radius, "dead_length": s.dead_length} for s in robot.sections],
           "actuators": {"angles_deg": [90, 210, 330], "ring_radius": [0.033, 0.027, 0.021],
                         "pressure_kpa": [0, 800], "speed": 0.1, "acceleration": 0.5}}
    path = tmp_path / "octarm-vi.yaml"
    path.write_text(yaml.safe_dump(doc))
    loaded = load_robot(path)
    assert loaded.sections == robot.sections
    assert loaded.actuators == robot.actuators
    doc["actuators"]["ring_radius"] = [0.033, 0.027]
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(InputError, match=r"octarm-vi.yaml: actuators.ring_radius: expected 3 radii"):
        load_robot(path)
    doc["actuators"]["ring_radius"] = [0.033, 0.027, 0.021]
    doc["actuators"]["calibration"] = {"gain_kpa_per_m": "x", "offset_kpa": 0}
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(InputError, match=r"actuators.calibration.gain_kpa_per_m: "):
        load_robot(path)
    with pytest.raises(InputError, match=r"nope.yaml: file not found"):
        load_robot(tmp_path / "nope.yaml")


def test_model_needs_actuators():
    bare = Robot("bare", (SectionSpec("a", 0.3, 0.4, 4.0, 0.05),))
    with pytest.raises(ValueError, match="no 'actuators' section"):
        OctArmModel(bare)


def _slow_trajectory(robot: Robot, duration: float, waypoints: int = 40):
    from trunkplan.hardware.trajectory import Trajectory

    q = random_postures(robot, waypoints, seed=5)
    return Trajectory(np.linspace(0.0, duration, waypoints), q)


def test_setpoints_in_blocks_are_the_setpoints_of_the_one_sampler():
    """The service streams a plan's setpoints block by block; joined, the blocks are exactly what
    the executor samples at once (times, lengths and pressures, bit for bit)."""
    from trunkplan.hardware.trajectory import iter_setpoints, sample_setpoints

    robot = robot_with(LAYOUTS[2])
    model, traj = OctArmModel(robot), _slow_trajectory(robot, 12.345)
    whole = sample_setpoints(model, traj, 97.0)
    count, blocks = iter_setpoints(model, traj, 97.0, block_values=12 * 100 + 5)  # 100 setpoints a block
    blocks = list(blocks)
    assert count == len(whole) == math.ceil(12.345 * 97.0) + 1 and len(blocks) == math.ceil(count / 100)
    assert {len(b) for b in blocks[:-1]} == {100}
    for name in ("t", "lengths", "pressures"):
        assert np.array_equal(np.concatenate([getattr(b, name) for b in blocks]), getattr(whole, name)), name
    assert whole.t[-1] == traj.t[-1]
    assert np.allclose(whole.lengths[-1], model.lengths_from_sections(traj.sections[-1:])[0])


def test_streaming_a_long_plan_holds_one_block_not_the_plan():
    """A plan of 800 000 setpoints (~115 MB sampled at once) streams in blocks of ~2 MiB: taking
    the first two blocks allocates a few MiB (numpy reports its buffers to tracemalloc)."""
    import tracemalloc

    from trunkplan.hardware.trajectory import iter_setpoints, sample_lengths

    robot = example_robot()
    model, traj = OctArmModel(robot), _slow_trajectory(robot, 7999.99)
    tracemalloc.start()
    try:
        count, blocks = iter_setpoints(model, traj, 100.0)
        first = [next(blocks), next(blocks)]
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        sample_lengths(traj.t, model.lengths_from_sections(traj.sections), 100.0)  # the control: all at once
        _, whole_peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert count == 800_000 and len(first[0]) == (1 << 18) // 9
    assert peak < 16 * 2**20, f"{peak / 2**20:.1f} MiB for two blocks"
    assert whole_peak > 50 * 2**20, "the control: sampling the whole plan at once takes its size"


def test_the_setpoint_bound_counts_actuator_values():
    """The bound is on setpoints x actuators: 1 000 000 setpoints of 3 x 3 actuators, proportionally
    fewer for a robot with more (16 a section would otherwise take 5x the memory), refused before
    anything is sampled, naming rate_hz."""
    from trunkplan.hardware.trajectory import MAX_SETPOINTS, TooManySetpoints, iter_setpoints, sample_setpoints

    assert MAX_SETPOINTS == 1_000_000
    many = robot_with(tuple(22.5 * i for i in range(16)))  # 16 actuators a section, 48 in all
    model = OctArmModel(many)
    fine = _slow_trajectory(many, (9_000_000 // 48 - 1) / 100.0)  # 187 500 setpoints at 100 Hz: the limit
    assert iter_setpoints(model, fine, 100.0)[0] == 9_000_000 // 48
    over = _slow_trajectory(many, 9_000_000 // 48 / 100.0)  # one more; far under 1 000 000
    for sample in (lambda: iter_setpoints(model, over, 100.0), lambda: sample_setpoints(model, over, 100.0)):
        with pytest.raises(TooManySetpoints, match=r"^rate_hz: .* 187501 setpoints at 100 Hz, over the limit of "
                                                    r"187500 for 48 actuators; lower the rate"):
            sample()
