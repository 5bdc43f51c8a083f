"""Search spaces of the planner: the redundancy of a trunk, optionally with the tip or path progress.

A state is a flat vector ``x = [head, links, u, theta]``:

* ``head`` — nothing (``posture``, ``self_motion``: the tip is fixed), the tip position
  (``goal``, 3 numbers [m]) or the progress along a polyline (``follow``, 1 number in [0, 1]);
* ``links`` — the n chord lengths between section boundaries [m], only with ``links: free``
  (``fixed`` keeps them constant);
* ``u`` — the n − 2 chain radii r_k normalized to their bounds (eq. 4 and its n-section
  form), so a state stays meaningful as the tip or the links change: ``r = lo + u (hi − lo)``;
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
    KinematicsError,
    Robot,
    chain_redundancy_from_endpoints,
    forward,
    frames_from_sections,
    solve_chain,
    solve_chain_many,
    tips_from_sections,
)

#: Backbone samples per section used to measure how far the tube moves [-]; the arc between
#: samples (under 6 cm) is shorter than a tube diameter for every shipped robot: the largest
#: sampled displacement bounds the tube's to within a few per cent.
BACKBONE_SAMPLES = 8

#: Up to this many states, IK loops over the scalar solver (numpy's per-call overhead dominates).
_SCALAR_BATCH = 24

#: Grid resolution used to find the chord range a section reaches within its limits [-].
_CHORD_GRID = 61


_CHORDS: dict[tuple, np.ndarray] = {}


def chord_bounds(robot: Robot) -> np.ndarray:
    """Range of each section's boundary-to-boundary chord within its limits, shape (n, 2) [m].

    The chord of a section with dead piece d is ``|tip(s, κ) + d t(s, κ)|``; it depends on s
    and κ, is largest straight at s_max and smallest at some (s, κ_max). The range is taken
    over a grid of (s, κ); it is a necessary condition only: every state is validated by IK
    and the limits, never assumed valid from these bounds.
    """
    key = robot.sections  # frozen, hashable: the chord range depends on nothing else
    if key in _CHORDS:
        return _CHORDS[key].copy()
    out = np.empty((robot.n, 2))
    for i, sec in enumerate(robot.sections):
        s = np.linspace(sec.s_min, sec.s_max, _CHORD_GRID)[:, None]
        k = np.linspace(0.0, sec.kappa_max, _CHORD_GRID)[None, :]
        s, k = np.broadcast_arrays(s, k)
        F = frames_from_sections(s[..., None], k[..., None], np.zeros_like(s)[..., None], [sec.dead_length])
        chord = np.linalg.norm(F[..., 0, :3, 3], axis=-1)
        out[i] = chord.min(), chord.max()
    _CHORDS[key] = out
    return out.copy()


def _chain_min(links: np.ndarray) -> np.ndarray:
    return np.maximum(0.0, 2.0 * links.max(axis=-1) - links.sum(axis=-1))


def radii_from_normalized(tip_norm: np.ndarray, links: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Chain radii [m] from normalized radii, vectorized; also whether every interval is non-empty.

    tip_norm : shape B — |tip|;  links : shape B + (n,);  u : shape B + (n − 2,)

    The radius r_{j−1} = |p_j| for j = n − 1 … 2 lies in
    ``[max(|R − l_{j+1}|, chainmin(l_1..l_j)), min(R + l_{j+1}, l_1 + … + l_j)]`` with R the
    distance of the next boundary outwards (the tip first), as in
    :func:`kinematics.chain_radius_bounds`.
    """
    n = links.shape[-1]
    radii = np.empty(u.shape)
    ok = np.ones(tip_norm.shape, dtype=bool)
    R = tip_norm
    for j in range(n - 1, 1, -1):
        inner = links[..., :j]
        lo = np.maximum(np.abs(R - links[..., j]), _chain_min(inner))
        hi = np.minimum(R + links[..., j], inner.sum(axis=-1))
        ok &= hi >= lo - 1e-12
        r = lo + u[..., j - 2] * np.maximum(hi - lo, 0.0)
        radii[..., j - 2] = r
        R = r
    return radii, ok


