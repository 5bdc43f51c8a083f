"""Optimization objectives: maximal clearance, minimal bending (Σ κ² s), path length.

Each objective has two faces: a numpy cost of postures and paths (used to pick postures,
goal states and the best of several attempts) and an OMPL objective for its optimizing
planners (RRTstar, BITstar, AORRTC, PRMstar).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: Clearance below which the clearance cost saturates [m]: keeps 1/clearance finite at contact.
_CLEARANCE_FLOOR = 1e-3


def bending(s: np.ndarray, kappa: np.ndarray) -> np.ndarray:
    """Bending energy proxy Σ κ² s of postures (..., n) -> (...) [1/m]."""
    return np.sum(kappa * kappa * s, axis=-1)


def tube_path_length(points: np.ndarray) -> float:
    """Sum over consecutive postures of the largest backbone-point displacement [m].

    points : shape (m, N, 3) — backbone points of the m postures of a path
    """
    if len(points) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(points, axis=0), axis=-1).max(axis=-1).sum())


@dataclass(frozen=True)
class Objective:
    """One objective by name: ``clearance``, ``bending`` or ``length`` (lower cost is better)."""

    name: str

    def posture_costs(self, s: np.ndarray, kappa: np.ndarray, clearance: np.ndarray | None) -> np.ndarray:
        """Cost of postures (B, n); ``clearance`` (B,) is needed by ``clearance`` only."""
        if self.name == "clearance":
            return -np.asarray(clearance, dtype=float)
        return bending(s, kappa)

    def path_cost(self, metrics: dict, s: np.ndarray, kappa: np.ndarray) -> float:
        """Cost of a finished path from its metrics and dense sections (m, n)."""
        if self.name == "clearance":
            return -float(metrics["min_clearance"])
        if self.name == "bending":
            return float(bending(s, kappa).mean())
        return float(metrics["path_length"])

    def ompl(self, si, to_vector: Callable, live: list) -> object:
        """The OMPL objective on SpaceInformation ``si``.

        to_vector : OMPL state -> state vector
        live : ``[validity, ...]`` — reached only through this list, which the caller empties after
            solving, so the objective forms no lasting C++ <-> Python cycle
        """
        from ompl import base as ob

        if self.name == "length":
            # wrapped: OMPL's direct informed sampler rejects compound spaces with SO(2) parts
            obj = ob.MultiOptimizationObjective(si)
            obj.addObjective(ob.PathLengthOptimizationObjective(si), 1.0)
            return obj
        cost_of = _clearance_cost if self.name == "clearance" else _bending_cost

        class _Integral(ob.OptimizationObjective):
            """∫ c(x) ds along the motion, trapezoid over its two ends (as StateCostIntegral)."""

            def stateCost(self, state):
                return ob.Cost(cost_of(live[0], to_vector(state)) if live else math.inf)

            def motionCost(self, a, b):
                if not live:
                    return ob.Cost(math.inf)
                xa, xb = to_vector(a), to_vector(b)
                ca, cb = cost_of(live[0], xa), cost_of(live[0], xb)
                return ob.Cost(0.5 * (ca + cb) * live[0].space.distance(xa, xb))

        return _Integral(si)


def _clearance_cost(validity, x: np.ndarray) -> float:
    sol = validity.kinematic(x)
    if not sol.valid[0]:
        return math.inf
    return 1.0 / max(validity.clearance(sol, 0), _CLEARANCE_FLOOR)


def _bending_cost(validity, x: np.ndarray) -> float:
    sol = validity.kinematic(x)
    if not sol.valid[0]:
        return math.inf
    return 1.0 + float(bending(sol.s[0], sol.kappa[0]))


OBJECTIVES = ("clearance", "bending", "length")


def objective(name: str | None, mode: str) -> Objective:
    """The objective of a name (None: clearance for ``posture``, length otherwise)."""
    name = name or ("clearance" if mode == "posture" else "length")
    if name not in OBJECTIVES:
        raise ValueError(f"objective: expected one of {', '.join(OBJECTIVES)}, got {name!r}")
    return Objective(name)
