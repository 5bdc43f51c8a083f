"""Compiled batch inverse kinematics: :func:`kinematics.solve_chain_many` / :func:`kinematics.solve_many`
as numba loops, the same arguments, checks and :class:`BatchSolution` (equal to round-off; tests
and ``trunkplan bench kinematics`` compare them with the numpy path).

Two loops:

* ``_solve3``, three sections (every shipped robot) with one set of dead lengths and hints:
  branch-free, with flat arrays, so that LLVM vectorizes it (8 solves an AVX-512 instruction, 4 with
  AVX2).
  sin/cos and atan2 are inlined polynomials (Cephes' coefficients, within 2 ulp of libm)
  because LLVM cannot vectorize calls into libm without SVML (not in PyPI's llvmlite); the
  rotation into each section's frame takes cos/sin of φ from (x, y) / ρ and of θ from the
  half angle (tan θ/2 = ρ / (z + d)), so a solve needs 2 sincos and 6 atan2, all vectorized.
  The limits check is folded into the loop.
* ``_solve_rows``, any chain: the same closed form element by element (scalar libm).

The vectorizer's limits on run-time alias and SCEV checks (8 and 16) are below what a loop
writing five output arrays needs, so importing this module raises them for the process
(``llvmlite.binding.set_option``): it only lets more loops vectorize behind run-time checks,
it never changes a result.
"""

from __future__ import annotations

import math
import sys
import threading

import llvmlite.binding as _llvm
import numpy as np
from numba import njit
from trunkplan.kinematics.batch import BatchSolution, _limits_array
from trunkplan.kinematics.checks import check_array, check_points
from trunkplan.kinematics.limits import limit_arrays, within_limits_many
from trunkplan.kinematics.tolerances import AXIS_REL, BOUND_REL, ORIGIN_ABS

from ._kernels import _chain_row

_LLVM_OPTIONS = ("--runtime-memory-check-threshold=256", "--vectorize-scev-check-threshold=256")
if not getattr(_llvm, "_trunkplan_vector_options", False):  # once a process
    for _opt in _LLVM_OPTIONS:
        _llvm.set_option("trunkplan", _opt)
    _llvm._trunkplan_vector_options = True
_SOLVE3_READY = False  # _solve3 compiled (or loaded from the cache) in this process


@njit(cache=True, error_model="numpy")
def _solve_rows(tips, links, radii, dih, dead, hints, s, kappa, phi, ends, exists):  # pragma: no cover - compiled
    """Any chain, row by row: the collision checker's row solver (:func:`planner._kernels._chain_row`)."""
    n = links.shape[1]
    q = np.empty((n, 3))
    for b in range(links.shape[0]):
        exists[b] = _chain_row(b, tips, links, radii, False, dih, dead[b], hints[b], q, s, kappa, phi, ends)


# ---------------------------------------------------------------- the vectorized 3-section form

_PIO2_1 = 1.57079632673412561417e+00
_PIO2_1T = 6.07710050650619224932e-11
_TWO_OVER_PI = 0.63661977236758134308
_PI = math.pi
_PIO2 = math.pi / 2
_PIO4 = math.pi / 4
_MOREBITS = 6.123233995736765886130E-17


@njit(cache=True, inline="always", error_model="numpy")
def _sincos(x):
    k = math.floor(x * _TWO_OVER_PI + 0.5)
    r = (x - k * _PIO2_1) - k * _PIO2_1T
    z = r * r
    sp = ((((1.58962301576546568060E-10 * z - 2.50507477628578072866E-8) * z + 2.75573136213857245213E-6) * z
           - 1.98412698295895385996E-4) * z + 8.33333333332211858878E-3) * z - 1.66666666666666307295E-1
    cp = ((((-1.13585365213876817300E-11 * z + 2.08757008419747316778E-9) * z - 2.75573141792967388112E-7) * z
           + 2.48015872888517045348E-5) * z - 1.38888888888730564116E-3) * z + 4.16666666666665929218E-2
    sn = r + r * z * sp
    cs = 1.0 - 0.5 * z + z * z * cp
    q = k - 4.0 * math.floor(k * 0.25)
    s_out = sn if q == 0.0 else (cs if q == 1.0 else (-sn if q == 2.0 else -cs))
    c_out = cs if q == 0.0 else (-sn if q == 1.0 else (-cs if q == 2.0 else sn))
    return s_out, c_out