def normalized_from_radii(tip_norm: float, links: np.ndarray, radii) -> np.ndarray:
    """Inverse of :func:`radii_from_normalized` for one state (collapsed intervals give 0.5)."""
    n = len(links)
    u = np.empty(max(n - 2, 0))
    R = tip_norm
    for j in range(n - 1, 1, -1):
        inner = links[:j]
        lo = max(abs(R - links[j]), max(0.0, 2.0 * inner.max() - inner.sum()))
        hi = min(R + links[j], inner.sum())
        r = radii[j - 2]
        u[j - 2] = 0.5 if hi - lo < 1e-12 else min(1.0, max(0.0, (r - lo) / (hi - lo)))
        R = r
    return u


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
        self._dead = self.robot.dead_lengths.tolist()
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
        """Batch IK of states X (B, dim): sections, boundaries and validity masks (exists, limits)."""
        X = np.atleast_2d(X)
        if len(X) <= _SCALAR_BATCH:
            return self._solve_scalar(X)
        tips, links, u, theta = self.split(X)
        radii, ok = radii_from_normalized(np.linalg.norm(tips, axis=-1), links, u)
        sol = solve_chain_many(tips, links, radii, theta, self.robot.dead_lengths, self.robot.limits)
        if not np.all(ok):
            exists = sol.exists & ok
            within = None if sol.within_limits is None else sol.within_limits & exists[:, None]
            sol = BatchSolution(sol.s, sol.kappa, sol.phi, sol.endpoints, exists, within, sol.valid & ok)
        return sol

    def _solve_scalar(self, X: np.ndarray) -> BatchSolution:
        """:meth:`solve` by a loop over the scalar solver: far cheaper than numpy for a few states."""
        B, n = len(X), self.n
        s, kappa, phi = np.full((B, n), np.nan), np.full((B, n), np.nan), np.full((B, n), np.nan)
        ends = np.full((B, n, 3), np.nan)
        exists = np.zeros(B, dtype=bool)
        within = np.zeros((B, n), dtype=bool)
        tips, links, u, theta = self.split(X)
        radii, ok = radii_from_normalized(np.linalg.norm(tips, axis=-1), links, u)
        dead, lims = self._dead, self.robot.limits
        for b in range(B):
            if not ok[b]:
                continue
            try:
                sol = solve_chain(
                    tips[b].tolist(), links[b].tolist(), radii[b].tolist(), theta[b].tolist(), dead, lims, check=False
                )
            except KinematicsError:
                continue
            exists[b] = True
            within[b] = sol.within_limits
            ends[b] = sol.endpoints
            for i, sec in enumerate(sol.sections):
                s[b, i], kappa[b, i], phi[b, i] = sec.s, sec.kappa, sec.phi
        return BatchSolution(s, kappa, phi, ends, exists, within, exists & within.all(axis=1))

    def state_from_sections(self, sections, head: np.ndarray | None = None) -> np.ndarray:
        """State vector of a posture (its boundaries define links, radii and dihedrals).

        head : the head values to use (the tip for ``"tip"``, the progress for ``"progress"``)
        """
        fw = forward(sections, self.robot.dead_lengths)
        ends = fw.boundaries.copy()
        # round-off off the z axis would turn the dihedral reference frame arbitrarily (eqs. 7-10)
        tip = ends[-1]
        if math.hypot(tip[0], tip[1]) <= 1e-12 * max(1.0, abs(tip[2])):
            ends[-1, :2] = 0.0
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
        parts.append(normalized_from_radii(float(np.linalg.norm(tip)), use_links, radii))
        parts.append(np.array([math.remainder(t, 2 * math.pi) for t in dihedrals]))
        return np.concatenate(parts)

    def states_from_endpoints(self, ends: np.ndarray, head: np.ndarray | None = None) -> np.ndarray:
        """Vectorized :meth:`state_from_redundancy` from boundaries (B, n, 3) (batch goal sampling).

        The dihedral of p_{n−j} about O p_{n−j+1} is ``atan2(p·e1, p·e2)`` with e1, e2 of
        ``Rz(α) Ry(β)`` taking +z to the axis (eqs. 7–10); flat triangles get 0, as in kinematics.
        """
        B, n = ends.shape[0], self.n
        links = np.linalg.norm(np.diff(np.concatenate([np.zeros((B, 1, 3)), ends], axis=1), axis=1), axis=-1)
        tip_norm = np.linalg.norm(ends[:, -1], axis=-1)
        use_links = links if self.fixed_links is None else np.broadcast_to(self.fixed_links, (B, n))
        u = np.empty((B, max(n - 2, 0)))
        R = tip_norm
        for j in range(n - 1, 1, -1):
            inner = use_links[:, :j]
            lo = np.maximum(np.abs(R - use_links[:, j]), _chain_min(inner))
            hi = np.minimum(R + use_links[:, j], inner.sum(axis=-1))
            r = np.linalg.norm(ends[:, j - 1], axis=-1)
            w = hi - lo
            u[:, j - 2] = np.where(w > 1e-12, np.clip((r - lo) / np.where(w > 1e-12, w, 1.0), 0.0, 1.0), 0.5)
            R = r
        th = np.empty((B, max(n - 1, 0)))
        for j in range(1, n):
            th[:, j - 1] = _dihedrals(ends[:, n - 1 - j], ends[:, n - j])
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

def _dihedrals(p: np.ndarray, P: np.ndarray) -> np.ndarray:
    R = np.linalg.norm(P, axis=-1)
    k = P / np.maximum(R, 1e-300)[:, None]
    sb = np.hypot(k[:, 0], k[:, 1])
    on_axis = sb <= 0.0
    ca = np.where(on_axis, 1.0, k[:, 0] / np.where(on_axis, 1.0, sb))
    sa = np.where(on_axis, 0.0, k[:, 1] / np.where(on_axis, 1.0, sb))
    cb = k[:, 2]
    a = p[:, 0] * ca * cb + p[:, 1] * sa * cb - p[:, 2] * sb
    b = -p[:, 0] * sa + p[:, 1] * ca
    r = np.linalg.norm(p, axis=-1)
    flat = (np.hypot(a, b) <= 1e-12 * np.maximum(r, 1e-12)) | (R <= 1e-12)
    return np.where(flat, 0.0, np.arctan2(a, b))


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
