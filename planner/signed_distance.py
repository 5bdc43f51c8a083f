"""Exact signed distance between a capsule and a primitive obstacle, without fcl.

fcl's signed distance (GJK/EPA) can loop forever on degenerate contacts, e.g. a sphere
centred on a capsule's axis; a planner or viewer must never hang on a posture. For a
convex primitive the signed distance field ``sd(p)`` is convex, so along a capsule's
segment ``a + t (b − a)`` it has one minimum, found by golden-section search; the
capsule's signed distance is that minimum less its radius.
"""

from __future__ import annotations

import math

import numpy as np

_GOLD = (math.sqrt(5.0) - 1.0) / 2.0
#: golden-section steps: the bracket shrinks to 0.618^60 ≈ 3e-13 of the segment
_STEPS = 60


def _sd_local(shape: str, dims, p: np.ndarray) -> float:
    """Signed distance [m] of point ``p`` (obstacle frame) to a primitive centred at the origin."""
    if shape == "sphere":
        return float(np.linalg.norm(p)) - dims[0]
    if shape == "box":
        q = np.abs(p) - 0.5 * np.asarray(dims, dtype=float)
        return float(np.linalg.norm(np.maximum(q, 0.0)) + min(q.max(), 0.0))
    if shape == "cylinder":
        r, length = dims
        d = np.array([math.hypot(p[0], p[1]) - r, abs(p[2]) - 0.5 * length])
        return float(np.linalg.norm(np.maximum(d, 0.0)) + min(d.max(), 0.0))
    if shape == "capsule":  # ``length`` is the cylindrical part, along local z
        r, length = dims
        h = 0.5 * length
        return float(np.linalg.norm(p - np.array([0.0, 0.0, min(max(p[2], -h), h)]))) - r
    raise ValueError(f"shape: no analytic signed distance for {shape!r}")


def capsule_signed_distance(a, b, radius: float, shape: str, dims, position, rotation) -> float:
    """Signed distance [m] (negative: penetration depth) of the capsule with segment ``a``–``b``
    and ``radius`` to a box, sphere, cylinder or capsule at ``position`` with ``rotation`` (3×3)."""
    R = np.asarray(rotation, dtype=float)
    pos = np.asarray(position, dtype=float)
    a = R.T @ (np.asarray(a, dtype=float) - pos)
    b = R.T @ (np.asarray(b, dtype=float) - pos)
    d = b - a

    def f(t: float) -> float:
        return _sd_local(shape, dims, a + t * d)

    lo, hi = 0.0, 1.0
    x1, x2 = hi - _GOLD * (hi - lo), lo + _GOLD * (hi - lo)
    f1, f2 = f(x1), f(x2)
    for _ in range(_STEPS):
        if f1 <= f2:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - _GOLD * (hi - lo)
            f1 = f(x1)
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + _GOLD * (hi - lo)
            f2 = f(x2)
    return min(f(0.0), f(1.0), f1, f2) - radius
