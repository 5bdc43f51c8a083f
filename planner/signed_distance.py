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


def _sd_local(shape: str, dims):
    """The signed distance [m] of a point (x, y, z) in the obstacle's frame to a primitive centred
    at the origin, as a function of three floats (scalar math: a call is a few hundred ns)."""
    if shape == "sphere":
        (r,) = dims
        return lambda x, y, z: math.sqrt(x * x + y * y + z * z) - r
    if shape == "box":
        hx, hy, hz = (0.5 * float(v) for v in dims)

        def box(x, y, z):
            qx, qy, qz = abs(x) - hx, abs(y) - hy, abs(z) - hz
            ox, oy, oz = max(qx, 0.0), max(qy, 0.0), max(qz, 0.0)
            return math.sqrt(ox * ox + oy * oy + oz * oz) + min(max(qx, qy, qz), 0.0)

        return box
    if shape == "cylinder":
        r, length = dims
        h = 0.5 * length

        def cylinder(x, y, z):
            dr, dz = math.hypot(x, y) - r, abs(z) - h
            o1, o2 = max(dr, 0.0), max(dz, 0.0)
            return math.sqrt(o1 * o1 + o2 * o2) + min(max(dr, dz), 0.0)

        return cylinder
    if shape == "capsule":  # ``length`` is the cylindrical part, along local z
        r, length = dims
        h = 0.5 * length

        def capsule(x, y, z):
            w = z - min(max(z, -h), h)
            return math.sqrt(x * x + y * y + w * w) - r

        return capsule
    raise ValueError(f"shape: no analytic signed distance for {shape!r}")


def capsule_signed_distance(a, b, radius: float, shape: str, dims, position, rotation) -> float:
    """Signed distance [m] (negative: penetration depth) of the capsule with segment ``a``–``b``
    and ``radius`` to a box, sphere, cylinder or capsule at ``position`` with ``rotation`` (3×3)."""
    R = np.asarray(rotation, dtype=float)
    pos = np.asarray(position, dtype=float)
    a = R.T @ (np.asarray(a, dtype=float) - pos)
    b = R.T @ (np.asarray(b, dtype=float) - pos)
    (ax, ay, az), (dx, dy, dz) = a.tolist(), (b - a).tolist()
    sd = _sd_local(shape, dims)

    def f(t: float) -> float:
        return sd(ax + t * dx, ay + t * dy, az + t * dz)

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
