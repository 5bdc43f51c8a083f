"""Search spaces of the planner: the redundancy of a trunk, optionally with the tip or path progress.

A state is a flat vector ``x = [head, links, u, theta]``:

* ``head`` — nothing (``posture``, ``self_motion``: the tip is fixed), the tip position
  (``goal``, 3 numbers [m]) or the progress along a polyline (``follow``, 1 number in [0, 1]);
* ``links`` — the n chord lengths between section boundaries [m], only with ``links: free``
  (``fixed`` keeps them constant);
* ``u`` — the n − 2 chain radii r_k normalized to their bounds (eq. 4 and its n-section
  form), so a state stays meaningful as the tip or the links change: ``r = lo + u (hi − lo)``
  (:func:`kinematics.radii_from_normalized`; a collapsed interval reads back as 0.5);
* ``theta`` — the n − 1 dihedral angles [rad], SO(2) in the OMPL space.

Everything here is vectorized over leading axes; OMPL sees the same layout through
:meth:`TrunkSpace.ompl_space` (a compound of one real-vector part and n − 1 SO(2) parts).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from trunkplan.kinematics import (
    BatchSolution,
    Robot,
    chain_redundancies_from_endpoints,
    chain_redundancy_from_endpoints,
    chord_bounds,
    forward,
    frames_from_sections,
    limit_arrays,
    normalized_from_radii,
    normalized_from_radii_many,
    tips_from_sections,
)

from . import kernels as _kernels

#: Backbone samples per section used to measure how far the tube moves [-]; the arc between
#: samples (under 6 cm) is shorter than a tube diameter for every shipped robot: the largest
#: sampled displacement bounds the tube's to within a few per cent.
BACKBONE_SAMPLES = 8

def snap_to_axis(tip: np.ndarray) -> np.ndarray:
    """The tip, put exactly on the z axis when it is off it by round-off only.

    Round-off off the z axis would turn the dihedral reference frame arbitrarily (eqs. 7-10).
    """
    if math.hypot(tip[0], tip[1]) <= 1e-12 * max(1.0, abs(tip[2])):
        return np.array([0.0, 0.0, tip[2]])
    return tip


@dataclass(frozen=True)
class Polyline:
    """A tip path parameterized by arc-length fraction u in [0, 1]."""

    points: np.ndarray  # (m, 3)
    cum: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        object.__setattr__(self, "cum", np.concatenate([[0.0], np.cumsum(seg)]))

    @property
    def length(self) -> float:
        return float(self.cum[-1])

    def at(self, u: np.ndarray) -> np.ndarray:
        """Points at fractions u (shape B) -> shape B + (3,)."""
        d = np.clip(np.asarray(u, dtype=float), 0.0, 1.0) * self.length
        return np.stack([np.interp(d, self.cum, self.points[:, i]) for i in range(3)], axis=-1)

    def distance(self, p: np.ndarray) -> np.ndarray:
        """Distance of points p (B, 3) from the polyline, shape B."""
        a, b = self.points[:-1], self.points[1:]
        ab = b - a
        L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
        t = np.clip(np.einsum("bij,ij->bi", p[:, None, :] - a[None], ab) / L2, 0.0, 1.0)
        q = a[None] + t[..., None] * ab[None]
        return np.linalg.norm(p[:, None, :] - q, axis=-1).min(axis=1)


@dataclass
class TrunkSpace:
    """The planning space of one query: the state layout and its mapping to section parameters.

    robot : Robot
    head : ``"none"`` (fixed tip), ``"tip"`` (3 numbers) or ``"progress"`` (1 number)
    tip : shape (3,) — the fixed tip of ``head == "none"`` [m]
    path : Polyline — the tip path of ``head == "progress"``
    fixed_links : shape (n,) or None — the links when they are not part of the state [m]
    tip_bounds : shape (3, 2) — box of the tip for ``head == "tip"`` [m]
    """

    robot: Robot
    head: str = "none"
    tip: np.ndarray | None = None
    path: Polyline | None = None
    fixed_links: np.ndarray | None = None
    tip_bounds: np.ndarray | None = None
    link_bounds: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.link_bounds = chord_bounds(self.robot)
        self._dead_arr = np.ascontiguousarray(self.robot.dead_lengths, dtype=np.float64)
        self._limit_arrays = tuple(np.ascontiguousarray(v, dtype=np.float64) for v in limit_arrays(self.robot))
        if self.fixed_links is not None:
            self.fixed_links = np.asarray(self.fixed_links, dtype=float)

    # -- layout ----------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.robot.n

    @property
    def n_head(self) -> int:
        return {"none": 0, "tip": 3, "progress": 1}[self.head]

    @property
    def n_links(self) -> int:
        return 0 if self.fixed_links is not None else self.n

    @property
    def n_real(self) -> int:
        """Dimensions of the real-vector part: head, links, normalized radii."""
        return self.n_head + self.n_links + max(self.n - 2, 0)

    @property
    def n_angles(self) -> int:
        return max(self.n - 1, 0)

    @property
    def dim(self) -> int:
        return self.n_real + self.n_angles

    def real_bounds(self) -> np.ndarray:
        """Bounds of the real-vector part, shape (n_real, 2)."""
        rows = []
        if self.head == "tip":
            rows.extend(self.tip_bounds.tolist())
        elif self.head == "progress":
            rows.append([0.0, 1.0])
        if self.fixed_links is None:
            rows.extend(self.link_bounds.tolist())
        rows.extend([[0.0, 1.0]] * max(self.n - 2, 0))
        return np.array(rows, dtype=float).reshape(-1, 2)

    def split(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Tips (B, 3), links (B, n), normalized radii (B, n − 2), dihedrals (B, n − 1) of states X."""
        X = np.atleast_2d(X)
        B = X.shape[0]
        i = self.n_head
        if self.head == "tip":
            tips = X[:, :3]
        elif self.head == "progress":
            tips = self.path.at(X[:, 0])
        else:
            tips = np.broadcast_to(self.tip, (B, 3))
        if self.fixed_links is None:
            links = X[:, i : i + self.n]
            i += self.n
        else:
            links = np.broadcast_to(self.fixed_links, (B, self.n))
        u = X[:, i : i + max(self.n - 2, 0)]
        theta = X[:, self.n_real :]
        return tips, links, u, theta

    # -- kinematics ------------------------------------------------------------------------------
    def solve(self, X: np.ndarray) -> BatchSolution:
        """Batch IK of states X (B, dim): sections, boundaries and validity masks (exists, limits).

        The compiled loop :func:`planner._kernels.solve_states`: the same numbers as
        :func:`kinematics.radii_from_normalized_many` and :func:`kinematics.solve_chain_many` with
        the robot's limits (to round-off; tests compare them), without numpy's per-call overhead
        (a motion check solves a few dozen states at a time). NaN where ``exists`` is False.
        """
        X = np.atleast_2d(X)
        B, n = len(X), self.n
        tips, links, u, theta = self.split(X)
        f8 = np.float64
        s, kappa, phi = np.empty((B, n)), np.empty((B, n)), np.empty((B, n))
        ends = np.empty((B, n, 3))
        exists = np.empty(B, dtype=bool)
        within = np.empty((B, n), dtype=bool)
        _kernels.solve_states(np.ascontiguousarray(tips, f8), np.ascontiguousarray(links, f8),
                              np.ascontiguousarray(u, f8).reshape(B, max(n - 2, 0)),
                              np.ascontiguousarray(theta, f8).reshape(B, max(n - 1, 0)), self._dead_arr,
                              *self._limit_arrays, s, kappa, phi, ends, exists, within)
        return BatchSolution(s, kappa, phi, ends, exists, within, within.all(axis=1))

    def state_from_sections(self, sections, head: np.ndarray | None = None) -> np.ndarray:
        """State vector of a posture (its boundaries define links, radii and dihedrals).

        head : the head values to use (the tip for ``"tip"``, the progress for ``"progress"``)
        """
        fw = forward(sections, self.robot.dead_lengths)
        ends = fw.boundaries.copy()
        ends[-1] = snap_to_axis(ends[-1])
        links, radii, dihedrals = chain_redundancy_from_endpoints(ends)
        return self.state_from_redundancy(ends[-1], links, radii, dihedrals, head)

    def state_from_redundancy(self, tip, links, radii, dihedrals, head=None) -> np.ndarray:
        """State vector from boundaries' redundancy (links [m], radii [m], dihedrals [rad])."""
        links = np.asarray(links, dtype=float)
        parts = []
        if self.head == "tip":
            parts.append(np.asarray(tip if head is None else head, dtype=float))
        elif self.head == "progress":
            parts.append(np.atleast_1d(np.asarray(0.0 if head is None else head, dtype=float)))
        if self.fixed_links is None:
            parts.append(links)
        use_links = links if self.fixed_links is None else self.fixed_links
        parts.append(np.array(normalized_from_radii(tip, use_links, radii)[0]))
        parts.append(np.array([math.remainder(t, 2 * math.pi) for t in dihedrals]))
        return np.concatenate(parts)

    def states_from_endpoints(self, ends: np.ndarray, head: np.ndarray | None = None) -> np.ndarray:
        """Vectorized :meth:`state_from_redundancy` from boundaries (B, n, 3) (batch goal sampling);
        flat triangles get the dihedral 0, as in kinematics."""
        B, n = ends.shape[0], self.n
        links, radii, th = chain_redundancies_from_endpoints(ends)
        use_links = links if self.fixed_links is None else np.broadcast_to(self.fixed_links, (B, n))
        u, _ = normalized_from_radii_many(ends[:, -1], use_links, radii)
        parts = [] if head is None else [np.broadcast_to(head, (B, len(head)))]
        if self.fixed_links is None:
            parts.append(links)
        return np.concatenate(parts + [u, th], axis=1)

    def interpolate(self, xa: np.ndarray, xb: np.ndarray, t: np.ndarray) -> np.ndarray:
        """States at fractions t (shape (m,)) between xa and xb, the angles along the short way."""
        return interpolate_states(xa, xb, t, self.n_real)

    def distance(self, xa: np.ndarray, xb: np.ndarray) -> float:
        """The state-space metric OMPL uses (sum of the real-vector and SO(2) distances)."""
        return state_distance(xa, xb, self.n_real)



