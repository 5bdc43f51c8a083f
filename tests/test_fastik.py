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


def test_three_section_chains_take_the_vectorized_loop_and_equal_the_numpy_path(rng):
    """solve_chain_many of 3 sections with one set of dead lengths and hints runs _solve3; nearly straight
    sections (tiny kappa) included: their phi is ill-conditioned, so it is compared weighted by the bend."""
    from trunkplan.benchmarks.kinematics import random_goals

    tips, links, r1, t1, t2, post = random_goals(rng, 3000)
    tips[::50] *= 3.0  # some out of reach
    hints = np.array([0.1, -0.2, 0.3])
    ref = K.solve_chain_many(tips, links, r1[:, None], np.stack([t1, t2], -1), DEAD, LIMITS, hints)
    got = fastik.solve_chain_many(tips, links, r1[:, None], np.stack([t1, t2], -1), DEAD, LIMITS, hints)
    np.testing.assert_array_equal(got.valid, ref.valid)
    np.testing.assert_array_equal(got.within_limits, ref.within_limits)
    for f in ("s", "kappa", "endpoints"):
        np.testing.assert_allclose(getattr(got, f), getattr(ref, f), rtol=0, atol=1e-12, equal_nan=True)
    bend = np.nan_to_num(ref.kappa * ref.s)
    assert np.nanmax(np.abs(got.phi - ref.phi) * np.minimum(bend, 1.0)) <= 1e-12
    ok = ref.exists
    assert (~ok).any() and ok.mean() > 0.9
    # the solutions reach their tips
    F = K.frames_from_sections(got.s[ok], got.kappa[ok], got.phi[ok], DEAD)
    assert np.abs(F[:, -1, :3, 3] - tips[ok]).max() < 1e-9


def test_the_vectorized_loop_broadcasts_links_and_scalars_like_the_numpy_path(rng):
    tips = rng.normal([0.1, 0.0, 0.8], 0.35, (7, 3))
    for args in [(tips, LINKS, 0.5, 0.3, -1.0), (tips[0], LINKS, 0.5, 0.3, -1.0),
                 (tips, np.tile(LINKS, (7, 1)), rng.uniform(0.2, 0.8, 7), 0.0, rng.uniform(-3, 3, 7))]:
        _same(fastik.solve_many(*args, dead_lengths=DEAD), K.solve_many(*args, dead_lengths=DEAD))
        _same(fastik.solve_many(*args, dead_lengths=DEAD, limits=LIMITS),
              K.solve_many(*args, dead_lengths=DEAD, limits=LIMITS))
    with pytest.raises(ValueError, match="do not broadcast"):
        fastik.solve_many(tips, np.tile(LINKS, (5, 1)), 0.5, 0.0, 0.0)


def test_solve_many_into_a_previous_result_overwrites_it_with_the_same_answer(rng):
    tips = rng.normal([0.1, 0.0, 0.8], 0.35, (300, 3))
    r1, t1, t2 = rng.uniform(0.0, 0.9, 300), rng.uniform(-3, 3, 300), rng.uniform(-3, 3, 300)
    first = fastik.solve_many(tips, LINKS, r1, t1, t2, dead_lengths=DEAD, limits=LIMITS)
    again = fastik.solve_many(tips[::-1], LINKS, r1[::-1], t1[::-1], t2[::-1], dead_lengths=DEAD, limits=LIMITS,
                              out=first)
    assert again.s is first.s and again.valid is first.valid
    _same(again, K.solve_many(tips[::-1], LINKS, r1[::-1], t1[::-1], t2[::-1], dead_lengths=DEAD, limits=LIMITS))
    with pytest.raises(ValueError, match="out: expected"):
        fastik.solve_many(tips[:10], LINKS, r1[:10], t1[:10], t2[:10], dead_lengths=DEAD, limits=LIMITS, out=first)
    bare = fastik.solve_many(tips, LINKS, r1, t1, t2, dead_lengths=DEAD)
    with pytest.raises(ValueError, match="without limits"):
        fastik.solve_many(tips, LINKS, r1, t1, t2, dead_lengths=DEAD, limits=LIMITS, out=bare)
    _same(fastik.solve_many(tips, LINKS, r1, t1, t2, dead_lengths=DEAD, out=bare),
          K.solve_many(tips, LINKS, r1, t1, t2, dead_lengths=DEAD))


def test_large_results_reuse_memory_only_when_no_array_of_theirs_is_alive(rng):
    n = fastik.POOL_MIN_BYTES // 100  # over the pooling threshold (149 bytes a solve)
    tips = rng.normal([0.1, 0.0, 0.8], 0.35, (n, 3))
    r1, t1, t2 = rng.uniform(0.0, 0.9, n), rng.uniform(-3, 3, n), rng.uniform(-3, 3, n)
    fastik.release_memory()
    a = fastik.solve_many(tips, LINKS, r1, t1, t2, dead_lengths=DEAD, limits=LIMITS)
    _same(a, K.solve_many(tips, LINKS, r1, t1, t2, dead_lengths=DEAD, limits=LIMITS))
    block = a.s.base
    assert all(x.base is block for x in (a.kappa, a.phi, a.endpoints, a.exists, a.within_limits, a.valid))
    # a result alive is never written again: the next results get other memory
    kept_valid = a.valid  # one array of the result keeps its whole block
    expected = a.valid.copy()
    del a
    for _ in range(3):
        b = fastik.solve_many(tips[::-1], LINKS, r1[::-1], t1, t2, dead_lengths=DEAD, limits=LIMITS)
        assert not np.shares_memory(b.s.base, kept_valid)
        _same(b, K.solve_many(tips[::-1], LINKS, r1[::-1], t1, t2, dead_lengths=DEAD, limits=LIMITS))
    np.testing.assert_array_equal(kept_valid, expected)
    # once nothing of a result is referenced, its block serves the next call (no fresh pages to fault in)
    del b, kept_valid, block
    kept = {id(x) for x in fastik._pool}  # ids, not references (a reference would keep a block in use)
    c = fastik.solve_many(tips, LINKS, r1, t1, t2, dead_lengths=DEAD)
    assert id(c.s.base) in kept
    _same(c, K.solve_many(tips, LINKS, r1, t1, t2, dead_lengths=DEAD))
    assert len(fastik._pool) <= fastik.POOL_BLOCKS
    fastik.release_memory()
    assert not fastik._pool
    _same(c, K.solve_many(tips, LINKS, r1, t1, t2, dead_lengths=DEAD))  # a result in use keeps its memory


def test_large_results_from_threads_at_once_are_separate_and_right(rng):
    from concurrent.futures import ThreadPoolExecutor

    n = fastik.POOL_MIN_BYTES // 100
    inputs = [(rng.normal([0.1, 0.0, 0.8], 0.35, (n, 3)), rng.uniform(0.0, 0.9, n), rng.uniform(-3, 3, n),
               rng.uniform(-3, 3, n)) for _ in range(4)]
    fastik.release_memory()
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda a: fastik.solve_many(a[0], LINKS, a[1], a[2], a[3], dead_lengths=DEAD,
                                                        limits=LIMITS), inputs * 3))
    for g, a in zip(got, inputs * 3, strict=True):
        _same(g, K.solve_many(a[0], LINKS, a[1], a[2], a[3], dead_lengths=DEAD, limits=LIMITS))
    bases = [g.s.base for g in got]
    assert len({id(b) for b in bases}) == len(bases)  # all alive: no two share a block
