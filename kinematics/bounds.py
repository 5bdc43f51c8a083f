"""Bounds of the redundancy in batch form: eq. (4) and its n-section chain form, normalized radii,
chord ranges of sections (numpy only).

The chain radii r_k = |p_{k+1}| (k = 1 … n − 2) are chosen from the tip inward. Given the
distance R of the next boundary outward (|tip| for the outermost radius), r_{j−1} = |p_j| lies in

    max(|R − l_{j+1}|, chainmin(l_1 … l_j)) <= r_{j−1} <= min(R + l_{j+1}, l_1 + … + l_j)

with ``chainmin(l) = max(0, 2 max(l) − sum(l))`` the shortest distance between the ends of a
chain of spherical-jointed links; for n = 3 this is eq. (4) for r1.

**Normalized radii.** Planners and sliders hold a radius as ``u`` in [0, 1] of its interval,
``r = lo + u (hi − lo)``, so a state stays feasible while the tip or the links move. Where the
interval has collapsed (``hi − lo <= INTERVAL_ABS``: a stretched or folded chain), every u gives
the same radius and the inverse map is not unique; it returns **u = 0.5** there: of all the
equivalent values it is the one nearest to each of them in the worst case (at most 0.5 away),
so a state read back from a posture is never far from the state that produced it, and it
leaves the most room both ways when the interval opens again.

Every ``*_many`` function here equals a loop over its scalar form (:func:`kinematics.chain_radius_bounds`,
:func:`kinematics.r1_bounds`, :func:`radii_from_normalized`, :func:`normalized_from_radii`); tests check that.
"""

from __future__ import annotations

import math

import numpy as np

from .batch import rotations_from_sections, tips_from_sections
from .checks import check_array, check_points, check_vector
from .robot import Robot
from .tolerances import BOUND_REL, INTERVAL_ABS, ORIGIN_ABS

#: Grid resolution over (s, κ) used to find the chord range a section reaches within its limits [-].
CHORD_GRID = 61


def _chain_min(inner: np.ndarray) -> np.ndarray:
    return np.maximum(0.0, 2.0 * inner.max(axis=-1) - inner.sum(axis=-1))