def _wrap(a: np.ndarray) -> np.ndarray:
    return np.remainder(a + math.pi, 2 * math.pi) - math.pi


def interpolate_states(xa: np.ndarray, xb: np.ndarray, t, n_real: int) -> np.ndarray:
    """States of a ``[reals (n_real), angles]`` space at fractions t (shape (m,)) between xa and
    xb: the reals linearly, the angles along the short way round (as OMPL's SO(2) does)."""
    t = np.asarray(t, dtype=float)[:, None]
    d = xb - xa
    d[n_real:] = _wrap(d[n_real:])
    X = xa + t * d
    X[:, n_real:] = _wrap(X[:, n_real:])
    return X


def state_distance(xa: np.ndarray, xb: np.ndarray, n_real: int) -> float:
    """OMPL's metric of such a space: Euclidean on the reals plus the SO(2) distances."""
    dr = float(np.linalg.norm(xb[:n_real] - xa[:n_real]))
    return dr + float(np.abs(_wrap(xb[n_real:] - xa[n_real:])).sum())

def backbones(robot: Robot, s: np.ndarray, kappa: np.ndarray, phi: np.ndarray, m: int = BACKBONE_SAMPLES):
    """Backbone points of postures, shape B + (n·m, 3): m points along each section (its end included).

    Each section's base frame comes from one chain of n frames; the points along its arc are
    its local arc tips at fractions 1/m … 1 (plus the dead piece at the end) in that frame.
    """
    s, kappa, phi = (np.asarray(a, dtype=float) for a in (s, kappa, phi))
    F = frames_from_sections(s, kappa, phi, robot.dead_lengths)  # B + (n, 4, 4): section ends
    n = s.shape[-1]
    base = np.empty_like(F)
    base[..., 0, :, :] = np.eye(4)
    base[..., 1:, :, :] = F[..., :-1, :, :]
    frac = np.arange(1, m + 1) / m
    local = tips_from_sections(s[..., None] * frac, kappa[..., None], phi[..., None])  # B + (n, m, 3)
    pts = np.einsum("...ij,...kj->...ki", base[..., :3, :3], local) + base[..., None, :3, 3]
    pts[..., -1, :] = F[..., :3, 3]  # a section's last sample is its end, after the dead piece
    return pts.reshape(s.shape[:-1] + (n * m, 3))