@njit(cache=True, inline="always", error_model="numpy")
def _atan01(t):
    # atan of t in [0, 1] (Cephes atan: t > 0.66 reduced by pi/4)
    big = t > 0.66
    x = (t - 1.0) / (t + 1.0) if big else t
    y0 = _PIO4 if big else 0.0
    z = x * x
    p = (((-8.750608600031904122785E-1 * z - 1.615753718733365076637E1) * z - 7.500855792314704667340E1) * z
         - 1.228866684490136173410E2) * z - 6.485021904942025371773E1
    q = ((((z + 2.485846490142306297962E1) * z + 1.650270098316988542046E2) * z + 4.328810604912902668951E2) * z
         + 4.853903996359136964868E2) * z + 1.945506571482613964425E2
    w = x * (z * p / q) + x
    return y0 + (w + 0.5 * _MOREBITS if big else w)


@njit(cache=True, inline="always", error_model="numpy")
def _atan2(y, x):
    ax, ay = abs(x), abs(y)
    mx, mn = max(ax, ay), min(ax, ay)
    t = mn / mx if mx > 0.0 else 0.0
    a = _atan01(t)
    a = (_PIO2 - a) + _MOREBITS if ay > ax else a
    a = (_PI - a) + 2.0 * _MOREBITS if math.copysign(1.0, x) < 0.0 else a
    return math.copysign(a, y)


@njit(cache=True, inline="always", error_model="numpy")
def _arc(x, y, z, d, hint):
    """_solve_points for one section: s, kappa, phi, ok and the rotation's cos/sin of phi and theta."""
    rho = math.sqrt(x * x + y * y)
    dist2 = rho * rho + z * z
    chord2 = dist2 - d * d
    flip = chord2 < 0.0
    ph = _atan2(y, x)
    u = z + d
    a = _atan2(rho, u)
    th = 2.0 * (_PI - a if flip else a)
    ka = abs(2.0 * rho / chord2)
    sv = th / ka
    ok = (dist2 > ORIGIN_ABS * ORIGIN_ABS) & (chord2 != 0.0)
    axis = rho * rho <= (AXIS_REL * AXIS_REL) * dist2
    # the rotation: cos/sin of phi from x, y; of theta by the half angle (tan(theta/2) = rho / u)
    inv_rho = 1.0 / rho if rho > 0.0 else 0.0
    cp = x * inv_rho if rho > 0.0 else 1.0
    sp = y * inv_rho
    w2 = rho * rho + u * u
    cth = (u * u - rho * rho) / w2
    sth = 2.0 * rho * u / w2
    if flip:  # theta / 2 = pi - a: the same cosine, the sine negated; phi turned by pi
        ph = ph + _PI if ph <= 0.0 else ph - _PI
        cp, sp, sth = -cp, -sp, -sth
    if axis:
        ok = ok & (z > d)
        sv, ka, ph = z - d, 0.0, hint
        cth, sth = 1.0, 0.0
    return sv, ka, ph, ok, cp, sp, cth, sth


@njit(cache=True, inline="always", error_model="numpy")
def _circle(px, py, pz, R, r, l, sn_t, cs_t):  # noqa: E741  (l: the link length, as in kinematics.batch)
    c = min(max((r * r + R * R - l * l) / (2.0 * r * R), -1.0), 1.0)
    inv = 1.0 / R
    kx, ky, kz = px * inv, py * inv, pz * inv
    d = r * c
    h = r * math.sqrt(1.0 - c * c)
    sb = math.sqrt(kx * kx + ky * ky)
    ca = kx / sb if sb > 0.0 else 1.0
    sa = ky / sb if sb > 0.0 else 0.0
    a, bb = h * sn_t, h * cs_t
    return d * kx + a * (ca * kz) + bb * (-sa), d * ky + a * (sa * kz) + bb * ca, d * kz + a * (-sb)


