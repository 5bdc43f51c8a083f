"""Actuator space of a section (ARCHITECTURE.md §3, after Webster & Jones 2010).

The bending actuators of a section sit on a ring of radius d at angles σ_i. Their
lengths are ``l_i = s (1 − κ d cos(σ_i − φ))``, which is linear in
``q = (s, κ s cos φ, κ s sin φ)``: ``l = A q`` with rows ``A_i = [1, −d cos σ_i, −d sin σ_i]``.
The inverse solves that linear system (least squares for more than three
actuators), so it is exact for any layout of rank 3 and continuous through the
straight posture, where φ is undefined.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .checks import check_array, check_scalar
from .section import Section
from .tolerances import AXIS_REL


def _layout(ring_radius: float, angles) -> tuple[np.ndarray, np.ndarray]:
    """The layout matrix A (m, 3) of a section's actuators and its pseudo-inverse, transposed."""
    d = check_scalar(ring_radius, "ring_radius")
    if d <= 0:
        raise ValueError(f"ring_radius: expected a positive radius, got {d}")
    sigma = check_array(angles, "angles")
    if sigma.ndim != 1 or sigma.size < 3:
        raise ValueError(f"angles: expected at least 3 actuator angles, got shape {sigma.shape}")
    return _layout_of(float(d), tuple(float(a) for a in sigma))


@lru_cache(maxsize=256)
def _layout_of(d: float, sigma: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    # cached: a robot has a few layouts, and the streamers convert every setpoint (two SVDs a call,
    # ~150 µs a section, were most of a live setpoint's limit check)
    s = np.array(sigma)
    A = np.column_stack([np.ones_like(s), -d * np.cos(s), -d * np.sin(s)])
    if np.linalg.matrix_rank(A) < 3:
        raise ValueError(f"angles: actuator layout {np.degrees(s).tolist()} deg is degenerate (rank < 3)")
    pinv_t = np.linalg.pinv(A).T
    A.setflags(write=False)
    pinv_t.setflags(write=False)
    return A, pinv_t


def actuator_lengths_from_sections(s, kappa, phi, ring_radius: float, angles) -> np.ndarray:
    """Actuator lengths of sections, vectorized over leading axes.

    s, kappa, phi : array-like, shape (...) — section parameters [m, 1/m, rad]
    ring_radius : float — radius of the actuator ring [m]
    angles : array-like, shape (m,) — actuator angles σ_i [rad]

    Returns
    -------
    lengths : ndarray, shape (..., m) [m]
    """
    A, _ = _layout(ring_radius, angles)
    s, kappa, phi = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (s, kappa, phi)))
    theta = kappa * s
    q = np.stack([s, theta * np.cos(phi), theta * np.sin(phi)], axis=-1)
    return q @ A.T


def actuator_lengths(section: Section, ring_radius: float, angles) -> np.ndarray:
    """Actuator lengths of one section (a Section or (s, kappa, phi)), shape (m,) [m]. See the module docstring."""
    if not isinstance(section, Section):
        section = Section(*section)
    for name in ("s", "kappa", "phi"):
        if not math.isfinite(getattr(section, name)):
            raise ValueError(f"{name}: expected a finite number, got {getattr(section, name)}")
    if not section.s > 0:
        raise ValueError(f"s: expected a positive arc length, got {section.s}")
    lengths = actuator_lengths_from_sections(section.s, section.kappa, section.phi, ring_radius, angles)
    if (lengths <= 0).any():  # a bend tighter than the ring allows (κ ≥ 1 / ring_radius)
        raise ValueError(f"kappa: a bend of {section.kappa:g} 1/m makes an actuator on a ring of radius "
                         f"{float(ring_radius):g} m no longer than zero")
    return lengths


def sections_from_actuator_lengths(lengths, ring_radius: float, angles, phi_hint=0.0):
    """Exact inverse of :func:`actuator_lengths_from_sections`, vectorized.

    lengths : array-like, shape (..., m) [m]

    Returns
    -------
    s, kappa, phi : ndarrays, shape (...). Where the section is straight φ is ``phi_hint``.
    """
    A, pinv_t = _layout(ring_radius, angles)
    L = check_array(lengths, "lengths", (A.shape[0],))
    q = L @ pinv_t
    s, u, v = q[..., 0], q[..., 1], q[..., 2]
    if np.any(s <= 0):
        raise ValueError("lengths: they imply a non-positive arc length; no section has them")
    theta = np.hypot(u, v)
    straight = theta <= AXIS_REL * np.maximum(1.0, np.abs(s))
    phi = np.where(straight, phi_hint, np.arctan2(v, u))
    kappa = np.where(straight, 0.0, theta / s)
    return s, kappa, phi


def section_from_actuator_lengths(lengths, ring_radius: float, angles, phi_hint: float = 0.0) -> Section:
    """One section from its actuator lengths (exact inverse of :func:`actuator_lengths`)."""
    s, kappa, phi = sections_from_actuator_lengths(lengths, ring_radius, angles, phi_hint)  # (checks them)
    if (np.asarray(lengths, dtype=float) <= 0).any():
        raise ValueError("lengths: expected positive actuator lengths")
    if np.ndim(s) != 0:
        raise ValueError(f"lengths: expected one section's lengths, shape (m,), got {np.shape(lengths)}")
    return Section(float(s), float(kappa), float(phi))
