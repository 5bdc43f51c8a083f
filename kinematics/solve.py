"""Complete inverse kinematics in one call: §IV (boundaries) then §III (sections)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .checks import check_array, check_scalar, check_vector
from .endpoints import _chain
from .section import Section, SectionLimits
from .trunk import _sections_from_local

_NO_HINTS = [[None] * n for n in range(9)]


class Solution:
    """Result of :func:`solve` (a slotted class: created once per solve in hot loops).

    endpoints : ndarray, shape (n, 3) — section boundaries p1 … pn [m]
    sections : tuple of n Section
    within_limits : tuple of n bool, or None when no limits were given
    """

    __slots__ = ("endpoints", "sections", "within_limits")

    def __init__(self, endpoints: np.ndarray, sections: tuple[Section, ...], within_limits=None):
        self.endpoints = endpoints
        self.sections = sections
        self.within_limits = within_limits

    def __repr__(self) -> str:
        return f"Solution(sections={self.sections!r}, within_limits={self.within_limits!r})"

    @property
    def valid(self) -> bool:
        """True when limits were given and every section is within them."""
        return self.within_limits is not None and all(self.within_limits)


def as_limits(limits, n: int) -> tuple[SectionLimits, ...]:
    """Limits as n SectionLimits from SectionLimits or rows ``[s_min, s_max, kappa_max]``."""
    if len(limits) != n:
        raise ValueError(f"limits: expected {n} sections' limits, got {len(limits)}")
    out = []
    for i, lim in enumerate(limits):
        if isinstance(lim, SectionLimits):
            out.append(lim)
            continue
        row = check_array(lim, f"limits[{i}]", (3,))
        try:
            out.append(SectionLimits(*row.tolist()))
        except ValueError as exc:
            raise ValueError(f"limits[{i}]: {exc}") from exc
    return tuple(out)


def _check_common(tip, links, dead_lengths, limits, n: int | None):
    tip = check_vector(tip, "tip", 3)
    links = check_vector(links, "links", n)
    if links and min(links) < 0:
        raise ValueError(f"links: expected non-negative lengths, got {links!r}")
    n = len(links)
    dead = [0.0] * n if dead_lengths is None else check_vector(dead_lengths, "dead_lengths", n)
    if dead and min(dead) < 0:
        raise ValueError(f"dead_lengths: expected non-negative lengths, got {dead!r}")
    lims = None if limits is None else as_limits(limits, n)
    return tip, links, dead, lims


def solve_chain(
    tip,
    links,
    radii: Sequence[float] = (),
    dihedrals: Sequence[float] = (),
    dead_lengths=None,
    limits=None,
    phi_hints=None,
    check: bool = True,
) -> Solution:
    """Inverse kinematics of an n-section trunk from its 2n − 3 redundancy numbers.

    See :func:`kinematics.endpoints.chain_endpoints_from_redundancy` for the redundancy
    and :func:`kinematics.trunk.sections_from_endpoints` (``boundaries``) for the fit.
    ``check=False`` skips input validation for hot loops.
    """
    if check:
        tip, links, dead, lims = _check_common(tip, links, dead_lengths, limits, None)
        n = len(links)
        radii = check_vector(radii, "radii")
        dihedrals = check_vector(dihedrals, "dihedrals")
        if len(radii) != max(n - 2, 0) or len(dihedrals) != max(n - 1, 0):
            raise ValueError(
                f"redundancy: a {n}-section chain takes {max(n - 2, 0)} radii and "
                f"{max(n - 1, 0)} dihedrals, got {len(radii)} and {len(dihedrals)}"
            )
    else:
        n = len(links)
        dead = [0.0] * n if dead_lengths is None else list(dead_lengths)
        lims = limits
    pts = _chain(tip, links, radii, dihedrals)
    hints = _NO_HINTS[n] if phi_hints is None and n < len(_NO_HINTS) else phi_hints or [None] * n
    sections = _sections_from_local([list(p) for p in pts], dead, True, hints)
    flags = None if lims is None else tuple([lim.contains(sec) for lim, sec in zip(lims, sections, strict=True)])
    return Solution(np.array(pts), sections, flags)


def solve(
    tip, links, r1, theta1, theta2, dead_lengths=None, limits=None, phi_hints=None, check: bool = True
) -> Solution:
    """Inverse kinematics of a 3-section trunk from the paper's redundancy (§IV, then §III).

    Parameters
    ----------
    tip : array-like, shape (3,) — tip position in the base frame [m]
    links : array-like, shape (3,) — chord lengths l1, l2, l3 between boundaries [m]
    r1 : float — |p2| [m], within eq. (4)
    theta1, theta2 : float — dihedral angles [rad]
    dead_lengths : array-like, shape (3,), optional — dead piece of each section [m]
    limits : 3 SectionLimits or rows [s_min, s_max, kappa_max], optional
    phi_hints : φ kept by straight sections, optional

    Returns
    -------
    Solution with boundaries, sections and per-section within-limits flags.
    """
    if check:
        tip, links, dead, limits = _check_common(tip, links, dead_lengths, limits, 3)
        r1, theta1, theta2 = check_scalar(r1, "r1"), check_scalar(theta1, "theta1"), check_scalar(theta2, "theta2")
        dead_lengths = dead
    return solve_chain(tip, links, (r1,), (theta1, theta2), dead_lengths, limits, phi_hints, check=False)
