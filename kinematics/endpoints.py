"""Section boundaries from the tip (paper §IV): the redundancy (r1, θ1, θ2) and its inverse.

The trunk is treated as a chain of rigid links joined by spherical joints: link k
joins boundary p_{k-1} to p_k (p_0 = the base origin) and has the chord length l_k.
For three sections and a tip p3 (r2 = |p3|), the paper's redundancy is

* r1 = |p2|, bounded by eq. (4):
  ``max(|r2 − l3|, |l1 − l2|) <= r1 <= min(r2 + l3, l1 + l2)``;
* θ1, the dihedral angle of triangle O p2 p3 about O p3 (step 2);
* θ2, the dihedral angle of triangle O p1 p2 about O p2 (step 3).

A point on the circle about the axis k = P/|P| is
``p = d k + h (sin θ e1 + cos θ e2)`` with ``[e1 e2 k] = Rz(α) Ry(β)``, eqs. (5)–(10).
For triangle O p2 p3 the paper's γ1 is the angle at O, as it should be. For triangle
O p1 p2 the printed ``γ2 = acos((r1² + l2² − l1²)/(2 r1 l2))`` is the angle at p2, not at
O, and with it ``|p1| = l1`` fails for unequal links; the angle at O,
``γ2 = acos((r1² + l1² − l2²)/(2 r1 l1))``, satisfies every constraint and is used here.

The general n-section chain uses 2n − 3 numbers: radii r_k = |p_{k+1}| (k = 1 … n−2)
and dihedrals θ_1 … θ_{n−1}, θ_j belonging to triangle O p_{n−j} p_{n−j+1}.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .checks import check_lengths, check_point, check_points, check_scalar
from .errors import RedundancyOutOfBounds, UnreachableError
from .tolerances import BOUND_REL, FLAT_REL, ORIGIN_ABS


class Redundancy(NamedTuple):
    """The paper's redundancy of a 3-section trunk: r1 [m], θ1 and θ2 [rad]."""

    r1: float
    theta1: float
    theta2: float


