"""State and motion validity in a :class:`~planner.spaces.TrunkSpace` (OMPL's two separate jobs).

A state is valid when its IK exists, every section is within its limits and the trunk
checker (collision issue) finds no collision. A motion is valid when every state along it
is, checked at a resolution stated as the largest displacement [m] of any backbone point
between consecutive checked states: the edge is subdivided until no point of the tube moves
further than that, so thin obstacles cannot slip between checks.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from trunkplan.kinematics import BatchSolution

from . import kernels as _kernels
from .spaces import BACKBONE_SAMPLES, TrunkSpace

#: Default motion-check resolution: max backbone displacement between checked states [m]. A third
#: of the thinnest tube radius (3.5 cm on octarm-vi's tip): a check cannot skip over a contact deeper
#: than that, and the waypoints (same spacing) are exactly what the checks saw.
MOTION_RESOLUTION = 0.01

#: Waypoint spacing of returned trajectories: max backbone displacement between waypoints [m].
WAYPOINT_RESOLUTION = 0.01

#: Subdivision rounds before an edge is declared too irregular to certify (each halves the gaps).
_MAX_REFINE = 8

#: State-space distance that typically moves the tube by 1 cm [-]: only seeds the subdivision,
#: which is then refined until the resolution holds.
_STATE_STEP = 0.04

#: Largest first guess of an edge's subdivision [-].
_MAX_GUESS = 64

#: Progress may not decrease along a ``follow`` motion by more than this (round-off) [-].
_PROGRESS_SLACK = 1e-9

#: States collision-checked between two looks at the deadline [-].
DEADLINE_CHUNK = 256

#: States collision-checked at a time when only the first valid ones are wanted (``enough``) [-].
ENOUGH_CHUNK = 64

#: Subdivided edges a Validity keeps (its motion checks' edges are the densified path's again) [-].
EDGE_CACHE = 256


@dataclass
class Edge:
    """States along an edge and their kinematics; ``ok`` False when IK or limits fail somewhere
    (``points``, the backbones, only as computed: None on an edge from :meth:`Validity.edge`'s cache)."""

    X: np.ndarray
    sol: BatchSolution | None
    points: np.ndarray | None
    ok: bool


class Validity:
    """Validity of states and motions of one query.

    space : TrunkSpace
    checker : the trunk checker (``is_valid_many(S, K, P)`` on (B, n) arrays, ``clearance(s, κ, φ)``)
    resolution : float — motion-check resolution as max tube displacement [m]
    monotone : bool — reject motions whose progress (state[0]) decreases (``follow``)
    deadline : perf_counter time after which every check answers "invalid" at once and sets
        :attr:`expired` (None: no deadline); the plan's stages then end it TIMED_OUT. Answering
        invalid is the safe side: nothing past the deadline is ever taken for valid.
    stop : a flag (``is_set()``) that ends the checks as the deadline does, once set: another
        attempt of the plan succeeded first (:class:`planner.attempts.StopFlag`)
    """

    def __init__(self, space: TrunkSpace, checker, resolution: float = MOTION_RESOLUTION, monotone: bool = False,
                 deadline: float | None = None, stop=None):
        self.space = space
        self.checker = checker
        self.resolution = float(resolution)
        self.monotone = monotone
        self.deadline = deadline
        self.stop = stop
        self.expired = False
        self.state_checks = 0
        self.motion_checks = 0
        self._edges: dict[tuple[bytes, bytes, float], Edge] = {}
        self._dead = np.ascontiguousarray(space.robot.dead_lengths, dtype=np.float64)

    def past(self) -> bool:
        """True (and :attr:`expired` set) once the deadline has passed or the stop flag is set."""
        if (self.deadline is not None and time.perf_counter() > self.deadline) or (
                self.stop is not None and self.stop.is_set()):
            self.expired = True
        return self.expired

    # -- states ----------------------------------------------------------------------------------
    def kinematic(self, X: np.ndarray) -> BatchSolution:
        return self.space.solve(np.atleast_2d(X))

    def states(self, X: np.ndarray, sol: BatchSolution | None = None, enough: int | None = None) -> np.ndarray:
        """Validity of states X (B, dim): IK, limits and collision, shape (B,).

        enough : stop once this many valid states are found, in order: the states after the
            ``enough``-th valid one are left unchecked and answer False (goal sampling keeps the
            first valid ones only).
        """
        X = np.atleast_2d(X)
        sol = self.kinematic(X) if sol is None else sol
        out = np.asarray(sol.valid, dtype=bool).copy()
        if self.past():
            out[:] = False
        elif out.any():
            idx = np.nonzero(out)[0]
            step = len(idx) if self.deadline is None else DEADLINE_CHUNK
            if enough is not None:
                step = min(step, max(ENOUGH_CHUNK, enough))
            found = 0
            for a in range(0, len(idx), step):
                if a and (self.past() or (enough is not None and found >= enough)):  # the rest is unchecked: invalid
                    out[idx[a:]] = False
                    break
                i = idx[a : a + step]
                ok = self.checker.is_valid_many(sol.s[i], sol.kappa[i], sol.phi[i])
                out[i] = ok
                found += int(ok.sum())
            if enough is not None and found > enough:  # only the first ``enough`` count as found
                out[np.nonzero(out)[0][enough:]] = False
        self.state_checks += len(X)
        return out

    def state(self, x: np.ndarray) -> bool:
        return bool(self.states(x[None])[0])

    def clearance(self, sol: BatchSolution, i: int) -> float:
        return float(self.checker.clearance(sol.s[i], sol.kappa[i], sol.phi[i]))

    # -- motions ---------------------------------------------------------------------------------
    def edge(self, xa: np.ndarray, xb: np.ndarray, resolution: float) -> Edge:
        """Subdivide the edge xa → xb until no backbone point moves more than ``resolution``.

        Pure kinematics (no obstacle is involved), so an edge is computed once: OMPL checks some
        motions more than once, and densification subdivides the motions the search checked. An
        edge cut short by the deadline is not kept. Callers must not modify the returned arrays.
        """
        key = (np.asarray(xa, dtype=np.float64).tobytes(), np.asarray(xb, dtype=np.float64).tobytes(),
               float(resolution))
        e = self._edges.get(key)
        if e is None:
            e = self._edge(xa, xb, resolution)
            if not self.expired:
                if len(self._edges) >= EDGE_CACHE:
                    self._edges.clear()
                e = Edge(e.X, e.sol, None, e.ok)  # kept without its backbone points (memory)
                self._edges[key] = e
        return e

    def _edge(self, xa: np.ndarray, xb: np.ndarray, resolution: float) -> Edge:
        space = self.space
        # a first guess of the subdivision from the state distance saves a refinement round
        guess = min(_MAX_GUESS, max(1, math.ceil(space.distance(xa, xb) / _STATE_STEP * (0.01 / resolution))))
        t = np.linspace(0.0, 1.0, guess + 1)
        for _ in range(_MAX_REFINE + 1):
            if self.past():
                return Edge(space.interpolate(xa, xb, t[[0, -1]]), None, None, False)
            X = space.interpolate(xa, xb, t)
            sol = space.solve(X)
            if not np.all(sol.valid):
                return Edge(X, sol, None, False)
            P = self._backbones(sol)
            disp = _kernels.largest_moves(P)
            bad = disp > resolution
            if not bad.any():
                return Edge(X, sol, P, True)
            # enough new fractions in each coarse gap at once, so few rounds are needed
            extra = []
            for i in np.nonzero(bad)[0]:
                k = math.ceil(disp[i] / resolution)
                extra.append(np.linspace(t[i], t[i + 1], k + 1)[1:-1])
            t = np.sort(np.concatenate([t, *extra]))
        return Edge(X, sol, P, False)

    def _backbones(self, sol: BatchSolution) -> np.ndarray:
        """:func:`planner.spaces.backbones` of valid solutions, by the compiled loop
        (:func:`planner._kernels.backbone_points`; the same numbers to round-off, tests compare them)."""
        n = self.space.n
        P = np.empty((len(sol.s), n * BACKBONE_SAMPLES, 3))
        f8 = np.float64
        _kernels.backbone_points(np.ascontiguousarray(sol.s, f8), np.ascontiguousarray(sol.kappa, f8),
                                 np.ascontiguousarray(sol.phi, f8), self._dead, BACKBONE_SAMPLES, P)
        return P

    def motion(self, xa: np.ndarray, xb: np.ndarray) -> bool:
        """True when the motion xa → xb is valid (xa is assumed valid, as in OMPL)."""
        self.motion_checks += 1
        if self.past() or (self.monotone and xb[0] < xa[0] - _PROGRESS_SLACK):
            return False
        e = self.edge(xa, xb, self.resolution)
        if not e.ok:
            return False
        S, K, P = e.sol.s[1:], e.sol.kappa[1:], e.sol.phi[1:]
        self.state_checks += len(S)
        all_valid = getattr(self.checker, "all_valid", None)  # stops at the first invalid state
        if all_valid is not None:
            return bool(all_valid(S, K, P))
        return bool(np.all(self.checker.is_valid_many(S, K, P)))

    def densify(self, path: np.ndarray, resolution: float = WAYPOINT_RESOLUTION) -> tuple[np.ndarray, bool]:
        """Dense states along a path (m, dim) so no backbone point moves more than ``resolution``.

        Returns the states and whether every segment could be subdivided within the limits
        (False too when the deadline passed: :attr:`expired`). The states are not
        collision-checked here: the caller checks them all again.
        """
        out = [path[:1]]
        ok = True
        for a, b in zip(path[:-1], path[1:], strict=True):
            if self.past():
                return np.concatenate(out), False
            e = self.edge(a, b, resolution)
            ok &= e.ok
            out.append(e.X[1:])
        return np.concatenate(out), ok
