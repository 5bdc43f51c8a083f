import numpy as np
import pytest
from tests.kin_helpers import random_sections, same_section
from trunkplan.kinematics import Section, base2tip, forward, sections_from_endpoints
from trunkplan.kinematics.batch import frames_from_sections


def test_forward_composes_section_transforms(rng):
    secs = random_sections(rng, 3)
    dead = [0.02, 0.05, 0.01]
    f = forward(secs, dead, points_per_section=8)
    T = np.eye(4)
    for i, sec in enumerate(secs):
        T = T @ base2tip(sec, dead[i])
        assert np.allclose(f.frames[i], T)
        assert np.allclose(f.boundaries[i], T[:3, 3])
        assert np.allclose(f.boundaries[i] - f.bending_ends[i], dead[i] * T[:3, 2])
    assert np.allclose(f.tip, f.boundaries[-1])
    assert np.allclose(f.backbone[0], 0) and np.allclose(f.backbone[-1], f.tip)
    assert f.backbone.shape == (1 + 3 * 8 + 3, 3)
    assert list(np.unique(f.backbone_section)) == [0, 1, 2]


def test_backbone_length_approaches_arc_length(rng):
    secs = random_sections(rng, 2, theta_max=3.0)
    f = forward(secs, points_per_section=400)
    polyline = np.linalg.norm(np.diff(f.backbone, axis=0), axis=1).sum()
    assert polyline == pytest.approx(sum(s.s for s in secs), rel=1e-4)


def test_straight_trunk():
    f = forward([Section(0.3, 0, 0), Section(0.2, 0, 1.0)], [0.05, 0.1])
    assert np.allclose(f.tip, [0, 0, 0.65])
    assert np.allclose(f.bending_ends, [[0, 0, 0.3], [0, 0, 0.55]])


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("convention", ["bending_ends", "boundaries"])
@pytest.mark.parametrize("with_dead", [False, True])
def test_sections_from_endpoints_round_trip(rng, n, convention, with_dead):
    for _ in range(40):
        secs = random_sections(rng, n, theta_max=2 * np.pi - 0.3)
        dead = rng.uniform(0.0, 0.2, n) if with_dead else None
        f = forward(secs, dead)
        pts = f.bending_ends if convention == "bending_ends" else f.boundaries
        back = sections_from_endpoints(pts, dead, convention=convention)
        for a, b in zip(secs, back, strict=True):
            assert same_section(a, b, atol=1e-6), (a, b)


def test_phi_hints_keep_straight_sections_direction():
    secs = [Section(0.3, 0, 0.7), Section(0.3, 2.0, 0.2)]
    f = forward(secs)
    back = sections_from_endpoints(f.bending_ends, phi_hints=[0.7, None])
    assert back[0].phi == 0.7


def test_errors_name_the_field():
    with pytest.raises(ValueError, match="convention"):
        sections_from_endpoints([[0, 0, 1]], convention="tips")
    with pytest.raises(ValueError, match="dead_lengths"):
        sections_from_endpoints([[0, 0, 1]], dead_lengths=[-1.0])
    with pytest.raises(ValueError, match="endpoints"):
        sections_from_endpoints([[0, 0, np.inf]])
    with pytest.raises(ValueError, match=r"sections\[1\]"):
        forward([Section(0.3, 0, 0), Section(-0.3, 0, 0)])


@pytest.mark.parametrize("lead", [(), (1,), (4,), (2, 3)])
def test_frames_from_sections_equals_forward(rng, lead):
    n = 3
    S = rng.uniform(0.1, 1.0, lead + (n,))
    K = rng.uniform(0, 5, lead + (n,))
    P = rng.uniform(-3, 3, lead + (n,))
    dead = np.array([0.01, 0.03, 0.0])
    F = frames_from_sections(S, K, P, dead)
    assert F.shape == lead + (n, 4, 4)
    for idx in np.ndindex(*lead):
        f = forward([Section(*v) for v in zip(S[idx], K[idx], P[idx], strict=True)], dead)
        assert np.allclose(F[idx], f.frames)
