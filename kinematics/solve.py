"""Complete inverse kinematics in one call: §IV (boundaries) then §III (sections)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .checks import check_array, check_lengths, check_point, check_scalar
from .endpoints import _chain
from .section import Section, SectionLimits
from .trunk import _sections_from_local


@dataclass(frozen=True)
class Solution:
    """Result of :func:`solve`.

    endpoints : ndarray, shape (n, 3) — section boundaries p1 … pn [m]
    sections : tuple of n Section
    within_limits : tuple of n bool, or None when no limits were given
    """

    endpoints: np.ndarray
    sections: tuple[Section, ...]
    within_limits: tuple[bool, ...] | None = None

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
        tip = check_point(tip, "tip").tolist()
        links = check_lengths(links, "links").tolist()
        n = len(links)
        radii = [check_scalar(r, f"radii[{i}]") for i, r in enumerate(radii)]
        dihedrals = [check_scalar(t, f"dihedrals[{i}]") for i, t in enumerate(dihedrals)]
        if len(radii) != max(n - 2, 0) or len(dihedrals) != max(n - 1, 0):
            raise ValueError(
                f"redundancy: a {n}-section chain takes {max(n - 2, 0)} radii and "
                f"{max(n - 1, 0)} dihedrals, got {len(radii)} and {len(dihedrals)}"
            )
        dead = [0.0] * n if dead_lengths is None else check_lengths(dead_lengths, "dead_lengths", n).tolist()
        lims = None if limits is None else as_limits(limits, n)
    else:
        n = len(links)
        dead = [0.0] * n if dead_lengths is None else list(dead_lengths)
        lims = limits
    pts = _chain(tip, links, radii, dihedrals)
    hints = [None] * n if phi_hints is None else list(phi_hints)
    sections = _sections_from_local([list(p) for p in pts], dead, True, hints)
    flags = None if lims is None else tuple(lim.contains(sec) for lim, sec in zip(lims, sections, strict=True))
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
        links = check_lengths(links, "links", 3)
    return solve_chain(tip, links, (r1,), (theta1, theta2), dead_lengths, limits, phi_hints, check)