def _interval(R: np.ndarray, l_out: np.ndarray, inner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Raw bounds (lo, hi) of the radius inside a boundary at distance R (may be empty: lo > hi)."""
    return np.maximum(np.abs(R - l_out), _chain_min(inner)), np.minimum(R + l_out, inner.sum(axis=-1))


def _nonempty(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return lo <= hi + BOUND_REL * np.maximum(1.0, hi)


def _chain_inputs(tips, links, width_name: str | None = None, width=None):
    """Checked tips' norms, links broadcast to the tips' leading shape, n, and (with a name) the
    per-state (n − 2)-vector ``width`` checked and broadcast likewise."""
    tips = check_points(tips, "tips")
    links = check_array(links, "links", min_ndim=1)
    if np.any(links < 0):
        raise ValueError(f"links: expected non-negative lengths, got {links.tolist()!r}")
    B = tips.shape[:-1]
    n = links.shape[-1]
    try:
        links = np.broadcast_to(links, B + (n,))
    except ValueError as exc:
        raise ValueError(f"tips, links: leading shapes {B} and {links.shape[:-1]} do not broadcast") from exc
    R = np.linalg.norm(tips, axis=-1)
    out = [R, links, n]
    if width_name is not None:
        w = check_array(width, width_name, (max(n - 2, 0),), min_ndim=1)
        try:
            out.append(np.broadcast_to(w, B + w.shape[-1:]))
        except ValueError as exc:
            raise ValueError(f"tips, {width_name}: leading shapes {B} and {w.shape[:-1]} do not broadcast") from exc
    return out


def r1_bounds_many(tips, links) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorized :func:`kinematics.r1_bounds` (eq. 4) for 3-section trunks.

    tips : array-like, shape B + (3,) [m];  links : shape (3,) or B + (3,) [m]

    Returns lo, hi, ok of shape B: ``ok`` False where the interval is empty or the tip is at
    the base (the scalar form raises there), and lo, hi NaN there; elsewhere hi >= lo.
    """
    R, links, n = _chain_inputs(tips, links)
    if n != 3:
        raise ValueError(f"links: expected shape (..., 3), got shape {links.shape}")
    return _finish(*_interval(R, links[..., 2], links[..., :2]), R)


def _finish(lo, hi, R):
    ok = _nonempty(lo, hi) & (R > ORIGIN_ABS)
    hi = np.maximum(lo, hi)
    return np.where(ok, lo, np.nan), np.where(ok, hi, np.nan), ok


def chain_radius_bounds_many(tips, links, radii) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bounds of every chain radius given the radii outward of it: vectorized :func:`kinematics.chain_radius_bounds`.

    tips : shape B + (3,) [m];  links : shape (n,) or B + (n,) [m];  radii : shape B + (n − 2,) [m]

    Returns lo, hi of shape B + (n − 2,) — entry k − 1 bounds r_k given r_{k+1} … r_{n−2} (and
    the tip) — and ``ok`` of the same shape (False for an empty interval or a tip at the base;
    lo, hi NaN there).
    """
    R, links, n, radii = _chain_inputs(tips, links, "radii", radii)
    m = max(n - 2, 0)
    lo = np.empty(R.shape + (m,))
    hi = np.empty(R.shape + (m,))
    ok = np.empty(R.shape + (m,), dtype=bool)
    outer = R
    for j in range(n - 1, 1, -1):  # r_{j-1} = |p_j|, tip inward
        lo[..., j - 2], hi[..., j - 2], ok[..., j - 2] = _finish(*_interval(outer, links[..., j], links[..., :j]), R)
        outer = radii[..., j - 2]
    return lo, hi, ok


def radii_from_normalized_many(tips, links, u) -> tuple[np.ndarray, np.ndarray]:
    """Vectorized :func:`radii_from_normalized`: chain radii [m] from normalized radii ``u``.

    tips : shape B + (3,) [m];  links : shape (n,) or B + (n,) [m];  u : shape B + (n − 2,), in [0, 1]

    Returns radii, shape B + (n − 2,), and ``ok``, shape B: every interval on the way is
    non-empty (where it is not, the radii are still numbers: a collapsed interval's value,
    so callers can mask them out).
    """
    R, links, n, u = _chain_inputs(tips, links, "u", u)
    radii = np.empty(u.shape)
    ok = R > ORIGIN_ABS
    outer = R
    for j in range(n - 1, 1, -1):
        lo, hi = _interval(outer, links[..., j], links[..., :j])
        ok = ok & _nonempty(lo, hi)
        r = lo + u[..., j - 2] * np.maximum(hi - lo, 0.0)
        radii[..., j - 2] = r
        outer = r
    return radii, ok


def normalized_from_radii_many(tips, links, radii) -> tuple[np.ndarray, np.ndarray]:
    """Vectorized :func:`normalized_from_radii`, the inverse of :func:`radii_from_normalized_many`:
    u in [0, 1] of each radius, and ``ok``.

    A collapsed interval (``hi − lo <= INTERVAL_ABS``) gives u = 0.5 (see the module text).
    ``ok``, shape B: every interval is non-empty and every radius lies in its interval (with
    the kinematics' slack BOUND_REL); u is clipped to [0, 1] either way.
    """
    R, links, n, radii = _chain_inputs(tips, links, "radii", radii)
    u = np.empty(radii.shape)
    ok = R > ORIGIN_ABS
    outer = R
    for j in range(n - 1, 1, -1):
        lo, hi = _interval(outer, links[..., j], links[..., :j])
        r = radii[..., j - 2]
        tol = BOUND_REL * np.maximum(1.0, hi)
        ok = ok & _nonempty(lo, hi) & (r >= lo - tol) & (r <= hi + tol)
        w = hi - lo
        wide = w > INTERVAL_ABS
        u[..., j - 2] = np.where(wide, np.clip((r - lo) / np.where(wide, w, 1.0), 0.0, 1.0), 0.5)
        outer = r
    return u, ok


def _check_chain(tip, links, vec, name: str):
    tip = check_vector(tip, "tip", 3)
    links = check_vector(links, "links")
    if links and min(links) < 0:
        raise ValueError(f"links: expected non-negative lengths, got {links!r}")
    return tip, links, check_vector(vec, name, max(len(links) - 2, 0))


def _scalar_interval(R: float, l_out: float, inner: list[float]) -> tuple[float, float]:
    total = sum(inner)
    return max(abs(R - l_out), max(0.0, 2.0 * max(inner) - total)), min(R + l_out, total)


def radii_from_normalized(tip, links, u, check: bool = True) -> tuple[list[float], bool]:
    """Chain radii r_1 … r_{n−2} [m] of one state from normalized radii ``u`` (``r = lo + u (hi − lo)``,
    chosen from the tip inward) and whether every interval on the way is non-empty.

    tip : 3 numbers [m];  links : n chord lengths [m];  u : n − 2 numbers in [0, 1]
    ``check=False`` skips input validation (hot loops; plain sequences of floats expected).
    """
    if check:
        tip, links, u = _check_chain(tip, links, u, "u")
    n = len(links)
    R = math.sqrt(tip[0] * tip[0] + tip[1] * tip[1] + tip[2] * tip[2])
    ok = R > ORIGIN_ABS
    radii = [0.0] * max(n - 2, 0)
    outer = R
    for j in range(n - 1, 1, -1):
        lo, hi = _scalar_interval(outer, links[j], links[:j])
        ok = ok and lo <= hi + BOUND_REL * max(1.0, hi)
        r = lo + u[j - 2] * max(hi - lo, 0.0)
        radii[j - 2] = r
        outer = r
    return radii, ok


def normalized_from_radii(tip, links, radii, check: bool = True) -> tuple[list[float], bool]:
    """Inverse of :func:`radii_from_normalized` for one state: u of each radius, and whether every
    radius lies in its (non-empty) interval. A collapsed interval gives u = 0.5 (module text)."""
    if check:
        tip, links, radii = _check_chain(tip, links, radii, "radii")
    n = len(links)
    R = math.sqrt(tip[0] * tip[0] + tip[1] * tip[1] + tip[2] * tip[2])
    ok = R > ORIGIN_ABS
    u = [0.0] * max(n - 2, 0)
    outer = R
    for j in range(n - 1, 1, -1):
        lo, hi = _scalar_interval(outer, links[j], links[:j])
        r = radii[j - 2]
        tol = BOUND_REL * max(1.0, hi)
        ok = ok and lo <= hi + tol and lo - tol <= r <= hi + tol
        w = hi - lo
        u[j - 2] = min(1.0, max(0.0, (r - lo) / w)) if w > INTERVAL_ABS else 0.5
        outer = r
    return u, ok


_CHORDS: dict[tuple, np.ndarray] = {}


def chord_bounds(robot: Robot) -> np.ndarray:
    """Range of each section's boundary-to-boundary chord (the link l_k) within its limits, shape (n, 2) [m].

    The chord of a section with dead piece d is ``|tip(s, κ) + d t(s, κ)|``
    (``chord² = 2(1 − cos θ)/κ² + 2 d sin θ/κ + d²``). It is longest straight at s_max
    (``s_max + d``, exact) and shortest at some (s, κ) with κ = κ_max; the minimum is taken over
    a CHORD_GRID × CHORD_GRID grid of (s, κ). A necessary condition only: a posture built from
    links within these bounds is still checked against the limits.
    """
    key = robot.sections  # frozen, hashable: the chord range depends on nothing else
    if key not in _CHORDS:
        out = np.empty((robot.n, 2))
        for i, sec in enumerate(robot.sections):
            s = np.linspace(sec.s_min, sec.s_max, CHORD_GRID)[:, None]
            k = np.linspace(0.0, sec.kappa_max, CHORD_GRID)[None, :]
            s, k = np.broadcast_arrays(s, k)
            # the boundary of a one-section trunk, as frames_from_sections places it (the same
            # operations, bit for bit: tip + d · the tip's z axis), without building 4 × 4 frames
            zero = np.zeros_like(s)
            end = tips_from_sections(s, k, zero) + sec.dead_length * rotations_from_sections(s, k, zero)[..., :, 2]
            chord = np.linalg.norm(end, axis=-1)
            out[i] = chord.min(), chord.max()
        _CHORDS[key] = out
    return _CHORDS[key].copy()