def _axes(kx: float, ky: float, kz: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """e1, e2 of ``Rz(α) Ry(β)`` taking +z onto the unit vector k (eqs. (7)–(10))."""
    sb = math.hypot(kx, ky)
    if sb > 0.0:
        ca, sa = kx / sb, ky / sb
    else:  # k on the z axis: α is free, take 0 so the frame is defined
        ca, sa = 1.0, 0.0
    cb = kz
    return (ca * cb, sa * cb, -sb), (-sa, ca, 0.0)


def _chain_min(links) -> float:
    """Shortest distance between the ends of a chain of spherical-jointed links."""
    return max(0.0, 2.0 * max(links) - sum(links))


def _bounds(R: float, l_out: float, inner) -> tuple[float, float]:
    return max(abs(R - l_out), _chain_min(inner)), min(R + l_out, sum(inner))


def _snap(r: float, lo: float, hi: float, k: int) -> float:
    """r_k clamped onto [lo, hi] when within round-off of it; errors name ``r{k}``."""
    tol = BOUND_REL * (hi if hi > 1.0 else 1.0)
    name = f"r{k}"
    if lo > hi + tol:
        raise UnreachableError(
            f"{name}: no feasible value: the bounds are [{lo:.6g}, {hi:.6g}] m (eq. 4), "
            "so the tip is out of reach of these link lengths", name
        )
    if r < lo - tol or r > hi + tol:
        raise RedundancyOutOfBounds(f"{name}: {r:.6g} m is outside its bounds [{lo:.6g}, {hi:.6g}] m (eq. 4)",
                                    name)
    return min(max(r, lo), max(lo, hi))


def _on_circle(P, R: float, r: float, l: float, theta: float) -> tuple[float, float, float]:  # noqa: E741
    """Point at distance r from O and l from P (|P| = R), at dihedral θ about O P."""
    if r <= ORIGIN_ABS:
        return (0.0, 0.0, 0.0)
    c = (r * r + R * R - l * l) / (2.0 * r * R)
    if c > 1.0:
        c = 1.0
    elif c < -1.0:
        c = -1.0
    d = r * c
    h = r * math.sqrt(1.0 - c * c)
    kx, ky, kz = P[0] / R, P[1] / R, P[2] / R
    a, b = h * math.sin(theta), h * math.cos(theta)
    # p = d k + a e1 + b e2 with [e1 e2 k] = Rz(α) Ry(β) (eqs. 5–10), expanded by hand
    sb = math.sqrt(kx * kx + ky * ky)
    if sb > 0.0:
        ca, sa = kx / sb, ky / sb
    else:
        ca, sa = 1.0, 0.0
    return (d * kx + a * ca * kz - b * sa, d * ky + a * sa * kz + b * ca, d * kz - a * sb)


def _dihedral(p, P, hint: float = 0.0) -> float:
    """Inverse of :func:`_on_circle`: the dihedral of p about O P (hint when flat)."""
    R = math.sqrt(P[0] * P[0] + P[1] * P[1] + P[2] * P[2])
    if R <= ORIGIN_ABS:
        return hint
    e1, e2 = _axes(P[0] / R, P[1] / R, P[2] / R)
    a = p[0] * e1[0] + p[1] * e1[1] + p[2] * e1[2]
    b = p[0] * e2[0] + p[1] * e2[1] + p[2] * e2[2]
    r = math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
    if math.hypot(a, b) <= FLAT_REL * max(r, ORIGIN_ABS):
        return hint
    return math.atan2(a, b)


def _tip_norm(tip) -> float:
    R = math.sqrt(tip[0] * tip[0] + tip[1] * tip[1] + tip[2] * tip[2])
    if R <= ORIGIN_ABS:
        raise UnreachableError(
            "tip: at the base origin the triangles of §IV are undefined (any sphere of "
            "section-2 boundaries fits); choose a tip away from the base", "tip"
        )
    return R


def _chain(tip, links, radii, dihedrals) -> list[tuple[float, float, float]]:
    """Scalar core of :func:`chain_endpoints_from_redundancy` (inputs already checked)."""
    n = len(links)
    P = tuple(tip)
    R = _tip_norm(P)
    if n == 1:
        if abs(R - links[0]) > BOUND_REL * max(1.0, links[0]):
            raise UnreachableError(f"tip: a single link of length {links[0]:.6g} m cannot reach |tip| = {R:.6g} m",
                                   "tip")
        return [P]
    pts = [P]
    for j in range(n - 1, 0, -1):  # p_j, j = n-1 ... 1
        l_out = links[j]  # link j+1 joins p_j to p_{j+1}
        if j >= 2:
            lo, hi = _bounds(R, l_out, links[:j])
            r = radii[j - 2]
            if not (lo <= r <= hi):
                r = _snap(r, lo, hi, j - 1)
        else:
            lo, hi = abs(R - l_out), R + l_out
            r = links[0]
            if r < lo - BOUND_REL * max(1.0, hi) or r > hi + BOUND_REL * max(1.0, hi):
                raise UnreachableError(
                    f"links: l1 = {r:.6g} m and l2 = {l_out:.6g} m cannot span |p2| = {R:.6g} m", "links"
                )
        p = _on_circle(P, R, r, l_out, dihedrals[n - 1 - j])
        pts.append(p)
        if r <= ORIGIN_ABS and j > 1:
            raise RedundancyOutOfBounds(
                f"r{j - 1}: r{j - 1} = 0 puts boundary p{j} at the base, where the next triangle is undefined",
                f"r{j - 1}"
            )
        P, R = p, r
    pts.reverse()
    return pts


def chain_radius_bounds(tip, links, radii_outer=()) -> tuple[float, float]:
    """Bounds of the next radius of the n-section chain, given the outer radii chosen so far.

    The radii are chosen from the tip inward: first r_{n-2} = |p_{n-1}|, then r_{n-3}, …
    ``radii_outer`` lists those already chosen, outermost first. For n = 3 and no outer
    radii this is eq. (4) for r1.
    """
    links = list(links)
    R = _tip_norm(tip)
    n = len(links)
    j = n - 1 - len(radii_outer)  # the boundary whose radius is bounded next
    if j < 2:
        raise ValueError(f"radii_outer: a {n}-section chain has {max(n - 2, 0)} radii")
    if radii_outer:
        R = radii_outer[-1]
    return _bounds(R, links[j], links[:j])


def r1_bounds(tip, links, check: bool = True) -> tuple[float, float]:
    """Feasible interval of r1 = |p2| for a 3-section trunk (eq. 4).

    ``max(|r2 − l3|, |l1 − l2|) <= r1 <= min(r2 + l3, l1 + l2)``, r2 = |tip|.

    tip : array-like, shape (3,) — [m];  links : array-like, shape (3,) — l1, l2, l3 [m]

    Raises UnreachableError when the interval is empty (tip out of reach) or the tip is
    at the base. ``check=False`` skips the input checks (lists of floats already validated, as
    the HTTP API's are).
    """
    if check:
        tip = check_point(tip, "tip").tolist()
        links = check_lengths(links, "links", 3).tolist()
    lo, hi = chain_radius_bounds(tip, links)
    if lo > hi + BOUND_REL * max(1.0, hi):
        raise UnreachableError(
            f"tip: |tip| = {_tip_norm(tip):.6g} m cannot be reached with links {links}: "
            f"eq. (4) leaves r1 in the empty interval [{lo:.6g}, {hi:.6g}] m", "tip"
        )
    return lo, max(lo, hi)


def endpoints_from_redundancy(tip, links, r1, theta1, theta2) -> np.ndarray:
    """Boundaries p1, p2, p3 of a 3-section trunk from its redundancy (§IV steps 1–3).

    Parameters
    ----------
    tip : array-like, shape (3,) — p3 [m]
    links : array-like, shape (3,) — chord lengths l1, l2, l3 [m]
    r1 : float — |p2| [m], within :func:`r1_bounds`
    theta1, theta2 : float — dihedral angles [rad]

    Returns
    -------
    endpoints : ndarray, shape (3, 3) — rows p1, p2, p3 with |p1| = l1, |p2 − p1| = l2,
    |p3 − p2| = l3, |p2| = r1.
    """
    tip = check_point(tip, "tip").tolist()
    links = check_lengths(links, "links", 3).tolist()
    r1 = check_scalar(r1, "r1")
    th = (check_scalar(theta1, "theta1"), check_scalar(theta2, "theta2"))
    return np.array(_chain(tip, links, (r1,), th))


def redundancy_from_endpoints(endpoints, hints: tuple[float, float] = (0.0, 0.0)) -> Redundancy:
    """(r1, θ1, θ2) of given boundaries p1, p2, p3: the inverse of :func:`endpoints_from_redundancy`.

    endpoints : array-like, shape (3, 3) — rows p1, p2, p3 [m]
    hints : dihedrals to report where a triangle is flat and its angle undefined [rad]
    """
    pts = check_points(endpoints, "endpoints")
    if pts.shape != (3, 3):
        raise ValueError(f"endpoints: expected shape (3, 3), got shape {pts.shape}")
    _, radii, dihedrals = chain_redundancy_from_endpoints(pts, hints)
    return Redundancy(radii[0], dihedrals[0], dihedrals[1])


def links_from_endpoints(endpoints) -> np.ndarray:
    """Chord lengths l_k = |p_k − p_{k−1}| (p_0 = origin), shape (n,)."""
    pts = check_points(endpoints, "endpoints")
    return np.linalg.norm(np.diff(np.vstack([np.zeros(3), pts]), axis=0), axis=1)


def chain_endpoints_from_redundancy(tip, links, radii=(), dihedrals=()) -> np.ndarray:
    """Boundaries of an n-section chain from its 2n − 3 redundancy numbers.

    tip : array-like, shape (3,) — p_n [m]
    links : array-like, shape (n,) — chord lengths [m]
    radii : sequence of n − 2 floats — r_k = |p_{k+1}| [m] (n = 1, 2: empty)
    dihedrals : sequence of n − 1 floats — θ_j of triangle O p_{n−j} p_{n−j+1} [rad]

    Returns
    -------
    endpoints : ndarray, shape (n, 3)
    """
    tip = check_point(tip, "tip").tolist()
    links = check_lengths(links, "links").tolist()
    n = len(links)
    if n < 1:
        raise ValueError("links: expected at least one link")
    radii = [check_scalar(r, f"radii[{i}]") for i, r in enumerate(radii)]
    dihedrals = [check_scalar(t, f"dihedrals[{i}]") for i, t in enumerate(dihedrals)]
    if len(radii) != max(n - 2, 0) or len(dihedrals) != max(n - 1, 0):
        raise ValueError(
            f"redundancy: a {n}-section chain takes {max(n - 2, 0)} radii and {max(n - 1, 0)} "
            f"dihedrals, got {len(radii)} and {len(dihedrals)}"
        )
    return np.array(_chain(tip, links, radii, dihedrals))


def chain_redundancy_from_endpoints(endpoints, hints=None) -> tuple[np.ndarray, list[float], list[float]]:
    """Inverse of :func:`chain_endpoints_from_redundancy`: (links, radii, dihedrals)."""
    pts = check_points(endpoints, "endpoints")
    if pts.ndim != 2:
        raise ValueError(f"endpoints: expected shape (n, 3), got shape {pts.shape}")
    n = pts.shape[0]
    hints = [0.0] * max(n - 1, 0) if hints is None else list(hints)
    p = pts.tolist()
    radii = [math.sqrt(sum(c * c for c in p[k + 1])) for k in range(n - 2)]
    dihedrals = [_dihedral(p[n - 1 - j], p[n - j], hints[j - 1]) for j in range(1, n)]
    return links_from_endpoints(pts), radii, dihedrals
