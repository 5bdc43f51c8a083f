"""The trunk tube as a chain of capsules (numpy only, vectorized over postures).

Each section's bending part is cut into ``m`` equal arcs; each arc becomes a capsule around
its chord, and each dead piece one more capsule. A chord of an arc of length L and
curvature κ strays from the arc by at most the sagitta

    e = (1 − cos(κL/2)) / κ = κ L² / 8 · sinc²(κL/4),

so a capsule of radius ``r + e`` around the chord contains every ball of radius r centred
on the arc: the model is conservative (a posture whose true tube touches an obstacle is
never reported free). ``m`` is chosen per section so that e stays below a tolerance at the
worst in-limit bend (κ_max, s_max); the inflation applied is the actual e of the posture.

Mount: the capsules of section 1 that start within ``r1 + e`` of the base (in arc length,
at the shortest extension) belong to the mount. Obstacles touching the base (a floor or
wall the trunk is mounted on) do not collide with them; every other pair is checked.

Self-contact: two parts of a smooth backbone whose curvature never exceeds κ* are, when
their arc separation g is at most πR* (R* = 1/κ*), at least ``2R* sin(g / 2R*)`` apart
(Schur's comparison theorem). Capsules closer than the gap G where that chord reaches the
sum of their radii are neighbours (the ball model would report the tube's own bend as a
contact); all pairs separated by at least G are checked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from trunkplan.formats import InputError
from trunkplan.kinematics import Robot

from . import kernels as _kernels

#: Chord error allowed at the worst in-limit bend, relative to the section's tube radius.
CHORD_TOL_REL = 0.1
#: Added to every inflated radius [m]: fcl's GJK answers distances and contacts to about 1e-6 m
#: (observed up to 3e-6 for capsule-box), so 10 µm keeps near-touching postures from being reported free.
PAD = 1e-5


@dataclass(frozen=True)
class Capsules:
    """Capsules of postures with leading shape B (C capsules each).

    start, end : ndarray, shape B + (C, 3) — segment ends [m]
    centre : ndarray, shape B + (C, 3) — segment midpoints [m]
    axis : ndarray, shape B + (C, 3) — unit segment direction (the mid tangent)
    length : ndarray, shape B + (C,) — segment length (fcl's ``lz``) [m]
    radius : ndarray, shape B + (C,) — tube radius plus chord-error inflation [m]
    section : ndarray of int, shape (C,) — 0-based section of each capsule
    quat : ndarray, shape B + (C, 4) — fcl's [w, x, y, z] of a rotation taking +z to ``axis``
    """

    start: np.ndarray
    end: np.ndarray
    centre: np.ndarray
    axis: np.ndarray
    length: np.ndarray
    radius: np.ndarray
    section: np.ndarray
    quat: np.ndarray


#: Capsules of one tube, at most: the shipped robots need 14-85 (the fine tube of clearance queries
#: 43-491); the self-contact pairs of N capsules take N²/2 entries.
MAX_CAPSULES = 2048


def _sinc(x: np.ndarray) -> np.ndarray:
    return np.sinc(x / np.pi)


def capsules_for_section(s_max: float, kappa_max: float, radius: float, tol_rel: float = CHORD_TOL_REL) -> int:
    """Fewest chord capsules for which the sagitta at (kappa_max, s_max) is ≤ ``tol_rel * radius``."""
    tol = tol_rel * radius
    theta = kappa_max * s_max
    if theta <= 0.0 or kappa_max <= 0.0:
        return 1
    # (1 - cos(θ/2m)) / κ <= tol  <=>  θ/2m <= acos(1 - κ tol)
    half = math.acos(max(-1.0, 1.0 - kappa_max * tol))
    if half <= 0.0:  # κ·tol below round-off (κ = 1e-300): one chord's sagitta, κ s²/8, is nothing
        return 1
    return max(1, math.ceil(theta / (2.0 * half) - 1e-12))


class Tube:
    """Capsule layout of a robot and the vectorized posture → capsules map.

    Parameters
    ----------
    robot : kinematics.Robot
    tol_rel : float — chord-error tolerance relative to each section's radius
    refine : sequence of int, optional — split each section's capsules into this many more
        (the fine tube of clearance queries, :func:`refinement`); ``parent`` maps each capsule
        to the capsule of the unrefined tube whose arc contains its arc
    """

    def __init__(self, robot: Robot, tol_rel: float = CHORD_TOL_REL, refine=None) -> None:
        self.robot = robot
        secs = robot.sections
        base = tuple(capsules_for_section(s.s_max, s.kappa_max, s.radius, tol_rel) for s in secs)
        split = tuple(refine) if refine is not None else (1,) * len(secs)
        self.counts = tuple(m * k for m, k in zip(base, split, strict=True))
        total = sum(self.counts) + sum(s.dead_length > 0 for s in secs)
        if total > MAX_CAPSULES:  # every robot file bound can hold and still need millions of capsules
            i = int(np.argmax(self.counts))
            raise InputError(robot.name, f"sections[{i}]", (
                f"the collision tube would need {total} capsules ({self.counts[i]} for this section), more than "
                f"{MAX_CAPSULES}: a section this long bent this tightly needs many, and a thin one more "
                f"(s_max {secs[i].s_max:g} m, max_curvature {secs[i].kappa_max:g} 1/m, radius {secs[i].radius:g} m)"))
        sec, f0, f1, fa, o1, bend, rad, m_of, parent = [], [], [], [], [], [], [], [], []
        for i, (spec, m) in enumerate(zip(secs, self.counts, strict=True)):
            first = len(set(parent))  # capsules of the unrefined tube before section i
            for k in range(m):
                sec.append(i), f0.append(k / m), f1.append((k + 1) / m), fa.append((k + 0.5) / m)
                o1.append(0.0), bend.append(True), rad.append(spec.radius), m_of.append(m)
                parent.append(first + k // split[i])
            if spec.dead_length > 0:
                sec.append(i), f0.append(1.0), f1.append(1.0), fa.append(1.0)
                o1.append(spec.dead_length), bend.append(False), rad.append(spec.radius), m_of.append(1)
                parent.append(first + base[i])
        self.parent = np.array(parent, dtype=np.int64)
        self.section = np.array(sec, dtype=np.int64)
        self._f0, self._f1, self._fa = np.array(f0), np.array(f1), np.array(fa)
        self._o1 = np.array(o1)
        self._bend = np.array(bend)
        self._r = np.array(rad)
        self._m = np.array(m_of, dtype=float)
        self.size = len(sec)
        self._dead = np.ascontiguousarray(robot.dead_lengths, dtype=float)
        # worst-case inflation of each capsule (κ_max, s_max): bounds for the mount and neighbour rules
        kmax = np.array([secs[i].kappa_max for i in sec])
        smax = np.array([secs[i].s_max for i in sec])
        self.max_inflation = np.where(self._bend, self._sagitta(smax / self._m, kmax), 0.0)
        self.mount = self._mount()
        self.pairs = self._pairs()

    @staticmethod
    def _sagitta(L: np.ndarray, kappa: np.ndarray) -> np.ndarray:
        return kappa * L * L / 8.0 * _sinc(kappa * L / 4.0) ** 2

    def _min_arcs(self) -> tuple[np.ndarray, np.ndarray]:
        """Arc position of each capsule's start and end at the shortest extension [m]."""
        secs = self.robot.sections
        offset, starts, ends = 0.0, [], []
        for i, spec in enumerate(secs):
            idx = np.nonzero(self.section == i)[0]
            for c in idx:
                if self._bend[c]:
                    starts.append(offset + self._f0[c] * spec.s_min)
                    ends.append(offset + self._f1[c] * spec.s_min)
                else:
                    starts.append(offset + spec.s_min)
                    ends.append(offset + spec.s_min + spec.dead_length)
            offset += spec.s_min + spec.dead_length
        return np.array(starts), np.array(ends)

    def _mount(self) -> np.ndarray:
        starts, _ = self._min_arcs()
        r1 = self.robot.sections[0].radius
        reach = r1 + float(self.max_inflation[self.section == 0].max())
        return (self.section == 0) & (starts < reach)

    def neighbour_gap(self) -> float:
        """Smallest arc gap G at which two capsules are checked for self-contact [m]."""
        kstar = max(s.kappa_max for s in self.robot.sections)
        reach = 2.0 * float(np.max(self._r + 2.0 * self.max_inflation))
        if kstar <= 0.0:
            return reach
        R = 1.0 / kstar
        return 2.0 * R * math.asin(min(1.0, reach / (2.0 * R))) + 1e-6

    def _pairs(self) -> np.ndarray:
        starts, ends = self._min_arcs()
        G = self.neighbour_gap()
        i, j = np.triu_indices(self.size, k=1)
        keep = starts[j] - ends[i] >= G
        return np.stack([i[keep], j[keep]], axis=-1).astype(np.intp)

    def capsules(self, s, kappa, phi) -> Capsules:
        """Capsules of postures ``(s, kappa, phi)``, each of shape B + (n,)."""
        s, kappa, phi = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (s, kappa, phi)))
        B = s.shape[:-1]
        n = s.shape[-1]
        if n != self.robot.n:
            raise ValueError(f"sections: robot {self.robot.name} has {self.robot.n} sections, got {n}")
        caps = self.capsules_flat(*(np.require(v.reshape(-1, n), np.float64, ("C", "W")) for v in (s, kappa, phi)))
        shp = B + (self.size,)
        return Capsules(*(a.reshape(shp + a.shape[2:]) for a in (caps.start, caps.end, caps.centre, caps.axis,
                                                                   caps.length, caps.radius)),
                        caps.section, caps.quat.reshape(shp + (4,)))

    def capsules_flat(self, S: np.ndarray, K: np.ndarray, P: np.ndarray) -> Capsules:
        """:meth:`capsules` of C-contiguous float64 arrays (Bf, n), without input checks (hot path)."""
        Bf, C = S.shape[0], self.size
        start, end, centre, axis = (np.empty((Bf, C, 3)) for _ in range(4))
        length, radius = np.empty((Bf, C)), np.empty((Bf, C))
        quat = np.empty((Bf, C, 4))
        _kernels.capsules(S, K, P, self.section, self._f0, self._f1, self._fa, self._o1, self._bend, self._r,
                          self._m, self._dead, PAD, start, end, centre, axis, length, radius, quat)
        return Capsules(start, end, centre, axis, length, radius, self.section, quat)


