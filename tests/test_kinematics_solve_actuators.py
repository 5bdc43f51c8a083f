import math

import numpy as np
import pytest
from tests.kin_helpers import same_section
from trunkplan.kinematics import (
    Section,
    SectionLimits,
    actuator_lengths,
    actuator_lengths_from_sections,
    forward,
    r1_bounds,
    section_from_actuator_lengths,
    sections_from_actuator_lengths,
    solve,
)

LIMITS = [SectionLimits(0.30, 0.45, 4.5), SectionLimits(0.25, 0.40, 6.0), SectionLimits(0.20, 0.35, 8.0)]


def test_solve_round_trips_through_forward(rng):
    links = np.array([0.36, 0.31, 0.27])
    dead = np.array([0.03, 0.025, 0.02])
    for _ in range(200):
        tip = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.4, 0.9)])
        lo, hi = r1_bounds(tip, links)
        sol = solve(tip, links, rng.uniform(lo, hi), rng.uniform(-3, 3), rng.uniform(-3, 3), dead, LIMITS)
        f = forward(sol.sections, dead)
        assert np.allclose(f.boundaries, sol.endpoints, atol=1e-9)
        assert np.allclose(f.tip, tip, atol=1e-9)
        flags = tuple(lim.contains(s) for lim, s in zip(LIMITS, sol.sections, strict=True))
        assert sol.within_limits == flags and sol.valid == all(flags)


def test_solve_reports_out_of_limit_postures():
    # a tight fold of section 1 needs curvature far beyond 4.5 1/m
    tip = np.array([0.3, 0.0, 0.2])
    links = np.array([0.36, 0.31, 0.27])
    lo, hi = r1_bounds(tip, links)
    sol = solve(tip, links, lo, 0.0, math.pi, limits=LIMITS)
    assert sol.within_limits is not None and not sol.valid
    assert solve(tip, links, lo, 0.0, math.pi).within_limits is None


@pytest.mark.parametrize("angles_deg", [[90, 210, 330], [0, 120, 240], [0, 90, 180, 270], [10, 100, 250]])
def test_actuator_round_trip(rng, angles_deg):
    angles = np.radians(angles_deg)
    for _ in range(100):
        s = rng.uniform(0.2, 0.5)
        sec = Section(s, rng.uniform(0, 6) if rng.random() > 0.1 else 0.0, rng.uniform(-math.pi, math.pi))
        L = actuator_lengths(sec, 0.03, angles)
        # l_i = s (1 − κ d cos(σ_i − φ))
        assert np.allclose(L, sec.s * (1 - sec.kappa * 0.03 * np.cos(angles - sec.phi)))
        back = section_from_actuator_lengths(L, 0.03, angles, phi_hint=sec.phi)
        assert same_section(sec, back, atol=1e-9)


def test_actuator_inverse_continuous_through_straight():
    angles = np.radians([90, 210, 330])
    prev = None
    for k in np.linspace(-1e-3, 1e-3, 41):  # signed curvature along one direction
        sec = Section(0.4, abs(k), 0.3 if k >= 0 else 0.3 + math.pi)
        L = actuator_lengths(sec, 0.03, angles)
        back = section_from_actuator_lengths(L, 0.03, angles)
        tip = forward([back]).tip
        if prev is not None:
            assert np.linalg.norm(tip - prev) < 1e-5
        prev = tip
    S, K, P = sections_from_actuator_lengths(np.full(3, 0.4), 0.03, angles, phi_hint=0.7)
    assert (float(S), float(K), float(P)) == (pytest.approx(0.4), 0.0, 0.7)


def test_actuator_batch_and_errors(rng):
    angles = np.radians([0, 120, 240])
    s, k, p = rng.uniform(0.2, 0.5, (4, 3)), rng.uniform(0, 5, (4, 3)), rng.uniform(-3, 3, (4, 3))
    L = actuator_lengths_from_sections(s, k, p, 0.03, angles)
    assert L.shape == (4, 3, 3)
    S, K, P = sections_from_actuator_lengths(L, 0.03, angles)
    assert np.allclose(S, s) and np.allclose(K, k)
    with pytest.raises(ValueError, match="degenerate"):
        actuator_lengths(Section(0.3, 1, 0), 0.03, np.radians([0, 180, 360]))
    with pytest.raises(ValueError, match="angles"):
        actuator_lengths(Section(0.3, 1, 0), 0.03, np.radians([0, 180]))
    with pytest.raises(ValueError, match="ring_radius"):
        actuator_lengths(Section(0.3, 1, 0), -0.03, angles)


def test_one_sections_lengths_refuse_what_no_section_has():
    # a NaN bend gave [nan, nan, nan]; a bend of 1000 1/m a negative actuator length, and negative
    # lengths back gave a section 0.1 m long bent at 133 1/m; a tuple an AttributeError
    angles = np.radians([0, 120, 240])
    for bad, words in ((Section(0.3, float("nan"), 0), "kappa: expected a finite number"),
                       (Section(-0.3, 1.0, 0), "s: expected a positive arc length"),
                       (Section(0.3, 1e3, 0), "kappa: a bend of 1000 1/m makes an actuator")):
        with pytest.raises(ValueError, match=words):
            actuator_lengths(bad, 0.03, angles)
    with pytest.raises(ValueError, match="lengths: expected positive actuator lengths"):
        section_from_actuator_lengths([-0.3, 0.3, 0.3], 0.03, angles)
    # a tuple is a section too, as forward takes one; and the inverse gives it back
    L = actuator_lengths((0.3, 1.0, 0.5), 0.03, angles)
    back = section_from_actuator_lengths(L, 0.03, angles)
    assert (back.s, back.kappa, back.phi) == pytest.approx((0.3, 1.0, 0.5), abs=1e-12)
    # the planner's bad numbers name their argument
    from trunkplan import locations
    from trunkplan.planner.plan import plan
    from trunkplan.planner.scene import load_scene

    scene = load_scene(locations.scene_file("fig1-hold-tip"))
    for kw, words in (({"seed": -1}, "seed: expected a whole number 0..4294967295, got -1"),
                      ({"attempts": 0}, "attempts: expected a whole number 1..8, got 0"),
                      ({"attempts": 2.5}, "attempts: expected a whole number 1..8, got 2.5")):
        with pytest.raises(ValueError, match=words):
            plan(scene, scene.queries[0], **kw)
    from trunkplan.kinematics.direction import solve_direction

    with pytest.raises(ValueError, match=r"count: expected a whole number 1..1000000, got 1.5"):
        solve_direction(scene.robot, [0.3, 0.0, 0.9], [0.0, 0.0, 1.0], count=1.5)
    with pytest.raises(TypeError, match="robot: expected a Robot"):  # (it was "'str' object has no attribute 'n'")
        solve_direction("octarm-vi", [0.3, 0.0, 0.9], [0.0, 0.0, 1.0])
