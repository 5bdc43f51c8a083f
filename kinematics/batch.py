"""Vectorized forms over leading axes: section FK/IK, the endpoint solver, full solves.

Each function equals a loop over its single form (tests check that). Entries that
have no solution are reported in boolean masks, never silently: their numbers are NaN.
Large batches are processed in cache-sized chunks, which is several times faster than
whole-array numpy on 10^6 inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .checks import check_array, check_points
from .errors import UnreachableError
from .limits import within_limits_many
from .tolerances import AXIS_REL, BOUND_REL, FLAT_REL, ORIGIN_ABS

CHUNK = 8192


def _sinc(x: np.ndarray) -> np.ndarray:
    return np.sinc(x / np.pi)


def tips_from_sections(s, kappa, phi) -> np.ndarray:
    """Local tips of sections, shape (..., 3) from s, kappa, phi of shape (...)."""
    s, kappa, phi = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (s, kappa, phi)))
    theta = kappa * s
    half = 0.5 * theta
    sh = _sinc(half)
    radial = s * half * sh * sh
    return np.stack([radial * np.cos(phi), radial * np.sin(phi), s * _sinc(theta)], axis=-1)


def rotations_from_sections(s, kappa, phi) -> np.ndarray:
    """Tip rotations ``Rz(φ) Ry(θ) Rz(-φ)`` of sections, shape (..., 3, 3)."""
    s, kappa, phi = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (s, kappa, phi)))
    theta = kappa * s
    c, sn = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(phi), np.sin(phi)
    v = 1.0 - c
    R = np.empty(s.shape + (3, 3))
    R[..., 0, 0] = c + v * sp * sp
    R[..., 0, 1] = -v * sp * cp
    R[..., 0, 2] = sn * cp
    R[..., 1, 0] = R[..., 0, 1]
    R[..., 1, 1] = c + v * cp * cp
    R[..., 1, 2] = sn * sp
    R[..., 2, 0] = -sn * cp
    R[..., 2, 1] = -sn * sp
    R[..., 2, 2] = c
    return R


def frames_from_sections(s, kappa, phi, dead_lengths=None) -> np.ndarray:
    """base2boundary frames of n-section trunks, shape (..., n, 4, 4).

    s, kappa, phi : array-like, shape (..., n); dead_lengths : shape (n,) or (..., n)
    """
    s, kappa, phi = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (s, kappa, phi)))
    n = s.shape[-1]
    L = np.zeros(s.shape + (4, 4))
    L[..., :3, :3] = rotations_from_sections(s, kappa, phi)
    L[..., :3, 3] = tips_from_sections(s, kappa, phi)
    if dead_lengths is not None:
        dead = np.broadcast_to(np.asarray(dead_lengths, dtype=float), s.shape)
        L[..., :3, 3] += dead[..., None] * L[..., :3, 2]
    L[..., 3, 3] = 1.0
    out = np.empty_like(L)
    T = L[..., 0, :, :]
    out[..., 0, :, :] = T
    for i in range(1, n):
        T = T @ L[..., i, :, :]
        out[..., i, :, :] = T
    return out


def _solve_points(x, y, z, d, hint):
    """Vectorized ``section._solve_local``: s, kappa, phi, ok (no exceptions).

    The common case is computed without masks; the rare ones (arc bending back past a
    long dead piece, points on the axis, unreachable points) are patched afterwards.
    """
    rho = np.hypot(x, y)
    dist2 = rho * rho + z * z
    chord2 = dist2 - d * d
    phi = np.arctan2(y, x)
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = 2.0 * np.arctan2(rho, z + d)
        kappa = 2.0 * rho / chord2
        flip = chord2 < 0.0
        if flip.any():
            phi = np.where(flip, np.where(phi <= 0.0, phi + np.pi, phi - np.pi), phi)
            theta = np.where(flip, 2.0 * np.arctan2(rho, -(z + d)), theta)
            kappa = np.abs(kappa)
        s = theta / kappa
    ok = (dist2 > ORIGIN_ABS * ORIGIN_ABS) & (chord2 != 0.0)
    axis = rho * rho <= (AXIS_REL * AXIS_REL) * dist2
    if axis.any():
        ok &= ~(axis & (z <= d))
        s = np.where(axis, z - d, s)
        kappa = np.where(axis, 0.0, kappa)
        phi = np.where(axis, hint, phi)
    if not ok.all():
        s, kappa, phi = (np.where(ok, v, np.nan) for v in (s, kappa, phi))
    return s, kappa, phi, ok


def sections_from_points(points, dead_lengths=0.0, phi_hint=0.0):
    """Vectorized :func:`kinematics.section.section_from_point`.

    points : array-like, shape (..., 3) — section ends in their base frames [m]
    dead_lengths : float or array-like broadcastable to (...) [m]
    phi_hint : float or array-like broadcastable to (...) [rad]

    Returns
    -------
    s, kappa, phi : ndarrays, shape (...)

    Raises UnreachableError naming the first unreachable entry.
    """
    p = check_points(points, "points")
    d = np.broadcast_to(np.asarray(dead_lengths, dtype=float), p.shape[:-1])
    hint = np.broadcast_to(np.asarray(phi_hint, dtype=float), p.shape[:-1])
    s, kappa, phi, ok = _solve_points(p[..., 0], p[..., 1], p[..., 2], d, hint)
    if not np.all(ok):
        idx = tuple(int(i) for i in np.argwhere(~ok)[0])
        raise UnreachableError(
            f"points{list(idx)} = {p[idx].tolist()}: at the section base, on the -z axis "
            "or inside the dead length on the axis (paper §II.B)", f"points{list(idx)}"
        )
    return s, kappa, phi


def _inverse_rotate(v, theta, phi):
    cp, sp = np.cos(phi), np.sin(phi)
    c, s = np.cos(theta), np.sin(theta)
    x1 = cp * v[0] + sp * v[1]
    y1 = -sp * v[0] + cp * v[1]
    x2 = c * x1 - s * v[2]
    z2 = s * x1 + c * v[2]
    return [cp * x2 - sp * y1, sp * x2 + cp * y1, z2]


def _axes(k):
    kx, ky, kz = k
    sb = np.hypot(kx, ky)
    with np.errstate(divide="ignore", invalid="ignore"):
        ca, sa = kx / sb, ky / sb
    on_axis = sb <= 0.0
    if on_axis.any():  # k on the z axis: α is free, take 0 as the scalar form does
        ca = np.where(on_axis, 1.0, ca)
        sa = np.where(on_axis, 0.0, sa)
    return (ca * kz, sa * kz, -sb), (-sa, ca, 0.0)


def _on_circle(P, R, r, l, theta):  # noqa: E741  (l: the link length, as in the paper)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.clip((r * r + R * R - l * l) / (2.0 * r * R), -1.0, 1.0)
        inv = 1.0 / R
        k = [P[0] * inv, P[1] * inv, P[2] * inv]  # R = 0 (a tip at the base) gives NaN here
    d = r * c
    h = r * np.sqrt(1.0 - c * c)
    (e1x, e1y, e1z), (e2x, e2y, _) = _axes(k)
    a, b = h * np.sin(theta), h * np.cos(theta)
    return [d * k[0] + a * e1x + b * e2x, d * k[1] + a * e1y + b * e2y, d * k[2] + a * e1z]


def _chain_many(tip, links, radii, dihedrals):
    """Vectorized ``endpoints._chain``: list of n boundary triples and a mask ``ok``."""
    n = len(links)
    P = list(tip)
    R = np.sqrt(P[0] * P[0] + P[1] * P[1] + P[2] * P[2])
    ok = R > ORIGIN_ABS
    if n == 1:
        ok &= np.abs(R - links[0]) <= BOUND_REL * np.maximum(1.0, links[0])
        return [P], ok
    pts = [P]
    for j in range(n - 1, 0, -1):
        l_out = links[j]
        lo_rad = np.abs(R - l_out)
        hi_rad = R + l_out
        if j >= 2:
            inner = links[:j]
            total = sum(inner)
            longest = inner[0]
            for x in inner[1:]:
                longest = np.maximum(longest, x)
            lo = np.maximum(lo_rad, np.maximum(0.0, 2.0 * longest - total))
            hi = np.minimum(hi_rad, total)
            tol = BOUND_REL * np.maximum(1.0, hi)
            r = radii[j - 2]
            ok &= (lo <= hi + tol) & (r >= lo - tol) & (r <= hi + tol)
            r = np.minimum(np.maximum(r, lo), np.maximum(lo, hi))
            ok &= r > ORIGIN_ABS
        else:
            r = links[0]
            tol = BOUND_REL * np.maximum(1.0, hi_rad)
            ok &= (r >= lo_rad - tol) & (r <= hi_rad + tol)
        p = _on_circle(P, R, r, l_out, dihedrals[n - 1 - j])
        pts.append(p)
        P, R = p, r
    pts.reverse()
    return pts, ok


def _fit(pts, dead, hints):
    """Vectorized boundary-convention §III fit: lists of s, kappa, phi and a mask."""
    n = len(pts)
    pts = [list(p) for p in pts]
    out_s, out_k, out_p = [], [], []
    ok = True
    for i in range(n):
        x, y, z = pts[i]
        s, kappa, phi, good = _solve_points(x, y, z, dead[i], hints[i])
        ok = ok & good
        out_s.append(s)
        out_k.append(kappa)
        out_p.append(phi)
        if i + 1 == n:
            break
        theta = kappa * s
        cp, sp, c, sn = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
        for j in range(i + 1, n):
            vx, vy, vz = pts[j][0] - x, pts[j][1] - y, pts[j][2] - z
            x1 = cp * vx + sp * vy
            y1 = cp * vy - sp * vx
            x2 = c * x1 - sn * vz
            pts[j] = [cp * x2 - sp * y1, sp * x2 + cp * y1, sn * x1 + c * vz]
    return out_s, out_k, out_p, ok


@dataclass(frozen=True)
class BatchSolution:
    """Result of :func:`solve_many` / :func:`solve_chain_many` over leading shape B.

    s, kappa, phi : ndarray, shape B + (n,) — NaN where ``exists`` is False
    endpoints : ndarray, shape B + (n, 3)
    exists : ndarray of bool, shape B — the redundancy is within bounds and every
        section has a closed-form solution
    within_limits : ndarray of bool, shape B + (n,), or None without limits
    valid : ndarray of bool, shape B — exists and (when limits are given) all within limits
    """

    s: np.ndarray
    kappa: np.ndarray
    phi: np.ndarray
    endpoints: np.ndarray
    exists: np.ndarray
    within_limits: np.ndarray | None
    valid: np.ndarray


def _limits_array(limits, n: int) -> np.ndarray:
    rows = []
    for lim in limits:
        if hasattr(lim, "s_min"):
            rows.append([lim.s_min, lim.s_max, lim.kappa_max])
        else:
            rows.append(list(lim))
    arr = check_array(rows, "limits", (3,))
    if arr.shape != (n, 3):
        raise ValueError(f"limits: expected shape ({n}, 3), got shape {arr.shape}")
    return arr


def solve_chain_many(tips, links, radii, dihedrals, dead_lengths=None, limits=None, phi_hints=None) -> BatchSolution:
    """Vectorized :func:`kinematics.solve.solve_chain`.

    tips : array-like, shape B + (3,) [m]
    links : array-like, shape (n,) or B + (n,) [m]
    radii : array-like, shape B + (n − 2,) [m]
    dihedrals : array-like, shape B + (n − 1,) [rad]
    dead_lengths : array-like, shape (n,) or B + (n,), optional [m]
    limits : n SectionLimits or rows [s_min, s_max, kappa_max], optional
    phi_hints : array-like broadcastable to B + (n,), optional [rad]
    """
    tips = check_points(tips, "tips")
    B = tips.shape[:-1]
    links = check_array(links, "links", min_ndim=1)
    n = links.shape[-1]
    radii = check_array(radii, "radii", (max(n - 2, 0),), min_ndim=1)
    dihedrals = check_array(dihedrals, "dihedrals", (max(n - 1, 0),), min_ndim=1)
    if np.any(links < 0):
        raise ValueError("links: expected non-negative lengths")
    dead = np.zeros(n) if dead_lengths is None else check_array(dead_lengths, "dead_lengths", (n,), min_ndim=1)
    if np.any(dead < 0):
        raise ValueError("dead_lengths: expected non-negative lengths")
    hints = np.zeros(n) if phi_hints is None else check_array(phi_hints, "phi_hints", min_ndim=1)
    lim = None if limits is None else _limits_array(limits, n)
    try:
        links, radii, dihedrals, dead, hints = (
            np.broadcast_to(a, B + a.shape[-1:]) for a in (links, radii, dihedrals, dead, hints)
        )
    except ValueError as exc:
        raise ValueError(f"tips, links, radii, dihedrals: leading shapes do not broadcast to {B}") from exc

    flat = int(np.prod(B, dtype=np.int64))
    s = np.empty((flat, n))
    kappa = np.empty((flat, n))
    phi = np.empty((flat, n))
    ends = np.empty((flat, n, 3))
    exists = np.empty(flat, dtype=bool)
    views = [a.reshape(flat, -1) for a in (tips, links, radii, dihedrals, dead, hints)]
    for start in range(0, flat, CHUNK):
        sl = slice(start, min(start + CHUNK, flat))
        # one contiguous row per component: strided columns make every ufunc slower
        t, lk, rd, dh, dd, hh = (np.ascontiguousarray(v[sl].T) for v in views)
        pts, ok = _chain_many(list(t), list(lk), list(rd), list(dh))
        ss, kk, pp, good = _fit(pts, list(dd), list(hh))
        ok = ok & good
        exists[sl] = ok
        s[sl] = np.stack(ss, axis=-1)
        kappa[sl] = np.stack(kk, axis=-1)
        phi[sl] = np.stack(pp, axis=-1)
        ends[sl] = np.stack([np.stack(p, axis=-1) for p in pts], axis=-2)
        bad = ~ok
        if np.any(bad):
            s[sl][bad] = np.nan
            kappa[sl][bad] = np.nan
            phi[sl][bad] = np.nan
            ends[sl][bad] = np.nan
    shape = B + (n,)
    s, kappa, phi = s.reshape(shape), kappa.reshape(shape), phi.reshape(shape)
    exists = exists.reshape(B)
    within = None
    valid = exists
    if lim is not None:
        within = within_limits_many(lim, s, kappa) & exists[..., None]
        valid = np.all(within, axis=-1)
    return BatchSolution(s, kappa, phi, ends.reshape(shape + (3,)), exists, within, valid)


def solve_many(tips, links, r1, theta1, theta2, dead_lengths=None, limits=None, phi_hints=None) -> BatchSolution:
    """Vectorized :func:`kinematics.solve.solve` for 3-section trunks.

    tips : array-like, shape B + (3,) [m]; links : shape (3,) or B + (3,) [m];
    r1, theta1, theta2 : array-like broadcastable to B [m, rad, rad].
    """
    tips = check_points(tips, "tips")
    B = tips.shape[:-1]
    r1, theta1, theta2 = (np.broadcast_to(np.asarray(v, dtype=float), B) for v in (r1, theta1, theta2))
    return solve_chain_many(
        tips, links, r1[..., None], np.stack([theta1, theta2], axis=-1), dead_lengths, limits, phi_hints
    )


def endpoints_from_redundancies(tips, links, r1, theta1, theta2):
    """Vectorized :func:`kinematics.endpoints.endpoints_from_redundancy`.

    Returns endpoints (B + (3, 3)) and a mask ``ok`` (B) of in-bounds entries.
    """
    tips = check_points(tips, "tips")
    B = tips.shape[:-1]
    links = np.broadcast_to(check_array(links, "links", (3,)), B + (3,))
    r1, theta1, theta2 = (np.broadcast_to(np.asarray(v, dtype=float), B) for v in (r1, theta1, theta2))
    pts, ok = _chain_many([tips[..., i] for i in range(3)], [links[..., i] for i in range(3)], [r1], [theta1, theta2])
    ends = np.stack([np.stack(p, axis=-1) for p in pts], axis=-2)
    return np.where(ok[..., None, None], ends, np.nan), ok


def redundancies_from_endpoints(endpoints):
    """Vectorized :func:`kinematics.endpoints.redundancy_from_endpoints`: r1, θ1, θ2 arrays (B)."""
    e = check_array(endpoints, "endpoints", (3, 3))
    p1, p2, p3 = e[..., 0, :], e[..., 1, :], e[..., 2, :]
    r1 = np.linalg.norm(p2, axis=-1)
    return r1, _dihedrals(p2, p3), _dihedrals(p1, p2)


def chain_redundancies_from_endpoints(endpoints) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorized :func:`kinematics.endpoints.chain_redundancy_from_endpoints` (without hints: a flat
    triangle's dihedral is 0, as the scalar form's default).

    endpoints : shape B + (n, 3) [m]

    Returns links B + (n,) [m], radii B + (n − 2,) [m], dihedrals B + (n − 1,) [rad].
    """
    e = check_array(endpoints, "endpoints", min_ndim=2)
    if e.shape[-1] != 3:
        raise ValueError(f"endpoints: expected shape (..., n, 3), got shape {e.shape}")
    n = e.shape[-2]
    base = np.zeros(e.shape[:-2] + (1, 3))
    links = np.linalg.norm(np.diff(np.concatenate([base, e], axis=-2), axis=-2), axis=-1)
    radii = np.linalg.norm(e[..., 1 : n - 1, :], axis=-1)
    dihedrals = np.empty(e.shape[:-2] + (max(n - 1, 0),))
    for j in range(1, n):
        dihedrals[..., j - 1] = _dihedrals(e[..., n - 1 - j, :], e[..., n - j, :])
    return links, radii, dihedrals


def _dihedrals(p, P):
    R = np.linalg.norm(P, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = [P[..., i] / R for i in range(3)]
    e1, e2 = _axes(k)
    a = sum(p[..., i] * e1[i] for i in range(3))
    b = sum(p[..., i] * e2[i] for i in range(3))
    r = np.linalg.norm(p, axis=-1)
    flat = (np.hypot(a, b) <= FLAT_REL * np.maximum(r, ORIGIN_ABS)) | (R <= ORIGIN_ABS)
    return np.where(flat, 0.0, np.arctan2(a, b))