@njit(cache=True, inline="always", error_model="numpy")
def _rot(vx, vy, vz, cp, sp, c, sn):
    x1 = cp * vx + sp * vy
    y1 = cp * vy - sp * vx
    x2 = c * x1 - sn * vz
    return cp * x2 - sp * y1, sp * x2 + cp * y1, sn * x1 + c * vz


@njit(cache=True, error_model="numpy")
def _solve3(tips, links, r1, t1, t2, dead, hints, s_lo, s_hi, k_hi, s, kappa, phi, ends, exists, within,
            valid):  # pragma: no cover - compiled
    """3-section solves on flat arrays (tips, links, s, kappa, phi, within: 3 a solve; ends: 9), branch-free
    so that LLVM vectorizes the loop: constant offsets only (flat indices), selects for the rare cases."""
    d0, d1, d2 = dead[0], dead[1], dead[2]
    h0, h1, h2 = hints[0], hints[1], hints[2]
    nan = math.nan
    for b in range(r1.shape[0]):
        px, py, pz = tips[3 * b], tips[3 * b + 1], tips[3 * b + 2]
        l0, l1, l2 = links[3 * b], links[3 * b + 1], links[3 * b + 2]
        R = math.sqrt(px * px + py * py + pz * pz)
        ok = R > ORIGIN_ABS
        # the second boundary point on its circle about the tip (eq. (4) bounds on r1)
        lo = max(abs(R - l2), max(0.0, 2.0 * max(l0, l1) - (l0 + l1)))
        hi = min(R + l2, l0 + l1)
        tol = BOUND_REL * max(1.0, hi)
        r = r1[b]
        ok = ok & (lo <= hi + tol) & (r >= lo - tol) & (r <= hi + tol)
        r = min(max(r, lo), max(lo, hi))
        ok = ok & (r > ORIGIN_ABS)
        sn_t, cs_t = _sincos(t1[b])
        qx, qy, qz = _circle(px, py, pz, R, r, l2, sn_t, cs_t)
        # the first boundary point
        tol = BOUND_REL * max(1.0, r + l1)
        ok = ok & (l0 >= abs(r - l1) - tol) & (l0 <= r + l1 + tol)
        sn_t, cs_t = _sincos(t2[b])
        ox, oy, oz = _circle(qx, qy, qz, r, l0, l1, sn_t, cs_t)
        # each section's arc in its base frame
        sa, ka, pa, g0, cp, sp, cc, sn = _arc(ox, oy, oz, d0, h0)
        ax, ay, az = _rot(qx - ox, qy - oy, qz - oz, cp, sp, cc, sn)
        bx, by, bz = _rot(px - ox, py - oy, pz - oz, cp, sp, cc, sn)
        sb, kb, pb, g1, cp, sp, cc, sn = _arc(ax, ay, az, d1, h1)
        bx, by, bz = _rot(bx - ax, by - ay, bz - az, cp, sp, cc, sn)
        sc, kc, pc, g2, cp, sp, cc, sn = _arc(bx, by, bz, d2, h2)
        ok = ok & g0 & g1 & g2
        if not ok:
            sa = ka = pa = sb = kb = pb = sc = kc = pc = nan
            ox = oy = oz = qx = qy = qz = px = py = pz = nan
        exists[b] = ok
        s[3 * b], s[3 * b + 1], s[3 * b + 2] = sa, sb, sc
        kappa[3 * b], kappa[3 * b + 1], kappa[3 * b + 2] = ka, kb, kc
        phi[3 * b], phi[3 * b + 1], phi[3 * b + 2] = pa, pb, pc
        ends[9 * b], ends[9 * b + 1], ends[9 * b + 2] = ox, oy, oz
        ends[9 * b + 3], ends[9 * b + 4], ends[9 * b + 5] = qx, qy, qz
        ends[9 * b + 6], ends[9 * b + 7], ends[9 * b + 8] = px, py, pz
        # kinematics.within_limits_many, masked by exists
        w0 = ok & (sa >= s_lo[0]) & (sa <= s_hi[0]) & (ka >= 0.0) & (ka <= k_hi[0])
        w1 = ok & (sb >= s_lo[1]) & (sb <= s_hi[1]) & (kb >= 0.0) & (kb <= k_hi[1])
        w2 = ok & (sc >= s_lo[2]) & (sc <= s_hi[2]) & (kc >= 0.0) & (kc <= k_hi[2])
        within[3 * b], within[3 * b + 1], within[3 * b + 2] = w0, w1, w2
        valid[b] = w0 & w1 & w2


