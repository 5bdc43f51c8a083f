"""Compiled (numba) inner loops of the collision checker: posture -> capsules, and the broadphase pre-filters.

numpy's per-call overhead (about a microsecond an operation) made one posture cost ~200 µs in
vectorized numpy; these loops do the same arithmetic in a few microseconds and leave only the
fcl narrowphase of the few surviving pairs to Python. The math is that of :mod:`planner.tube`.
Callers import them through :mod:`planner.kernels`, which serves them compiled ahead of time (no
numba import) and falls back to these numba functions; ``cache=True`` keeps numba's compiled code
in the kernels' cache folder (:func:`planner.kernels.cache_dir`) so only the first run pays for it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from trunkplan.kinematics.tolerances import AXIS_REL, BOUND_REL, ORIGIN_ABS


@njit(cache=True, inline="always")
def _sinc(x: float) -> float:
    if x < 1e-4:
        x2 = x * x
        return 1.0 - x2 / 6.0 + x2 * x2 / 120.0
    return math.sin(x) / x


@njit(cache=True, inline="always")
def _room(out, k):
    """``out`` with room for row k: doubled (its first k rows kept) when full."""
    if k < out.shape[0]:
        return out
    bigger = np.empty((2 * k, out.shape[1]), dtype=np.int64)
    bigger[:k] = out
    return bigger


@njit(cache=True)
def capsules(S, K, P, sec, f0, f1, fa, o1, bend, base_r, m, dead, pad, start, end, centre, axis, length, radius, quat):
    """Fill the capsule arrays of postures (Bf, n) -> (Bf, C, …); ``quat`` is fcl's [w, x, y, z] of each capsule.

    For each capsule: backbone points at arc fractions f0 and f1 of its section (the end pushed
    along the end tangent by the dead length o1), the mid tangent at fraction fa, the chord
    length and the radius inflated by the chord's sagitta (bending capsules only).
    """
    Bf, n = S.shape
    C = sec.shape[0]
    Rb = np.empty((n, 3, 3))
    tb = np.empty((n, 3))
    for b in range(Bf):
        # base frame of every section (chained section tip frames, dead pieces included)
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
        tx, ty, tz = 0.0, 0.0, 0.0
        for i in range(n):
            Rb[i, 0, 0], Rb[i, 0, 1], Rb[i, 0, 2] = R00, R01, R02
            Rb[i, 1, 0], Rb[i, 1, 1], Rb[i, 1, 2] = R10, R11, R12
            Rb[i, 2, 0], Rb[i, 2, 1], Rb[i, 2, 2] = R20, R21, R22
            tb[i, 0], tb[i, 1], tb[i, 2] = tx, ty, tz
            s, k, p = S[b, i], K[b, i], P[b, i]
            th = k * s
            c, sn = math.cos(th), math.sin(th)
            cp, sp = math.cos(p), math.sin(p)
            v = 1.0 - c
            h = 0.5 * th
            sh = _sinc(h)
            rad = s * h * sh * sh + dead[i] * sn
            lx, ly, lz = rad * cp, rad * sp, s * _sinc(th) + dead[i] * c
            tx, ty, tz = (tx + R00 * lx + R01 * ly + R02 * lz, ty + R10 * lx + R11 * ly + R12 * lz,
                          tz + R20 * lx + R21 * ly + R22 * lz)
            A00, A01, A02 = c + v * sp * sp, -v * sp * cp, sn * cp
            A10, A11, A12 = A01, c + v * cp * cp, sn * sp
            A20, A21, A22 = -sn * cp, -sn * sp, c
            R00, R01, R02 = (R00 * A00 + R01 * A10 + R02 * A20, R00 * A01 + R01 * A11 + R02 * A21,
                             R00 * A02 + R01 * A12 + R02 * A22)
            R10, R11, R12 = (R10 * A00 + R11 * A10 + R12 * A20, R10 * A01 + R11 * A11 + R12 * A21,
                             R10 * A02 + R11 * A12 + R12 * A22)
            R20, R21, R22 = (R20 * A00 + R21 * A10 + R22 * A20, R20 * A01 + R21 * A11 + R22 * A21,
                             R20 * A02 + R21 * A12 + R22 * A22)
        for ci in range(C):
            i = sec[ci]
            s, k, p = S[b, i], K[b, i], P[b, i]
            cp, sp = math.cos(p), math.sin(p)
            for which in range(3):
                f = f0[ci] if which == 0 else (f1[ci] if which == 1 else fa[ci])
                a = f * s
                th = k * a
                st, ct = math.sin(th), math.cos(th)
                if which == 2:
                    lx, ly, lz = st * cp, st * sp, ct
                else:
                    h = 0.5 * th
                    sh = _sinc(h)
                    rad = a * h * sh * sh
                    off = o1[ci] if which == 1 else 0.0
                    lx, ly, lz = (rad + off * st) * cp, (rad + off * st) * sp, a * _sinc(th) + off * ct
                wx = Rb[i, 0, 0] * lx + Rb[i, 0, 1] * ly + Rb[i, 0, 2] * lz
                wy = Rb[i, 1, 0] * lx + Rb[i, 1, 1] * ly + Rb[i, 1, 2] * lz
                wz = Rb[i, 2, 0] * lx + Rb[i, 2, 1] * ly + Rb[i, 2, 2] * lz
                if which == 0:
                    start[b, ci, 0], start[b, ci, 1], start[b, ci, 2] = wx + tb[i, 0], wy + tb[i, 1], wz + tb[i, 2]
                elif which == 1:
                    end[b, ci, 0], end[b, ci, 1], end[b, ci, 2] = wx + tb[i, 0], wy + tb[i, 1], wz + tb[i, 2]
                else:
                    axis[b, ci, 0], axis[b, ci, 1], axis[b, ci, 2] = wx, wy, wz
            for d in range(3):
                centre[b, ci, d] = 0.5 * (start[b, ci, d] + end[b, ci, d])
            if bend[ci]:
                L = s / m[ci]
                kL = k * L
                length[b, ci] = L * _sinc(0.5 * kL)
                q = _sinc(0.25 * kL)
                radius[b, ci] = base_r[ci] + kL * L / 8.0 * q * q + pad
            else:
                length[b, ci] = o1[ci]
                radius[b, ci] = base_r[ci] + pad
            # fcl quaternion [w, x, y, z] of the minimal rotation taking +z to the axis
            x, y, z = axis[b, ci, 0], axis[b, ci, 1], axis[b, ci, 2]
            if z > -0.9:
                w, qx, qy = 1.0 + z, -y, x
                nrm = 1.0 / math.sqrt(w * w + qx * qx + qy * qy)
                quat[b, ci, 0], quat[b, ci, 1], quat[b, ci, 2], quat[b, ci, 3] = w * nrm, qx * nrm, qy * nrm, 0.0
            else:  # rotate by π about x first: q = q_x(π) ⊗ q(F a), F a = (x, −y, −z)
                w, qx, qy = 1.0 - z, y, x
                nrm = 1.0 / math.sqrt(w * w + qx * qx + qy * qy)
                quat[b, ci, 0], quat[b, ci, 1], quat[b, ci, 2], quat[b, ci, 3] = -qx * nrm, w * nrm, 0.0, qy * nrm


@njit(cache=True)
def obstacle_candidates(start, end, radius, ob_lo, ob_hi, ob_centre, ob_bound, checked, rows):
    """(b, c, j) of capsule/obstacle pairs whose AABBs overlap and whose segment reaches the bounding sphere."""
    Bf, C = radius.shape
    N = ob_lo.shape[0]
    out = np.empty((Bf * C * N if Bf * C * N < 4096 else 4096, 3), dtype=np.int64)
    k = 0
    for bi in range(rows.shape[0]):
        b = rows[bi]
        for c in range(C):
            r = radius[b, c]
            ax, ay, az = start[b, c, 0], start[b, c, 1], start[b, c, 2]
            dx, dy, dz = end[b, c, 0] - ax, end[b, c, 1] - ay, end[b, c, 2] - az
            lox, hix = min(ax, ax + dx) - r, max(ax, ax + dx) + r
            loy, hiy = min(ay, ay + dy) - r, max(ay, ay + dy) + r
            loz, hiz = min(az, az + dz) - r, max(az, az + dz) + r
            dd = dx * dx + dy * dy + dz * dz
            for j in range(N):
                if not checked[c, j]:
                    continue
                if lox > ob_hi[j, 0] or hix < ob_lo[j, 0] or loy > ob_hi[j, 1] or hiy < ob_lo[j, 1]:
                    continue
                if loz > ob_hi[j, 2] or hiz < ob_lo[j, 2]:
                    continue
                wx, wy, wz = ob_centre[j, 0] - ax, ob_centre[j, 1] - ay, ob_centre[j, 2] - az
                t = (wx * dx + wy * dy + wz * dz) / dd if dd > 0.0 else 0.0
                t = min(max(t, 0.0), 1.0)
                gx, gy, gz = wx - t * dx, wy - t * dy, wz - t * dz
                reach = r + ob_bound[j]
                if gx * gx + gy * gy + gz * gz > reach * reach:
                    continue
                out = _room(out, k)
                out[k, 0], out[k, 1], out[k, 2] = b, c, j
                k += 1
    return out[:k]


@njit(cache=True, inline="always")
def _spheres_overlap(start, end, radius, length, b, i, j) -> bool:
    """Capsules i and j of posture b: their bounding spheres (about the mid point) overlap."""
    dx = 0.5 * (start[b, i, 0] + end[b, i, 0] - start[b, j, 0] - end[b, j, 0])
    dy = 0.5 * (start[b, i, 1] + end[b, i, 1] - start[b, j, 1] - end[b, j, 1])
    dz = 0.5 * (start[b, i, 2] + end[b, i, 2] - start[b, j, 2] - end[b, j, 2])
    reach = 0.5 * (length[b, i] + length[b, j]) + radius[b, i] + radius[b, j]
    return dx * dx + dy * dy + dz * dz < reach * reach


@njit(cache=True)
def self_candidates(start, end, radius, length, pi, pj, rows):
    """(b, p) of non-neighbour capsule pairs p whose bounding spheres overlap."""
    P = pi.shape[0]
    out = np.empty((64, 2), dtype=np.int64)
    k = 0
    for bi in range(rows.shape[0]):
        b = rows[bi]
        for p in range(P):
            if _spheres_overlap(start, end, radius, length, b, pi[p], pj[p]):
                out = _room(out, k)
                out[k, 0], out[k, 1] = b, p
                k += 1
    return out[:k]


@njit(cache=True)
def self_candidates_grouped(start, end, radius, length, pi, pj, rows, group, n_groups, block_lo, block_hi):
    """:func:`self_candidates` with a group pre-filter: the same (b, p), found faster on long tubes.

    Capsules are in ``n_groups`` groups (``group[c]``); pairs are sorted so that the pairs of
    one group pair are the block ``block_lo[q]:block_hi[q]``. A group's bounding sphere holds
    every capsule's bounding sphere, so when two groups' spheres are apart no pair between
    them can overlap and the whole block is skipped.
    """
    C = radius.shape[1]
    Q = block_lo.shape[0]
    out = np.empty((64, 2), dtype=np.int64)
    gc = np.empty((n_groups, 3))
    gr = np.empty(n_groups)
    cnt = np.empty(n_groups)
    k = 0
    for bi in range(rows.shape[0]):
        b = rows[bi]
        gc[:] = 0.0
        gr[:] = 0.0
        cnt[:] = 0.0
        for c in range(C):
            g = group[c]
            gc[g, 0] += 0.5 * (start[b, c, 0] + end[b, c, 0])
            gc[g, 1] += 0.5 * (start[b, c, 1] + end[b, c, 1])
            gc[g, 2] += 0.5 * (start[b, c, 2] + end[b, c, 2])
            cnt[g] += 1.0
        for g in range(n_groups):
            if cnt[g] > 0:
                gc[g, 0] /= cnt[g]
                gc[g, 1] /= cnt[g]
                gc[g, 2] /= cnt[g]
        for c in range(C):
            g = group[c]
            mx = 0.5 * (start[b, c, 0] + end[b, c, 0]) - gc[g, 0]
            my = 0.5 * (start[b, c, 1] + end[b, c, 1]) - gc[g, 1]
            mz = 0.5 * (start[b, c, 2] + end[b, c, 2]) - gc[g, 2]
            reach = math.sqrt(mx * mx + my * my + mz * mz) + 0.5 * length[b, c] + radius[b, c]
            if reach > gr[g]:
                gr[g] = reach
        for q in range(Q):
            lo, hi = block_lo[q], block_hi[q]
            gi, gj = group[pi[lo]], group[pj[lo]]
            dx, dy, dz = gc[gi, 0] - gc[gj, 0], gc[gi, 1] - gc[gj, 1], gc[gi, 2] - gc[gj, 2]
            both = gr[gi] + gr[gj]
            if dx * dx + dy * dy + dz * dz >= both * both * (1.0 + 1e-9) + 1e-18:
                continue  # the groups are apart: so is every pair of the block
            for p in range(lo, hi):
                if _spheres_overlap(start, end, radius, length, b, pi[p], pj[p]):
                    out = _room(out, k)
                    out[k, 0], out[k, 1] = b, p
                    k += 1
    return out[:k]


@njit(cache=True)
def within_limits(S, K, P, s_lo, s_hi, kappa_hi):
    """Per posture: every section within [s_lo, s_hi], 0 <= kappa <= kappa_hi and phi finite.

    The bounds are :func:`kinematics.limit_arrays` (the limits with their slack applied), so this
    is :func:`kinematics.within_limits_many` compiled, with the finiteness of phi added.
    """
    Bf, n = S.shape
    out = np.ones(Bf, dtype=np.bool_)
    for b in range(Bf):
        for i in range(n):
            s, k = S[b, i], K[b, i]
            ok = s >= s_lo[i] and s <= s_hi[i] and k >= 0.0 and k <= kappa_hi[i]
            if not (ok and math.isfinite(P[b, i])):
                out[b] = False
                break
    return out


@njit(cache=True)
def distance_lower_bounds(start, end, radius, ob_lo, ob_hi, ob_centre, ob_bound, b):
    """Lower bounds (C, N) on the distance between posture b's capsules and the obstacles.

    The larger of the gap between the capsule's and the obstacle's AABBs and the gap between
    the capsule and the obstacle's bounding sphere; 0 where they may touch.
    """
    C = radius.shape[1]
    N = ob_lo.shape[0]
    out = np.zeros((C, N))
    for c in range(C):
        r = radius[b, c]
        ax, ay, az = start[b, c, 0], start[b, c, 1], start[b, c, 2]
        dx, dy, dz = end[b, c, 0] - ax, end[b, c, 1] - ay, end[b, c, 2] - az
        dd = dx * dx + dy * dy + dz * dz
        lo = (min(ax, ax + dx) - r, min(ay, ay + dy) - r, min(az, az + dz) - r)
        hi = (max(ax, ax + dx) + r, max(ay, ay + dy) + r, max(az, az + dz) + r)
        for j in range(N):
            g2 = 0.0
            for d in range(3):
                gap = max(lo[d] - ob_hi[j, d], ob_lo[j, d] - hi[d], 0.0)
                g2 += gap * gap
            wx, wy, wz = ob_centre[j, 0] - ax, ob_centre[j, 1] - ay, ob_centre[j, 2] - az
            t = (wx * dx + wy * dy + wz * dz) / dd if dd > 0.0 else 0.0
            t = min(max(t, 0.0), 1.0)
            gx, gy, gz = wx - t * dx, wy - t * dy, wz - t * dz
            sphere = math.sqrt(gx * gx + gy * gy + gz * gz) - r - ob_bound[j]
            out[c, j] = max(math.sqrt(g2), sphere, 0.0)
    return out


@njit(cache=True, inline="always")
def _chain_row(b, tips, links, rad, normalized, dih, dead, hints, q, s, kappa, phi, ends):
    """One chain's closed-form IK (:func:`kinematics.solve_chain_many`, row ``b``) -> it exists.

    The radii are ``rad[b]``, read in their intervals when ``normalized``
    (:func:`kinematics.radii_from_normalized_many`); dead and hints (n,) are the row's. Fills
    s, kappa, phi (B, n) and ends (B, n, 3) of row b, NaN where the chain or a section has no
    solution; q (n, 3) is scratch. :func:`solve_states` here and ``planner.fastik``'s general loop
    are this row solver.
    """
    n = links.shape[1]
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
                longest = max(longest, links[b, t])
            lo = max(lo_rad, max(0.0, 2.0 * longest - total))
            hi = min(hi_rad, total)
            tol = BOUND_REL * max(1.0, hi)
            ok = ok and lo <= hi + tol
            r = lo + rad[b, j - 2] * max(hi - lo, 0.0) if normalized else rad[b, j - 2]
            # checked and clamped as the chain solver does
            ok = ok and (r >= lo - tol) and (r <= hi + tol)
            r = min(max(r, lo), max(lo, hi))
            ok = ok and r > ORIGIN_ABS
        else:
            r = links[b, 0]
            tol = BOUND_REL * max(1.0, hi_rad)
            ok = ok and (r >= lo_rad - tol) and (r <= hi_rad + tol)
        # the next boundary on its circle (kinematics.batch._on_circle)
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
        dd = dead[i]
        rho = math.hypot(x, y)
        dist2 = rho * rho + z * z
        chord2 = dist2 - dd * dd
        ph = math.atan2(y, x)
        if chord2 < 0.0:
            ph = ph + math.pi if ph <= 0.0 else ph - math.pi
            th = 2.0 * math.atan2(rho, -(z + dd))
        else:
            th = 2.0 * math.atan2(rho, z + dd)
        ka = abs(2.0 * rho / chord2) if chord2 != 0.0 else math.inf
        sv = th / ka if ka != 0.0 else math.nan
        good = dist2 > ORIGIN_ABS * ORIGIN_ABS and chord2 != 0.0
        if rho * rho <= (AXIS_REL * AXIS_REL) * dist2:
            good = good and not (z <= dd)
            sv, ka, ph = z - dd, 0.0, hints[i]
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
    if not ok:
        for i in range(n):
            s[b, i] = kappa[b, i] = phi[b, i] = math.nan
            ends[b, i, 0] = ends[b, i, 1] = ends[b, i, 2] = math.nan
    return ok


@njit(cache=True)
def solve_states(tips, links, u, dih, dead, s_lo, s_hi, kappa_hi, s, kappa, phi, ends, exists, within):
    """Batch IK of trunk states: :func:`kinematics.radii_from_normalized_many` then
    :func:`kinematics.solve_chain_many` (φ hints 0) and its limits check, one loop per state.

    tips (B, 3), links (B, n), u (B, n − 2) normalized radii, dih (B, n − 1) dihedrals; dead and
    the limits (:func:`kinematics.limit_arrays`) (n,). Fills s, kappa, phi (B, n), ends (B, n, 3),
    exists (B,): the radii's intervals are non-empty and the chain and every section have a
    solution (else its numbers are NaN) and within (B, n): exists and the section within its limits.
    """
    Bf, n = links.shape
    q = np.empty((n, 3))
    hints = np.zeros(n)
    for b in range(Bf):
        ok = _chain_row(b, tips, links, u, True, dih, dead, hints, q, s, kappa, phi, ends)
        exists[b] = ok
        for i in range(n):
            sv, ka = s[b, i], kappa[b, i]
            within[b, i] = ok and sv >= s_lo[i] and sv <= s_hi[i] and ka >= 0.0 and ka <= kappa_hi[i]


@njit(cache=True)
def backbone_points(S, K, P, dead, m, out):
    """Backbone points of postures (:func:`planner.spaces.backbones`): out (B, n·m, 3) gets m points
    along each section at arc fractions 1/m … 1, its last one the section's end after the dead piece."""
    Bf, n = S.shape
    for b in range(Bf):
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
        tx, ty, tz = 0.0, 0.0, 0.0
        for i in range(n):
            s, k, p = S[b, i], K[b, i], P[b, i]
            cp, sp = math.cos(p), math.sin(p)
            for f in range(1, m):
                a = s * f / m
                th = k * a
                h = 0.5 * th
                sh = _sinc(h)
                rad = a * h * sh * sh
                lx, ly, lz = rad * cp, rad * sp, a * _sinc(th)
                o = i * m + f - 1
                out[b, o, 0] = tx + R00 * lx + R01 * ly + R02 * lz
                out[b, o, 1] = ty + R10 * lx + R11 * ly + R12 * lz
                out[b, o, 2] = tz + R20 * lx + R21 * ly + R22 * lz
            th = k * s
            c, sn = math.cos(th), math.sin(th)
            v = 1.0 - c
            h = 0.5 * th
            sh = _sinc(h)
            rad = s * h * sh * sh + dead[i] * sn
            lx, ly, lz = rad * cp, rad * sp, s * _sinc(th) + dead[i] * c
            tx, ty, tz = (tx + R00 * lx + R01 * ly + R02 * lz, ty + R10 * lx + R11 * ly + R12 * lz,
                          tz + R20 * lx + R21 * ly + R22 * lz)
            o = i * m + m - 1
            out[b, o, 0], out[b, o, 1], out[b, o, 2] = tx, ty, tz
            A00, A01, A02 = c + v * sp * sp, -v * sp * cp, sn * cp
            A10, A11, A12 = A01, c + v * cp * cp, sn * sp
            A20, A21, A22 = -sn * cp, -sn * sp, c
            R00, R01, R02 = (R00 * A00 + R01 * A10 + R02 * A20, R00 * A01 + R01 * A11 + R02 * A21,
                             R00 * A02 + R01 * A12 + R02 * A22)
            R10, R11, R12 = (R10 * A00 + R11 * A10 + R12 * A20, R10 * A01 + R11 * A11 + R12 * A21,
                             R10 * A02 + R11 * A12 + R12 * A22)
            R20, R21, R22 = (R20 * A00 + R21 * A10 + R22 * A20, R20 * A01 + R21 * A11 + R22 * A21,
                             R20 * A02 + R21 * A12 + R22 * A22)


