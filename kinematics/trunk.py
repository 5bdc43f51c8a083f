"""n serial sections (paper §III): forward kinematics and the multi-section inverse."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .checks import check_lengths, check_points
from .errors import UnreachableError
from .section import Section, _local_tip, _rotation, _solve_local

CONVENTIONS = ("bending_ends", "boundaries")


@dataclass(frozen=True)
class Forward:
    """Result of :func:`forward` for n sections (world = the trunk's base frame).

    bending_ends : ndarray, shape (n, 3) — end of each bending part [m]
    boundaries : ndarray, shape (n, 3) — end of each section, after its dead piece [m]
    frames : ndarray, shape (n, 4, 4) — base2boundary transform of each section end
    tip : ndarray, shape (3,) — ``boundaries[-1]``
    backbone : ndarray, shape (N, 3) — the base, ``points_per_section`` samples along each
        arc (its start excluded) and each dead-piece end, in order from base to tip
    backbone_section : ndarray of int, shape (N,) — 0-based section of each backbone point
        (the base point counts as section 0)
    """

    bending_ends: np.ndarray
    boundaries: np.ndarray
    frames: np.ndarray
    tip: np.ndarray
    backbone: np.ndarray
    backbone_section: np.ndarray


def _as_sections(sections) -> tuple[Section, ...]:
    out = []
    for i, sec in enumerate(sections):
        if not isinstance(sec, Section):
            try:
                sec = Section(**sec) if isinstance(sec, dict) else Section(*sec)
            except TypeError as exc:
                raise ValueError(f"sections[{i}]: expected (s, kappa, phi), got {sec!r}") from exc
        vals = (sec.s, sec.kappa, sec.phi)
        if not all(math.isfinite(float(v)) for v in vals):
            raise ValueError(f"sections[{i}]: expected finite numbers, got {vals!r}")
        if sec.s < 0 or sec.kappa < 0:
            raise ValueError(f"sections[{i}]: expected s >= 0 and kappa >= 0, got s={sec.s}, kappa={sec.kappa}")
        out.append(sec)
    if not out:
        raise ValueError("sections: expected at least one section, got none")
    return tuple(out)


def _dead(dead_lengths, n: int) -> np.ndarray:
    if dead_lengths is None:
        return np.zeros(n)
    return check_lengths(dead_lengths, "dead_lengths", n)


def forward(sections: Sequence[Section], dead_lengths=None, points_per_section: int = 16) -> Forward:
    """Forward kinematics of n sections with dead lengths.

    Parameters
    ----------
    sections : sequence of Section (or (s, kappa, phi) / mappings), base first
    dead_lengths : array-like, shape (n,), optional — straight piece after each bending part [m]
    points_per_section : int — backbone samples along each arc (>= 1)
    """
    secs = _as_sections(sections)
    n = len(secs)
    dead = _dead(dead_lengths, n)
    if points_per_section < 1:
        raise ValueError(f"points_per_section: expected >= 1, got {points_per_section}")
    T = np.eye(4)
    bending_ends = np.empty((n, 3))
    frames = np.empty((n, 4, 4))
    pts = [np.zeros(3)]
    owner = [0]
    fractions = np.arange(1, points_per_section + 1) / points_per_section
    for i, sec in enumerate(secs):
        R, p = T[:3, :3], T[:3, 3]
        local = np.array([_local_tip(sec.s * f, sec.kappa, sec.phi) for f in fractions])
        pts.extend(p + local @ R.T)
        owner.extend([i] * points_per_section)
        L = np.eye(4)
        L[:3, :3] = _rotation(sec.kappa * sec.s, sec.phi)
        L[:3, 3] = local[-1]
        T = T @ L
        bending_ends[i] = T[:3, 3]
        if dead[i] > 0:
            T = T.copy()
            T[:3, 3] = T[:3, 3] + dead[i] * T[:3, 2]
            pts.append(T[:3, 3].copy())
            owner.append(i)
        frames[i] = T
    boundaries = frames[:, :3, 3].copy()
    return Forward(bending_ends, boundaries, frames, boundaries[-1].copy(), np.array(pts), np.array(owner))


def _sections_from_local(
    pts: list[list[float]], dead: list[float], boundaries: bool, hints: list[float | None], label: str = "endpoints"
) -> tuple[Section, ...]:
    """Fit sections base first, moving the remaining points into each next base frame."""
    out = []
    n = len(pts)
    cos, sin = math.cos, math.sin
    for i in range(n):
        x, y, z = pts[i]
        d = dead[i] if boundaries else 0.0
        try:
            s, kappa, phi = _solve_local(x, y, z, d, hints[i])
        except UnreachableError as exc:
            raise UnreachableError(f"{label}[{i}]: section {i + 1} cannot reach it: {exc}",
                                   f"{label}[{i}]") from None
        out.append(Section(s, kappa, phi))
        if i + 1 == n:
            break
        theta = kappa * s
        cp, sp, c, sn = cos(phi), sin(phi), cos(theta), sin(theta)
        shift = 0.0 if boundaries else dead[i]
        for j in range(i + 1, n):
            q = pts[j]
            # R(ω, −θ)(q − p_cur) with R = Rz(φ) Ry(θ) Rz(−φ), then the dead-piece shift
            vx, vy, vz = q[0] - x, q[1] - y, q[2] - z
            x1 = cp * vx + sp * vy
            y1 = cp * vy - sp * vx
            x2 = c * x1 - sn * vz
            pts[j] = [cp * x2 - sp * y1, sp * x2 + cp * y1, sn * x1 + c * vz - shift]
    return tuple(out)


def sections_from_endpoints(
    endpoints, dead_lengths=None, convention: str = "bending_ends", phi_hints=None
) -> tuple[Section, ...]:
    """Multi-section inverse (paper §III.A, §III.B).

    Parameters
    ----------
    endpoints : array-like, shape (n, 3) — one point a section, base first, in the base frame [m]
    dead_lengths : array-like, shape (n,), optional — dead piece after each bending part [m]
    convention : ``"bending_ends"`` — the points are ends of the bending parts (the paper's
        convention, frame compensation ``p_next ← R(ω, −θ)(p_next − p_cur) − [0, 0, d_cur]``);
        ``"boundaries"`` — the points are section ends after the dead pieces (what the
        endpoint solver produces), each solved with the closed form of ARCHITECTURE.md §3.
    phi_hints : sequence of float or None, optional — φ kept by straight sections

    Returns
    -------
    tuple of n Section

    Raises
    ------
    UnreachableError when a point is at its section's base or behind it on the axis.
    """
    if convention not in CONVENTIONS:
        raise ValueError(f"convention: expected one of {CONVENTIONS}, got {convention!r}")
    pts = check_points(endpoints, "endpoints")
    if pts.ndim != 2 or pts.shape[0] < 1:
        raise ValueError(f"endpoints: expected shape (n, 3) with n >= 1, got shape {pts.shape}")
    n = pts.shape[0]
    dead = _dead(dead_lengths, n).tolist()
    hints = [None] * n if phi_hints is None else list(phi_hints)
    if len(hints) != n:
        raise ValueError(f"phi_hints: expected {n} values, got {len(hints)}")
    return _sections_from_local(pts.tolist(), dead, convention == "boundaries", hints)
