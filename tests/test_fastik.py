"""The compiled batch IK (planner.fastik) against the kinematics' numpy path, on the same inputs."""

import numpy as np
import pytest
from trunkplan import kinematics as K
from trunkplan.kinematics import SectionLimits
from trunkplan.planner import fastik

LIMITS = [SectionLimits(0.30, 0.45, 4.5), SectionLimits(0.25, 0.40, 6.0), SectionLimits(0.20, 0.35, 8.0)]
LINKS = np.array([0.38, 0.33, 0.28])
DEAD = np.array([0.03, 0.025, 0.02])


def _same(a: K.BatchSolution, b: K.BatchSolution) -> None:
    np.testing.assert_array_equal(a.exists, b.exists)
    np.testing.assert_array_equal(a.valid, b.valid)
    assert (a.within_limits is None) == (b.within_limits is None)
    if a.within_limits is not None:
        np.testing.assert_array_equal(a.within_limits, b.within_limits)
    for f in ("s", "kappa", "phi", "endpoints"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y))
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12, equal_nan=True)


@pytest.mark.parametrize("lead", [(), (1,), (500,), (4, 25)])
def test_solve_many_equals_the_numpy_path(rng, lead):
    # tips in and beyond reach, redundancies in and beyond their bounds: valid, out-of-limit and absent solutions
    tips = rng.normal([0.1, 0.0, 0.8], 0.35, lead + (3,))
    r1 = rng.uniform(0.0, 0.9, lead)
    t1, t2 = rng.uniform(-np.pi, np.pi, lead), rng.uniform(-np.pi, np.pi, lead)
    ref = K.solve_many(tips, LINKS, r1, t1, t2, dead_lengths=DEAD, limits=LIMITS)
    got = fastik.solve_many(tips, LINKS, r1, t1, t2, dead_lengths=DEAD, limits=LIMITS)
    _same(got, ref)
    if ref.valid.size > 100:
        assert 0 < ref.valid.sum() < ref.valid.size and (~ref.exists).any()  # every kind was compared


@pytest.mark.parametrize("n", [1, 2, 4, 6])
def test_solve_chain_many_equals_the_numpy_path_for_any_section_count(rng, n):
    B = 400
    links = rng.uniform(0.15, 0.4, (B, n))
    # tips reachable by construction: forward kinematics of random sections
    S = rng.uniform(0.2, 0.4, (B, n))
    Kp = rng.uniform(0.0, 4.0, (B, n))
    P = rng.uniform(-np.pi, np.pi, (B, n))
    F = K.frames_from_sections(S, Kp, P)
    tips = F[:, -1, :3, 3]
    radii = rng.uniform(0.05, 0.8, (B, max(n - 2, 0)))
    dih = rng.uniform(-np.pi, np.pi, (B, max(n - 1, 0)))
    dead = np.full(n, 0.01)
    hints = rng.uniform(-1, 1, (B, n))
    ref = K.solve_chain_many(tips, links, radii, dih, dead, phi_hints=hints)
    got = fastik.solve_chain_many(tips, links, radii, dih, dead, phi_hints=hints)
    _same(got, ref)


def test_special_points_and_errors_match():
    # on the axis (the phi hint is used), at the origin, straight up
    tips = np.array([[0.0, 0.0, 0.99], [0.0, 0.0, 0.0], [1e-14, 0.0, 0.5], [0.2, 0.1, 0.7]])
    for args in [(tips, LINKS, 0.5, 0.0, 0.0), (tips, LINKS, 0.5, 1.0, -2.0)]:
        _same(fastik.solve_many(*args, dead_lengths=DEAD, phi_hints=[0.3, 0.3, 0.3]),
              K.solve_many(*args, dead_lengths=DEAD, phi_hints=[0.3, 0.3, 0.3]))
    for bad in (np.zeros((2, 2)), [[np.nan, 0, 1]]):
        with pytest.raises(ValueError) as ours:
            fastik.solve_many(bad, LINKS, 0.5, 0, 0)
        with pytest.raises(ValueError) as theirs:
            K.solve_many(bad, LINKS, 0.5, 0, 0)
        assert str(ours.value) == str(theirs.value)


def test_kinematics_stays_numpy_only():
    import subprocess
    import sys

    code = "import sys, trunkplan.kinematics; print(sorted(m for m in sys.modules if m.startswith(('numba', 'scipy'))))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