@njit(cache=True)
def largest_moves(pts):
    """Per pair of consecutive postures, the largest displacement of a point: pts (B, M, 3) -> (B − 1,)."""
    Bf, M = pts.shape[0], pts.shape[1]
    out = np.zeros(max(Bf - 1, 0))
    for b in range(Bf - 1):
        best = 0.0
        for k in range(M):
            dx = pts[b + 1, k, 0] - pts[b, k, 0]
            dy = pts[b + 1, k, 1] - pts[b, k, 1]
            dz = pts[b + 1, k, 2] - pts[b, k, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 > best or d2 != d2:
                best = d2
        out[b] = math.sqrt(best)
    return out


@njit(cache=True)
def all_lower_bounds(start, end, radius, ob_lo, ob_hi, ob_centre, ob_bound):
    """:func:`distance_lower_bounds` of every posture: (B, C, N)."""
    Bf, C = radius.shape
    N = ob_lo.shape[0]
    out = np.empty((Bf, C, N))
    for b in range(Bf):
        out[b] = distance_lower_bounds(start, end, radius, ob_lo, ob_hi, ob_centre, ob_bound, b)
    return out


@njit(cache=True)
def sphere_gaps(start, end, radius, centres, radii):
    """(B, C): the smallest gap between each capsule and any of the spheres (centres (M, 3), radii (M,)),
    negative where they overlap (a capsule's segment-to-centre distance less both radii)."""
    Bf, C = radius.shape
    M = radii.shape[0]
    out = np.empty((Bf, C))
    for b in range(Bf):
        for c in range(C):
            ax, ay, az = start[b, c, 0], start[b, c, 1], start[b, c, 2]
            dx, dy, dz = end[b, c, 0] - ax, end[b, c, 1] - ay, end[b, c, 2] - az
            dd = dx * dx + dy * dy + dz * dz
            best = math.inf
            for k in range(M):
                wx, wy, wz = centres[k, 0] - ax, centres[k, 1] - ay, centres[k, 2] - az
                t = (wx * dx + wy * dy + wz * dz) / dd if dd > 0.0 else 0.0
                t = min(max(t, 0.0), 1.0)
                gx, gy, gz = wx - t * dx, wy - t * dy, wz - t * dz
                g = math.sqrt(gx * gx + gy * gy + gz * gz) - radii[k]
                if g < best:
                    best = g
            out[b, c] = best - radius[b, c]
    return out


@njit(cache=True)
def may_touch_spheres(cand, start, end, radius, first, count, centres, radii, margin):
    """For candidate (b, c, j) triples (:func:`obstacle_candidates`): False where capsule c of
    posture b keeps a gap above ``margin`` to every sphere of obstacle j (``centres[first[j]:
    first[j] + count[j]]``, radii alike), True where it may touch one, or j has no spheres."""
    K = cand.shape[0]
    out = np.ones(K, dtype=np.bool_)
    for k in range(K):
        b, c, j = cand[k, 0], cand[k, 1], cand[k, 2]
        if count[j] == 0:
            continue
        ax, ay, az = start[b, c, 0], start[b, c, 1], start[b, c, 2]
        dx, dy, dz = end[b, c, 0] - ax, end[b, c, 1] - ay, end[b, c, 2] - az
        dd = dx * dx + dy * dy + dz * dz
        r = radius[b, c] + margin
        touch = False
        for m in range(first[j], first[j] + count[j]):
            wx, wy, wz = centres[m, 0] - ax, centres[m, 1] - ay, centres[m, 2] - az
            t = (wx * dx + wy * dy + wz * dz) / dd if dd > 0.0 else 0.0
            t = min(max(t, 0.0), 1.0)
            gx, gy, gz = wx - t * dx, wy - t * dy, wz - t * dz
            reach = r + radii[m]
            if gx * gx + gy * gy + gz * gz <= reach * reach:
                touch = True
                break
        out[k] = touch
    return out


@njit(cache=True)
def segment_sphere_gaps(a, e, r, centres, radii):
    """Gap (M,) between one capsule (segment a-e, radius r) and each sphere (centres (M, 3), radii (M,))."""
    M = radii.shape[0]
    out = np.empty(M)
    dx, dy, dz = e[0] - a[0], e[1] - a[1], e[2] - a[2]
    dd = dx * dx + dy * dy + dz * dz
    for k in range(M):
        wx, wy, wz = centres[k, 0] - a[0], centres[k, 1] - a[1], centres[k, 2] - a[2]
        t = (wx * dx + wy * dy + wz * dz) / dd if dd > 0.0 else 0.0
        t = min(max(t, 0.0), 1.0)
        gx, gy, gz = wx - t * dx, wy - t * dy, wz - t * dz
        out[k] = math.sqrt(gx * gx + gy * gy + gz * gz) - radii[k] - r
    return out


# Exact argument types of each kernel, for the ahead-of-time module (planner/kernels.py): the
# compiled functions take these and only these (C-contiguous arrays), unchecked.
_F3, _F2, _F1, _I1, _B1, _B2 = "f8[:,:,::1]", "f8[:,::1]", "f8[::1]", "i8[::1]", "b1[::1]", "b1[:,::1]"
SIGNATURES = {
    "capsules": f"void({_F2},{_F2},{_F2},{_I1},{_F1},{_F1},{_F1},{_F1},{_B1},{_F1},{_F1},{_F1},f8,"
                f"{_F3},{_F3},{_F3},{_F3},{_F2},{_F2},{_F3})",
    "obstacle_candidates": f"i8[:,::1]({_F3},{_F3},{_F2},{_F2},{_F2},{_F2},{_F1},{_B2},{_I1})",
    "self_candidates": f"i8[:,::1]({_F3},{_F3},{_F2},{_F2},{_I1},{_I1},{_I1})",
    "self_candidates_grouped": f"i8[:,::1]({_F3},{_F3},{_F2},{_F2},{_I1},{_I1},{_I1},{_I1},i8,{_I1},{_I1})",
    "within_limits": f"b1[::1]({_F2},{_F2},{_F2},{_F1},{_F1},{_F1})",
    "distance_lower_bounds": f"f8[:,::1]({_F3},{_F3},{_F2},{_F2},{_F2},{_F2},{_F1},i8)",
    "solve_states": f"void({_F2},{_F2},{_F2},{_F2},{_F1},{_F1},{_F1},{_F1},{_F2},{_F2},{_F2},{_F3},{_B1},{_B2})",
    "backbone_points": f"void({_F2},{_F2},{_F2},{_F1},i8,{_F3})",
    "largest_moves": f"{_F1}({_F3})",
    "all_lower_bounds": f"{_F3}({_F3},{_F3},{_F2},{_F2},{_F2},{_F2},{_F1})",
    "sphere_gaps": f"{_F2}({_F3},{_F3},{_F2},{_F2},{_F1})",
    "may_touch_spheres": f"{_B1}(i8[:,::1],{_F3},{_F3},{_F2},{_I1},{_I1},{_F2},{_F1},f8)",
    "segment_sphere_gaps": f"{_F1}({_F1},{_F1},f8,{_F2},{_F1})",
}
