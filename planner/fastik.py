"""Compiled batch inverse kinematics: :func:`kinematics.solve_chain_many` as one numba loop.

The kinematics package stays numpy + stdlib only; this module is the same closed form
(``kinematics.batch``: the chain of boundary points on circles, then each section's arc fit
in its base frame), written per element so that a solve costs a few dozen floating-point
operations and no temporary arrays. :func:`solve_chain_many` and :func:`solve_many` take the
same arguments as the kinematics' functions and return the same :class:`BatchSolution`
(equal to round-off, tests compare them to 1e-12).

Measured (``trunkplan bench kinematics``): the loop is *slower* than the numpy path on this
project's machines, because numpy evaluates sin/cos/atan2 with SIMD kernels over whole arrays
while the compiled loop calls the scalar libm functions one element at a time. So no caller
selects it yet; it stays as the measured alternative (and the starting point for a SIMD or
fewer-transcendentals form).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from trunkplan.kinematics.batch import BatchSolution, _limits_array
from trunkplan.kinematics.checks import check_array, check_points
from trunkplan.kinematics.limits import within_limits_many
from trunkplan.kinematics.tolerances import AXIS_REL, BOUND_REL, ORIGIN_ABS


@njit(cache=True, error_model="numpy")
def _solve_rows(tips, links, radii, dih, dead, hints, s, kappa, phi, ends, exists):  # pragma: no cover - compiled
    Bf, n = links.shape
    q = np.empty((n, 3))
    for b in range(Bf):
        # -- the chain of boundary points, tip first (kinematics.batch._chain_many)
        px, py, pz = tips[b, 0], tips[b, 1], tips[b, 2]
        R = math.sqrt(px * px + py * py + pz * pz)
        ok = R > ORIGIN_ABS
        ends[b, n - 1, 0], ends[b, n - 1, 1], ends[b, n - 1, 2] = px, py, pz
        if n == 1:
            ok = ok and abs(R - links[b, 0]) <= BOUND_REL * max(1.0, links[b, 0])
        for j in range(n - 1, 0, -1):
            l_out = links[b, j]
            lo_rad = abs(R - l_out)
            hi_rad = R + l_out
            if j >= 2:
                total = 0.0
                longest = links[b, 0]
                for t in range(j):
                    total += links[b, t]
                    if t > 0:
                        longest = max(longest, links[b, t])
                lo = max(lo_rad, max(0.0, 2.0 * longest - total))
                hi = min(hi_rad, total)
                tol = BOUND_REL * max(1.0, hi)
                r = radii[b, j - 2]
                ok = ok and (lo <= hi + tol) and (r >= lo - tol) and (r <= hi + tol)
                r = min(max(r, lo), max(lo, hi))
                ok = ok and r > ORIGIN_ABS
            else:
                r = links[b, 0]
                tol = BOUND_REL * max(1.0, hi_rad)
                ok = ok and (r >= lo_rad - tol) and (r <= hi_rad + tol)
            # the next point on its circle (kinematics.batch._on_circle)
            c = (r * r + R * R - l_out * l_out) / (2.0 * r * R)
            c = min(max(c, -1.0), 1.0)
            inv = 1.0 / R
            kx, ky, kz = px * inv, py * inv, pz * inv
            d = r * c
            h = r * math.sqrt(1.0 - c * c)
            sb = math.hypot(kx, ky)
            if sb <= 0.0:
                ca, sa = 1.0, 0.0
            else:
                ca, sa = kx / sb, ky / sb
            e1x, e1y, e1z = ca * kz, sa * kz, -sb
            e2x, e2y = -sa, ca
            theta = dih[b, n - 1 - j]
            a, bb = h * math.sin(theta), h * math.cos(theta)
            px, py, pz = d * kx + a * e1x + bb * e2x, d * ky + a * e1y + bb * e2y, d * kz + a * e1z
            ends[b, j - 1, 0], ends[b, j - 1, 1], ends[b, j - 1, 2] = px, py, pz
            R = r
        # -- each section's arc in its base frame (kinematics.batch._fit / _solve_points)
        for i in range(n):
            q[i, 0], q[i, 1], q[i, 2] = ends[b, i, 0], ends[b, i, 1], ends[b, i, 2]
        for i in range(n):
            x, y, z = q[i, 0], q[i, 1], q[i, 2]
            dd = dead[b, i]
            rho = math.hypot(x, y)
            dist2 = rho * rho + z * z
            chord2 = dist2 - dd * dd
            ph = math.atan2(y, x)
            th = 2.0 * math.atan2(rho, z + dd)
            ka = 2.0 * rho / chord2
            if chord2 < 0.0:
                ph = ph + math.pi if ph <= 0.0 else ph - math.pi
                th = 2.0 * math.atan2(rho, -(z + dd))
            ka = abs(ka)
            sv = th / ka
            good = dist2 > ORIGIN_ABS * ORIGIN_ABS and chord2 != 0.0
            if rho * rho <= (AXIS_REL * AXIS_REL) * dist2:
                good = good and not (z <= dd)
                sv, ka, ph = z - dd, 0.0, hints[b, i]
            if not good:
                sv, ka, ph = math.nan, math.nan, math.nan
            ok = ok and good
            s[b, i], kappa[b, i], phi[b, i] = sv, ka, ph
            if i + 1 == n:
                break
            theta = ka * sv
            cp, sp, cc, sn = math.cos(ph), math.sin(ph), math.cos(theta), math.sin(theta)
            for j in range(i + 1, n):
                vx, vy, vz = q[j, 0] - x, q[j, 1] - y, q[j, 2] - z
                x1 = cp * vx + sp * vy
                y1 = cp * vy - sp * vx
                x2 = cc * x1 - sn * vz
                q[j, 0], q[j, 1], q[j, 2] = cp * x2 - sp * y1, sp * x2 + cp * y1, sn * x1 + cc * vz
        exists[b] = ok
        if not ok:
            for i in range(n):
                s[b, i] = kappa[b, i] = phi[b, i] = math.nan
                ends[b, i, 0] = ends[b, i, 1] = ends[b, i, 2] = math.nan


def solve_chain_many(tips, links, radii, dihedrals, dead_lengths=None, limits=None, phi_hints=None) -> BatchSolution:
    """:func:`kinematics.solve_chain_many`, compiled: the same arguments, checks and result."""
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
        arrays = [np.broadcast_to(a, B + a.shape[-1:]) for a in (tips, links, radii, dihedrals, dead, hints)]
    except ValueError as exc:
        raise ValueError(f"tips, links, radii, dihedrals: leading shapes do not broadcast to {B}") from exc
    flat = int(np.prod(B, dtype=np.int64))
    t, lk, rd, dh, dd, hh = (np.ascontiguousarray(a.reshape(flat, a.shape[-1]), dtype=np.float64) for a in arrays)
    s, kappa, phi = np.empty((flat, n)), np.empty((flat, n)), np.empty((flat, n))
    ends = np.empty((flat, n, 3))
    exists = np.empty(flat, dtype=np.bool_)
    if flat:
        _solve_rows(t, lk, rd.reshape(flat, max(n - 2, 0)), dh.reshape(flat, max(n - 1, 0)), dd, hh,
                    s, kappa, phi, ends, exists)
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
    """:func:`kinematics.solve_many` (3-section trunks), compiled."""
    tips = check_points(tips, "tips")
    B = tips.shape[:-1]
    r1, theta1, theta2 = (np.broadcast_to(np.asarray(v, dtype=float), B) for v in (r1, theta1, theta2))
    return solve_chain_many(tips, links, r1[..., None], np.stack([theta1, theta2], axis=-1), dead_lengths, limits,
                            phi_hints)