def _call3(*args) -> None:
    """:func:`_solve3`; its first call in a process compiles it 8 doubles wide where the CPU has AVX-512
    (LLVM's cost model prefers 256-bit vectors on these CPUs; 512 measured 1.35x faster for this loop),
    forcing the width only while this one function compiles."""
    global _SOLVE3_READY
    if _SOLVE3_READY:
        _solve3(*args)
        return
    wide = "avx512f" in _llvm.get_host_cpu_features().flatten()
    if wide:
        _llvm.set_option("trunkplan", "--force-vector-width=8")
    try:
        _solve3(*args)
    finally:
        if wide:
            _llvm.set_option("trunkplan", "--force-vector-width=0")  # 0: the cost model decides again
        _SOLVE3_READY = True


#: A result at least this large [bytes] gets its arrays from one block, and the blocks of results that
#: nobody references any more are re-used (see :func:`_block`); smaller ones come from numpy as usual.
POOL_MIN_BYTES = 1 << 20
POOL_BLOCKS = 2  #: blocks kept for re-use: the previous result is still referenced while the next is made
_pool: list[np.ndarray] = []
_pool_lock = threading.Lock()
_BYTES_A_SOLVE = 8 * (3 + 3 + 3 + 9) + 1 + 3 + 1  # s, kappa, phi, ends (float64); exists, within, valid
_ALIGN = 64


def _block(nbytes: int) -> np.ndarray:
    """``nbytes`` of uninitialized memory, lock held: a kept block no result references any more (its
    pages are already in memory), else a new one, kept in place of the oldest.

    Fresh memory costs the kernel zeroing each page when it is first written: ~14 ns a solve, a
    quarter of the time of 10^6 solves. Re-using a block is safe only when nothing can see it: every
    array of a result is a view whose ``base`` is the block (numpy keeps the owner, not the chain),
    so the block's reference count is the pool's (and this function's) alone exactly when no array
    of any earlier result is alive."""
    for i in range(len(_pool)):
        blk = _pool[i]  # references: the pool's list, this variable, getrefcount's argument
        if nbytes <= blk.nbytes <= 2 * nbytes and sys.getrefcount(blk) == 3:
            _pool.append(_pool.pop(i))  # most recently used last
            return blk
    blk = np.empty(nbytes, dtype=np.uint8)
    _pool.append(blk)
    if len(_pool) > POOL_BLOCKS:
        _pool.pop(0)  # still alive while a result uses it; freed with that result
    return blk


def release_memory() -> None:
    """Drop the kept output blocks (results still in use keep theirs)."""
    with _pool_lock:
        _pool.clear()


