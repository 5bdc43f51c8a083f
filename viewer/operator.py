"""Operator mode (the paper's OctArm interface): a posture steered by tip, redundancy and link lengths.

The state is the tip p_n, the chord lengths l_k and the redundancy of §IV — for three sections
(r1, θ1, θ2), in general radii r_1 … r_{n−2} and dihedrals θ_1 … θ_{n−1}. Each radius is kept
*normalized* to its bounds (0 = lower, 1 = upper bound of eq. (4) and its chain analogue, by
:func:`kinematics.radii_from_normalized`; a collapsed interval reads back as 0.5), so a slider
position stays feasible as the tip or the links move. Every change solves the
closed-form IK; a change with no solution raises and leaves the state as it was.
"""

from __future__ import annotations

import numpy as np
from trunkplan.kinematics import (
    Robot,
    Section,
    UnreachableError,
    chain_radius_bounds,
    chain_radius_bounds_many,
    chain_redundancy_from_endpoints,
    check_sections,
    forward,
    normalized_from_radii,
    radii_from_normalized,
    solve_chain,
)


class Operator:
    """A posture of ``robot`` held as (tip, links, normalized radii, dihedrals).

    Parameters
    ----------
    robot : kinematics.Robot with n >= 2 sections
    sections : initial posture, (n, 3) array or sequence of Section
    """

    def __init__(self, robot: Robot, sections) -> None:
        if robot.n < 2:
            raise ValueError(f"operator mode needs a trunk of two or more sections; {robot.name!r} has {robot.n}")
        self.robot = robot
        self.dihedrals = np.zeros(robot.n - 1)
        self.set_posture(sections)

    # ---------------------------------------------------------------- reading

    @property
    def n(self) -> int:
        return self.robot.n

    def radius_bounds(self, tip=None, links=None, radii=None) -> list[tuple[float, float]]:
        """Bounds of r_1 … r_{n−2} (tip inward, each given the outer ones) [m]."""
        tip = self.tip if tip is None else np.asarray(tip, dtype=float)
        links = self.links if links is None else np.asarray(links, dtype=float)
        radii = self.radii if radii is None else list(radii)
        out = []
        outer: list[float] = []
        for k in range(self.n - 3, -1, -1):  # r_{n-2} first
            out.append(chain_radius_bounds(tip.tolist(), links.tolist(), outer))
            outer.append(radii[k])
        return out[::-1]

    def _radii_from_normalized(self, tip, links, u) -> list[float]:
        radii, ok = radii_from_normalized(tip, links, np.clip(u, 0.0, 1.0))
        if not ok:
            lo, hi, fine = chain_radius_bounds_many(tip, links, radii)
            bad = [k for k in range(self.n - 2) if not fine[k]]
            if not bad:
                raise UnreachableError("tip: at the base the redundancy is undefined; move the tip away from it")
            k = bad[-1]  # the outermost: radii are chosen from the tip inward
            lo, hi = chain_radius_bounds(list(tip), list(links), radii[k + 1 :][::-1])
            raise UnreachableError(
                f"r{k + 1}: no feasible value (bounds [{lo:.4g}, {hi:.4g}]): the tip is out of reach of "
                f"links {np.round(links, 4).tolist()}"
            )
        return radii

    # ---------------------------------------------------------------- solving

    def _solve(self, tip, links, u, dihedrals):
        radii = self._radii_from_normalized(tip, links, u)
        sol = solve_chain(tip, links, radii, dihedrals, self.robot.dead_lengths, self.robot.limits,
                          phi_hints=[sec[2] for sec in self.sections] if hasattr(self, "sections") else None)
        return radii, sol

    def _commit(self, tip, links, u, dihedrals) -> None:
        radii, sol = self._solve(tip, links, u, dihedrals)
        self.tip = np.asarray(tip, dtype=float)
        self.links = np.asarray(links, dtype=float)
        self.u = np.asarray(u, dtype=float)
        self.dihedrals = np.asarray(dihedrals, dtype=float)
        self.radii = radii
        self.sections = tuple(Section(*sec) for sec in sol.sections)
        self.within_limits = tuple(bool(f) for f in sol.within_limits)
        self.endpoints = np.asarray(sol.endpoints)

    def set_tip(self, tip) -> None:
        """Move the tip [m], keeping links and the normalized redundancy."""
        self._commit(np.asarray(tip, dtype=float), self.links, self.u, self.dihedrals)

    def set_redundancy(self, u=None, dihedrals=None) -> None:
        """Change normalized radii ``u`` (n − 2 values in [0, 1]) and/or dihedrals [rad]; the tip stays."""
        u = self.u if u is None else np.asarray(u, dtype=float).reshape(self.n - 2)
        d = self.dihedrals if dihedrals is None else np.asarray(dihedrals, dtype=float).reshape(self.n - 1)
        self._commit(self.tip, self.links, u, d)

    def set_links(self, links) -> None:
        """Change the chord lengths [m]; the tip and the normalized redundancy stay."""
        self._commit(self.tip, np.asarray(links, dtype=float).reshape(self.n), self.u, self.dihedrals)

    def set_posture(self, sections) -> None:
        """Take a posture (e.g. a plan waypoint) and read its tip, links and redundancy back."""
        secs = tuple(Section(*map(float, row[:3])) for row in np.asarray(sections, dtype=float))
        if len(secs) != self.n:
            raise ValueError(f"sections: expected {self.n} sections, got {len(secs)}")
        fw = forward(secs, self.robot.dead_lengths, 1)
        links, radii, dihedrals = chain_redundancy_from_endpoints(fw.boundaries, hints=list(self.dihedrals))
        tip = fw.tip
        u, _ = normalized_from_radii(tip, links, radii)  # a collapsed interval reads back as 0.5
        u = np.array(u)
        self.tip, self.links, self.u, self.dihedrals = tip, np.asarray(links), u, np.array(dihedrals)
        self.radii = list(radii)
        self.sections = secs
        self.within_limits = check_sections(self.robot, secs).within_limits
        self.endpoints = fw.boundaries
