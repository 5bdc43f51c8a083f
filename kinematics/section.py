"""One constant-curvature section (paper §II): forward map and closed-form inverse.

A section starts at its base frame with tangent +z and bends by the angle
``theta = kappa * s`` in the direction ``phi`` measured in the base xy plane.
Its tip is ``[(1-cos θ)cos φ/κ, (1-cos θ)sin φ/κ, sin θ/κ]`` (κ = 0: ``[0, 0, s]``),
and its tip frame is ``Rz(φ) Ry(θ) Rz(-φ)``: the paper's rotation by θ about
``ω = [-sin φ, cos φ, 0]``.

These are scalar (``math``) implementations for single calls; the vectorized
forms over leading axes live in :mod:`kinematics.batch` and are tested equal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .checks import check_point, check_scalar
from .errors import UnreachableError
from .tolerances import AXIS_REL, LIMIT_REL, ORIGIN_ABS

TWO_PI = 2.0 * math.pi


class Section(NamedTuple):
    """Configuration of one section (immutable; a NamedTuple so that hot loops stay cheap).

    s : float — arc length of the bending part [m], ``s >= 0``
    kappa : float — curvature [1/m], ``kappa >= 0``
    phi : float — bending direction in the base xy plane [rad]
    """

    s: float
    kappa: float
    phi: float = 0.0

    @property
    def theta(self) -> float:
        """Bending angle ``kappa * s`` [rad]."""
        return self.kappa * self.s

    def as_dict(self) -> dict[str, float]:
        return {"s": float(self.s), "kappa": float(self.kappa), "phi": float(self.phi)}


@dataclass(frozen=True, slots=True)
class SectionLimits:
    """Limits of one section: ``s_min <= s <= s_max`` [m], ``0 <= kappa <= kappa_max`` [1/m]."""

    s_min: float
    s_max: float
    kappa_max: float

    _lo: float = field(init=False, repr=False, compare=False)
    _hi: float = field(init=False, repr=False, compare=False)
    _kmax: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (0.0 <= self.s_min <= self.s_max) or not math.isfinite(self.s_max):
            raise ValueError(f"limits: expected 0 <= s_min <= s_max < inf, got {self.s_min}, {self.s_max}")
        if not (self.kappa_max >= 0.0):
            raise ValueError(f"limits: expected kappa_max >= 0, got {self.kappa_max}")
        # slack LIMIT_REL, precomputed because contains() runs in planners' inner loops
        tol_s = LIMIT_REL * max(1.0, self.s_max)
        object.__setattr__(self, "_lo", self.s_min - tol_s)
        object.__setattr__(self, "_hi", self.s_max + tol_s)
        object.__setattr__(self, "_kmax", self.kappa_max + LIMIT_REL * max(1.0, self.kappa_max))

    def contains(self, section: Section) -> bool:
        """True when ``section`` respects these limits (with relative slack LIMIT_REL); a negative κ does not."""
        return self._lo <= section[0] <= self._hi and 0.0 <= section[1] <= self._kmax


def _sinc(x: float) -> float:
    """sin(x)/x, exact at 0 and free of cancellation near it."""
    if abs(x) < 1e-4:
        x2 = x * x
        return 1.0 - x2 / 6.0 + x2 * x2 / 120.0
    return math.sin(x) / x


def _local_tip(s: float, kappa: float, phi: float) -> tuple[float, float, float]:
    """Tip of a section in its base frame; stable as kappa -> 0."""
    theta = kappa * s
    half = 0.5 * theta
    sh = _sinc(half)
    radial = s * half * sh * sh  # (1 - cos θ)/κ written without the 1/κ
    return radial * math.cos(phi), radial * math.sin(phi), s * _sinc(theta)


def tip_from_section(section: Section) -> np.ndarray:
    """Tip position of one section in its base frame.

    Returns
    -------
    tip : ndarray, shape (3,) — [m]
    """
    return np.array(_local_tip(section.s, section.kappa, section.phi))


def rotation_from_section(section: Section) -> np.ndarray:
    """Tip orientation ``Rz(φ) Ry(θ) Rz(-φ)`` of one section, shape (3, 3)."""
    return np.array(_rotation(section.kappa * section.s, section.phi))


def _rotation(theta: float, phi: float) -> tuple[tuple[float, float, float], ...]:
    c, s = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(phi), math.sin(phi)
    v = 1.0 - c
    return (
        (c + v * sp * sp, -v * sp * cp, s * cp),
        (-v * sp * cp, c + v * cp * cp, s * sp),
        (-s * cp, -s * sp, c),
    )


def base2tip(section: Section, dead_length: float = 0.0) -> np.ndarray:
    """Homogeneous transform from a section's base frame to its end (after the dead piece).

    section : Section
    dead_length : float — straight piece after the bending part, along its end tangent [m]

    Returns
    -------
    T : ndarray, shape (4, 4)
    """
    R = np.array(_rotation(section.kappa * section.s, section.phi))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.array(_local_tip(section.s, section.kappa, section.phi)) + dead_length * R[:, 2]
    return T


def _solve_local(
    x: float, y: float, z: float, dead_length: float, phi_hint: float | None
) -> tuple[float, float, float]:
    """(s, kappa, phi) of a section with dead piece ``dead_length`` whose end reaches (x, y, z).

    With d = 0 this is eqs. (1)-(3): φ = atan2(y, x), κ = 2ρ/(ρ² + z²), θ = 2·atan2(ρ, z)
    (equal to eq. (3) without its branch). With a dead piece d (ARCHITECTURE.md §3, boundary
    convention) the end satisfies ``tan(θ/2) = ρ/(z + d)`` and
    ``r = 1/κ = (ρ² + z² − d²)/(2ρ)``; when r < 0 the arc bends the other way
    (φ + π) and the dead piece swings back, with ``tan(θ/2) = ρ/(−(z + d))``.
    """
    rho = math.hypot(x, y)
    dist = math.sqrt(rho * rho + z * z)
    d = dead_length
    if dist <= ORIGIN_ABS:
        if d > ORIGIN_ABS:
            raise UnreachableError(
                "point coincides with the section base: a section with a dead piece "
                "cannot end where it starts", "point"
            )
        raise UnreachableError(
            "point is at the section base (origin): every full circle reaches it, "
            "so the section is undetermined (paper §II.B, case 2)", "point"
        )
    if rho <= AXIS_REL * dist:
        if z <= 0.0:
            raise UnreachableError(
                f"point lies on the -z axis (z = {z:.6g} m): a constant-curvature section "
                "cannot reach behind its base (paper §II.B, case 3)", "point"
            )
        if z <= d:
            raise UnreachableError(
                f"point lies on the +z axis at z = {z:.6g} m, inside the dead length "
                f"{d:.6g} m: no straight or bent section ends there", "point"
            )
        return z - d, 0.0, 0.0 if phi_hint is None else phi_hint
    chord2 = dist * dist - d * d
    phi = math.atan2(y, x)
    if chord2 >= 0.0:
        theta = 2.0 * math.atan2(rho, z + d)
        kappa = 2.0 * rho / chord2 if chord2 > 0.0 else math.inf
    else:
        phi = phi + math.pi if phi <= 0.0 else phi - math.pi
        theta = 2.0 * math.atan2(rho, -(z + d))
        kappa = -2.0 * rho / chord2
    if not math.isfinite(kappa):
        raise UnreachableError(
            f"point is exactly one dead length ({d:.6g} m) from the base off the axis: "
            "the section would need zero arc length and infinite curvature", "point"
        )
    return theta / kappa, kappa, phi


def section_from_point(point, phi_hint: float | None = None, dead_length: float = 0.0) -> Section:
    """Closed-form inverse of one section (paper §II, eqs. (1)–(3), §II.B).

    Parameters
    ----------
    point : array-like, shape (3,) — end of the section in its base frame [m]
    phi_hint : float, optional — φ to keep on the +z axis, where φ is free [rad]
    dead_length : float — a straight piece after the bending part [m]; ``point``
        is then the end of that piece (ARCHITECTURE.md §3, boundary convention)

    Returns
    -------
    Section with ``0 <= theta < 2π``.

    Raises
    ------
    UnreachableError
        At the origin (undetermined: any full circle) and on the −z axis (impossible).
    """
    x, y, z = check_point(point, "point").tolist()
    d = check_scalar(dead_length, "dead_length")
    if d < 0:
        raise ValueError(f"dead_length: expected a non-negative length, got {d}")
    hint = None if phi_hint is None else check_scalar(phi_hint, "phi_hint")
    return Section(*_solve_local(x, y, z, d, hint))
