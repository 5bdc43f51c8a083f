import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from tests.kin_helpers import same_section
from trunkplan.kinematics import (
    Section,
    SectionLimits,
    UnreachableError,
    base2tip,
    rotation_from_section,
    section_from_point,
    tip_from_section,
)
from trunkplan.kinematics.batch import rotations_from_sections

angles = st.floats(-math.pi, math.pi)
lengths = st.floats(0.05, 2.0)


def rodrigues(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def test_known_tips():
    # straight section of length 0.4
    assert np.allclose(tip_from_section(Section(0.4, 0.0, 1.0)), [0, 0, 0.4])
    # quarter circle of radius 1 bending toward +x: ends at (1, 0, 1)
    assert np.allclose(tip_from_section(Section(math.pi / 2, 1.0, 0.0)), [1, 0, 1])
    # half circle toward +y, radius 0.5: ends at (0, 1, 0)
    assert np.allclose(tip_from_section(Section(math.pi / 2, 2.0, math.pi / 2)), [0, 1, 0], atol=1e-15)


@given(lengths, st.floats(0.0, 2 * math.pi - 0.1), angles)
def test_rotation_is_paper_axis_angle(s, theta, phi):
    sec = Section(s, theta / s, phi)
    R = rotation_from_section(sec)
    assert np.allclose(R, rodrigues([-math.sin(phi), math.cos(phi), 0], theta), atol=1e-12)
    # the end tangent is the arc's derivative at its end
    h = 1e-6
    d = (tip_from_section(Section(s + h, sec.kappa, phi)) - tip_from_section(Section(s - h, sec.kappa, phi))) / (2 * h)
    assert np.allclose(R[:, 2], d, atol=1e-6)


def test_tip_is_continuous_at_zero_curvature():
    for k in (0.0, 1e-12, 1e-8, 1e-5, 1e-3):
        expect = [2 * math.sin(k * 0.25) ** 2 / k if k else 0.0, 0, math.sin(k * 0.5) / k if k else 0.5]
        assert np.allclose(tip_from_section(Section(0.5, k, 0.0)), expect, atol=1e-12)


@given(lengths, st.floats(0.0, 2 * math.pi - 0.05), angles)
def test_round_trip_through_forward(s, theta, phi):
    sec = Section(s, theta / s, phi)
    back = section_from_point(tip_from_section(sec))
    assert same_section(sec, back, atol=1e-7)
    assert 0 <= back.theta < 2 * math.pi


@given(lengths, st.floats(0.0, 2 * math.pi - 0.05), angles, st.floats(0.0, 1.5))
def test_round_trip_with_dead_length(s, theta, phi, d):
    """Boundary convention: the end of the dead piece determines the section uniquely."""
    sec = Section(s, theta / s, phi)
    end = base2tip(sec, d)[:3, 3]
    back = section_from_point(end, dead_length=d)
    assert np.allclose(base2tip(back, d)[:3, 3], end, atol=1e-9)
    assert same_section(sec, back, atol=1e-6)


def test_equations_1_to_3_values():
    # P = (1, 1, 1): φ = π/4, κ = 2√2/3 (eq. 2), θ = acos(1 − κ√2) (eq. 3, z > 0)
    sec = section_from_point([1, 1, 1])
    kappa = 2 * math.sqrt(2) / 3
    assert sec.phi == pytest.approx(math.pi / 4)
    assert sec.kappa == pytest.approx(kappa)
    assert sec.theta == pytest.approx(math.acos(1 - kappa * math.sqrt(2)))
    # z <= 0 takes the other branch of eq. (3)
    sec = section_from_point([1, 0, -0.5])
    kappa = 2 / 1.25
    assert sec.theta == pytest.approx(2 * math.pi - math.acos(1 - kappa))


def test_special_cases():
    sec = section_from_point([0, 0, 0.7], phi_hint=1.25)
    assert (sec.s, sec.kappa, sec.phi) == (0.7, 0.0, 1.25)
    assert section_from_point([0, 0, 0.7]).phi == 0.0
    with pytest.raises(UnreachableError, match="origin"):
        section_from_point([0, 0, 0])
    with pytest.raises(UnreachableError, match="-z axis"):
        section_from_point([0, 0, -0.3])
    with pytest.raises(ValueError, match="point"):
        section_from_point([0, 0, float("nan")])
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        section_from_point([1, 2])
    with pytest.raises(UnreachableError, match="dead length"):
        section_from_point([0, 0, 0.1], dead_length=0.2)
    assert issubclass(UnreachableError, ValueError)


def test_near_axis_is_continuous():
    for eps in (1e-3, 1e-6, 1e-9, 1e-12):
        sec = section_from_point([eps, 0, 0.5])
        assert sec.s == pytest.approx(0.5, abs=2e-6)
        assert sec.kappa == pytest.approx(0.0, abs=1e-2)


def test_limits():
    lim = SectionLimits(0.3, 0.45, 4.5)
    assert lim.contains(Section(0.3, 4.5, 0))
    assert not lim.contains(Section(0.29, 0, 0))
    assert not lim.contains(Section(0.4, 4.6, 0))
    with pytest.raises(ValueError):
        SectionLimits(0.5, 0.4, 1)


def test_batch_rotation_equals_single(rng):
    s, k, p = rng.uniform(0.1, 1, 5), rng.uniform(0, 5, 5), rng.uniform(-3, 3, 5)
    R = rotations_from_sections(s, k, p)
    for i in range(5):
        assert np.allclose(R[i], rotation_from_section(Section(s[i], k[i], p[i])))


@pytest.mark.parametrize(
    "theta", [0.0, 1e-12, 1e-9, 1e-5, math.pi - 1e-6, math.pi, math.pi + 1e-6, 2 * math.pi - 1e-2, 2 * math.pi - 1e-3]
)
@pytest.mark.parametrize("dead", [0.0, 0.05, 0.6])
def test_round_trip_at_critical_angles(theta, dead):
    """θ near 0, near π (the tip level with the base) and up to nearly 2π (a near-full curl)."""
    for phi in (-2.0, 0.0, 1.0, math.pi):
        sec = Section(0.4, theta / 0.4, phi)
        end = base2tip(sec, dead)[:3, 3]
        back = section_from_point(end, phi_hint=phi, dead_length=dead)
        assert np.allclose(base2tip(back, dead)[:3, 3], end, atol=1e-9)
        assert back.s == pytest.approx(0.4, rel=1e-6)
        assert back.theta == pytest.approx(theta, abs=1e-6)