def refinement(robot: Robot, tol: float, tol_rel: float = CHORD_TOL_REL) -> tuple[int, ...]:
    """Per section, the split of each capsule for which the sagitta at the worst in-limit bend
    is at most ``tol`` [m] (the sagitta of an arc shrinks with the square of its length)."""
    out = []
    for s in robot.sections:
        m = capsules_for_section(s.s_max, s.kappa_max, s.radius, tol_rel)
        k = 1
        while float(Tube._sagitta(np.array(s.s_max / (m * k)), np.array(s.kappa_max))) > tol:
            k += 1
        out.append(k)
    return tuple(out)


def rotations_from_axes(axis: np.ndarray) -> np.ndarray:
    """Rotations whose third column is the unit vector ``axis`` (shape (..., 3)) -> (..., 3, 3).

    The minimal rotation taking +z to ``axis``; for axes near −z the rotation by π about x
    is composed first so the formula never divides by ~0.
    """
    a = np.asarray(axis, dtype=float)
    flip = a[..., 2] < -0.9
    x, y, z = a[..., 0], np.where(flip, -a[..., 1], a[..., 1]), np.where(flip, -a[..., 2], a[..., 2])
    k = 1.0 / (1.0 + z)
    R = np.empty(a.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1.0 - k * x * x
    R[..., 0, 1] = -k * x * y
    R[..., 0, 2] = x
    R[..., 1, 0] = -k * x * y
    R[..., 1, 1] = 1.0 - k * y * y
    R[..., 1, 2] = y
    R[..., 2, 0] = -x
    R[..., 2, 1] = -y
    R[..., 2, 2] = z
    if np.any(flip):  # R was built for F a, F = Rx(π); F R maps +z to a and is still a rotation
        F = np.diag([1.0, -1.0, -1.0])
        R = np.where(flip[..., None, None], F @ R, R)
    return R