def _new_arrays(flat: int):
    """s, kappa, phi, ends, exists, within, valid with flat leading axis, uninitialized (every element is
    written by :func:`_solve3`): separate numpy arrays when small, views of one pooled block when large."""
    if flat * _BYTES_A_SOLVE < POOL_MIN_BYTES:
        return (np.empty((flat, 3)), np.empty((flat, 3)), np.empty((flat, 3)), np.empty((flat, 3, 3)),
                np.empty(flat, dtype=np.bool_), np.empty((flat, 3), dtype=np.bool_), np.empty(flat, dtype=np.bool_))
    parts = ((np.float64, (flat, 3)), (np.float64, (flat, 3)), (np.float64, (flat, 3)), (np.float64, (flat, 3, 3)),
             (np.bool_, (flat,)), (np.bool_, (flat, 3)), (np.bool_, (flat,)))
    sizes = [np.dtype(dt).itemsize * math.prod(shape) for dt, shape in parts]
    offsets, total = [], 0
    for size in sizes:
        offsets.append(total)
        total += -(-size // _ALIGN) * _ALIGN
    with _pool_lock:  # the views (references to the block) exist before another thread can look at it
        blk = _block(total + _ALIGN)
        start = -blk.ctypes.data % _ALIGN
        return tuple(blk[start + off:start + off + size].view(dt).reshape(shape)
                     for off, size, (dt, shape) in zip(offsets, sizes, parts, strict=True))


def _out_arrays(out: BatchSolution | None, B: tuple, flat: int, limited: bool):
    """s, kappa, phi, ends, exists, within, valid with flat leading axis: new, or views of ``out``'s arrays."""
    if out is None:
        return _new_arrays(flat)
    shape = B + (3,)
    arrays = [(out.s, shape, np.float64), (out.kappa, shape, np.float64), (out.phi, shape, np.float64),
              (out.endpoints, shape + (3,), np.float64), (out.exists, B, np.bool_)]
    if limited:
        if out.within_limits is None or out.valid is out.exists:
            raise ValueError("out: a solution without limits cannot take one with limits")
        arrays += [(out.within_limits, shape, np.bool_), (out.valid, B, np.bool_)]
    for a, want, dtype in arrays:
        if a.shape != want or a.dtype != dtype or not a.flags.c_contiguous or not a.flags.writeable:
            raise ValueError(f"out: expected writeable C-contiguous {np.dtype(dtype).name} arrays of shape {want}, "
                             f"got {a.dtype.name} {a.shape}")
    if not limited and out.within_limits is not None:
        raise ValueError("out: a solution with limits cannot take one without (its flags would be stale)")
    views = [a.reshape((flat,) + a.shape[len(B):]) for a, _, _ in arrays]
    if not limited:
        views += [np.empty((flat, 3), dtype=np.bool_), np.empty(flat, dtype=np.bool_)]
    return tuple(views)


def _fast3(tips, links, r1, t1, t2, dead, hints, lim, B, out=None) -> BatchSolution:
    """:func:`_solve3` on broadcast inputs: tips B + (3,), links (3,) or B + (3,), r1/t1/t2 B; dead, hints (3,)."""
    flat = int(np.prod(B, dtype=np.int64))

    def col(a, width):
        return np.ascontiguousarray(np.broadcast_to(a, B + (width,)) if width else np.broadcast_to(a, B),
                                    dtype=np.float64).reshape(-1)
    try:
        tp, lk = col(tips, 3), col(links, 3)
        r, a, c = (col(v, 0) for v in (r1, t1, t2))
    except ValueError as exc:
        raise ValueError(f"tips, links, radii, dihedrals: leading shapes do not broadcast to {B}") from exc
    s, kappa, phi, ends, exists, within, valid = _out_arrays(out, B, flat, lim is not None)
    if lim is None:
        bounds = (np.full(3, -np.inf), np.full(3, np.inf), np.full(3, np.inf))
    else:
        la = limit_arrays(lim)
        bounds = (la.s_lo, la.s_hi, la.kappa_hi)
    if flat:
        _call3(tp, lk, r, a, c, np.ascontiguousarray(dead, dtype=np.float64),
                np.ascontiguousarray(hints, dtype=np.float64), *bounds, s.reshape(-1), kappa.reshape(-1),
                phi.reshape(-1), ends.reshape(-1), exists, within.reshape(-1), valid)
    if out is not None:  # filled in place
        return out
    shape = B + (3,)
    exists = exists.reshape(B)
    if lim is None:
        return BatchSolution(s.reshape(shape), kappa.reshape(shape), phi.reshape(shape), ends.reshape(shape + (3,)),
                             exists, None, exists)
    return BatchSolution(s.reshape(shape), kappa.reshape(shape), phi.reshape(shape), ends.reshape(shape + (3,)),
                         exists, within.reshape(shape), valid.reshape(B))


def _inputs(tips, links, dead_lengths, phi_hints, radii=None, dihedrals=None):
    tips = check_points(tips, "tips")
    links = check_array(links, "links", min_ndim=1)
    n = links.shape[-1]
    if radii is not None:
        radii = check_array(radii, "radii", (max(n - 2, 0),), min_ndim=1)
        dihedrals = check_array(dihedrals, "dihedrals", (max(n - 1, 0),), min_ndim=1)
    if np.any(links < 0):
        raise ValueError("links: expected non-negative lengths")
    dead = np.zeros(n) if dead_lengths is None else check_array(dead_lengths, "dead_lengths", (n,), min_ndim=1)
    if np.any(dead < 0):
        raise ValueError("dead_lengths: expected non-negative lengths")
    hints = np.zeros(n) if phi_hints is None else check_array(phi_hints, "phi_hints", min_ndim=1)
    return tips, links, n, radii, dihedrals, dead, hints


def solve_chain_many(tips, links, radii, dihedrals, dead_lengths=None, limits=None, phi_hints=None) -> BatchSolution:
    """:func:`kinematics.solve_chain_many`, compiled: the same arguments, checks and result.

    Three sections with one set of dead lengths and hints (shape (3,)) take the vectorized loop
    (:func:`solve_many`); any other chain the per-element loop.
    """
    tips, links, n, radii, dihedrals, dead, hints = _inputs(tips, links, dead_lengths, phi_hints, radii, dihedrals)
    B = tips.shape[:-1]
    lim = None if limits is None else _limits_array(limits, n)
    if n == 3 and dead.shape == (3,) and hints.shape == (3,):
        try:
            r1 = np.broadcast_to(radii[..., 0], B)
            t1, t2 = np.broadcast_to(dihedrals[..., 0], B), np.broadcast_to(dihedrals[..., 1], B)
        except ValueError as exc:
            raise ValueError(f"tips, links, radii, dihedrals: leading shapes do not broadcast to {B}") from exc
        return _fast3(tips, links, r1, t1, t2, dead, hints, lim, B)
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


def solve_many(tips, links, r1, theta1, theta2, dead_lengths=None, limits=None, phi_hints=None,
               out: BatchSolution | None = None) -> BatchSolution:
    """:func:`kinematics.solve_many` (3-section trunks), compiled and vectorized: the same arguments,
    checks and result (to round-off; ``trunkplan bench kinematics`` and the tests compare them).

    out : BatchSolution, optional — a previous result of the same shape (and with limits when
        ``limits`` is given) whose arrays are overwritten and returned, instead of new ones.

    A large result (over :data:`POOL_MIN_BYTES`, ~7000 solves) has its arrays in one block of memory;
    the last :data:`POOL_BLOCKS` blocks are kept and re-used once no array of their result is
    referenced, so a loop that drops each result does not fault in fresh memory every call (which
    costs about a quarter of the time of 10^6 solves). The kept blocks stay allocated until
    :func:`release_memory`; an array kept from a large result keeps its whole block alive.
    """
    tips, links, n, _, _, dead, hints = _inputs(tips, links, dead_lengths, phi_hints)
    B = tips.shape[:-1]
    if n != 3:
        raise ValueError(f"links: expected shape (..., 3), got shape {links.shape}")
    r1, theta1, theta2 = (np.broadcast_to(np.asarray(v, dtype=float), B) for v in (r1, theta1, theta2))
    if dead.shape != (3,) or hints.shape != (3,):
        if out is not None:
            raise ValueError("out: only for one set of dead lengths and hints (shape (3,))")
        return solve_chain_many(tips, links, r1[..., None], np.stack([theta1, theta2], axis=-1), dead, limits, hints)
    lim = None if limits is None else _limits_array(limits, 3)
    return _fast3(tips, links, r1, theta1, theta2, dead, hints, lim, B, out)
