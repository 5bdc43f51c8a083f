"""The solution space of §IV sampled for one tip goal: where collision-free postures and self-motions are.

For a 3-section trunk with fixed link lengths the postures that put the tip at p3 form the
3-D space (r1, θ1, θ2), r1 bounded by eq. (4). :func:`sample_solution_space` samples it on a
grid — a few r1 slices (r1 normalized to its bounds), each a θ1 × θ2 grid — solves the
closed-form IK of every sample in one batch and classifies it with the planner's validity
function (:meth:`planner.collision.TrunkChecker.is_valid_many`): no IK, outside limits, in
collision, or valid; valid samples also get their obstacle clearance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from trunkplan.kinematics import Robot, r1_bounds, radii_from_normalized_many, solve_many

from ..progress import progress

#: Sample classes, in the order the pictures use.
NO_IK, LIMITS, COLLISION, VALID = 0, 1, 2, 3
CLASS_NAMES = ("no IK", "outside limits", "in collision", "valid")

#: Samples handed to the checker at once (bounds memory; lets the progress bar move).
_CHUNK = 2048


@dataclass(frozen=True)
class SolutionSpace:
    """A sampled solution space.

    tip : ndarray, shape (3,) [m];  links : ndarray, shape (3,) [m]
    r1_bounds : (lo, hi) of eq. (4) [m]
    u : ndarray, shape (k,) — r1 slices normalized to ``r1_bounds`` (0 = lo, 1 = hi)
    r1 : ndarray, shape (k,) [m]
    theta1, theta2 : ndarray, shapes (a,), (b,) [rad]
    status : ndarray of int, shape (k, a, b) — NO_IK, LIMITS, COLLISION or VALID
    clearance : ndarray, shape (k, a, b) [m] — obstacle clearance of valid samples, NaN elsewhere
        (inf without obstacles; NaN everywhere when not computed)
    sections : ndarray, shape (k, a, b, 3, 3) — (s, kappa, phi) of each sample, NaN without IK
    """

    tip: np.ndarray
    links: np.ndarray
    r1_bounds: tuple[float, float]
    u: np.ndarray
    r1: np.ndarray
    theta1: np.ndarray
    theta2: np.ndarray
    status: np.ndarray
    clearance: np.ndarray
    sections: np.ndarray

    def fraction(self, cls: int) -> float:
        """Share of samples in class ``cls``."""
        return float(np.mean(self.status == cls))


def slice_positions(k: int, current: float | None = None) -> np.ndarray:
    """``k`` normalized r1 slices at the middles of k equal bins; the bin holding ``current`` gets it exactly."""
    if k < 1:
        raise ValueError(f"r1 slices: expected >= 1, got {k}")
    u = (np.arange(k) + 0.5) / k
    if current is not None:
        u[min(int(np.clip(current, 0.0, 1.0) * k), k - 1)] = float(np.clip(current, 0.0, 1.0))
    return u


def sample_solution_space(
    robot: Robot,
    checker,
    tip,
    links,
    u=None,
    angles: int = 48,
    clearance: bool = True,
    show_progress: bool = True,
) -> SolutionSpace:
    """Sample (r1, θ1, θ2) for a tip goal and classify every sample.

    Parameters
    ----------
    robot : kinematics.Robot with three sections
    checker : planner.collision.TrunkChecker of the scene (``is_valid_many``, ``clearance``)
    tip : array-like, shape (3,) — tip goal p3 [m]
    links : array-like, shape (3,) — chord lengths l1, l2, l3 [m]
    u : array-like, shape (k,), optional — normalized r1 slices (default: 4 slices)
    angles : int — samples of θ1 and of θ2 over [−π, π)
    clearance : bool — compute the clearance of valid samples (an fcl distance query each)
    show_progress : bool — rich progress bar on stderr
    """
    if robot.n != 3:
        raise ValueError(
            f"solution space: the (r1, θ1, θ2) space is that of a 3-section trunk; {robot.name!r} has {robot.n}"
        )
    if angles < 2:
        raise ValueError(f"angles: expected >= 2, got {angles}")
    tip = np.asarray(tip, dtype=float).reshape(3)
    links = np.asarray(links, dtype=float).reshape(3)
    lo, hi = r1_bounds(tip, links)
    u = slice_positions(4) if u is None else np.clip(np.asarray(u, dtype=float).reshape(-1), 0.0, 1.0)
    r1 = radii_from_normalized_many(np.broadcast_to(tip, u.shape + (3,)), links, u[:, None])[0][:, 0]
    th = -np.pi + 2.0 * np.pi * np.arange(angles) / angles
    R, T1, T2 = np.meshgrid(r1, th, th, indexing="ij")
    shape = R.shape
    sol = solve_many(np.broadcast_to(tip, shape + (3,)), links, R, T1, T2, robot.dead_lengths, robot.limits)
    S, K, P = (a.reshape(-1, 3) for a in (sol.s, sol.kappa, sol.phi))
    exists = sol.exists.reshape(-1)
    within = sol.valid.reshape(-1)
    status = np.where(exists, LIMITS, NO_IK)
    clear = np.full(len(S), np.nan)
    idx = np.nonzero(within)[0]
    total = len(idx) * (2 if clearance else 1)
    with progress("solution space", total=total, enabled=show_progress) as bar:
        free = np.zeros(len(S), dtype=bool)
        for start in range(0, len(idx), _CHUNK):
            rows = idx[start:start + _CHUNK]
            free[rows] = checker.is_valid_many(S[rows], K[rows], P[rows])
            bar.advance(len(rows))
        status[within] = np.where(free[within], VALID, COLLISION)
        if clearance:
            bar.describe("clearance")
            for i in idx:
                if free[i]:
                    clear[i] = checker.clearance(S[i], K[i], P[i])
                bar.advance(1)
    secs = np.stack([sol.s, sol.kappa, sol.phi], axis=-1)
    return SolutionSpace(tip, links, (float(lo), float(hi)), u, r1, th, th.copy(), status.reshape(shape),
                         clear.reshape(shape), secs)


# ---------------------------------------------------------------- big maps, in chunks
_CHUNK_SCENE: dict = {}


def map_chunk(scene_path: str, tip, links, u: float, angles: int, clearance: bool = True) -> dict:
    """One chunk of a big map: the θ1 × θ2 slice at normalized r1 ``u`` for one set of link lengths.

    Module level and by file name, so it runs as a Ray task as well as in-process; a process keeps
    the scene and its checker of the last file it loaded.
    """
    from pathlib import Path

    from trunkplan.planner.collision import TrunkChecker
    from trunkplan.planner.scene import load_scene

    key = (scene_path, Path(scene_path).stat().st_mtime_ns)
    if _CHUNK_SCENE.get("key") != key:
        scene = load_scene(Path(scene_path))
        _CHUNK_SCENE.update(key=key, robot=scene.robot, checker=TrunkChecker(scene.robot, scene.obstacles))
    sp = sample_solution_space(_CHUNK_SCENE["robot"], _CHUNK_SCENE["checker"], tip, links, u=[u], angles=angles,
                               clearance=clearance, show_progress=False)
    return {"r1": float(sp.r1[0]), "r1_bounds": sp.r1_bounds, "status": sp.status[0], "clearance": sp.clearance[0],
            "sections": sp.sections[0]}


@dataclass(frozen=True)
class SolutionMap:
    """Fig. 7-style map over link lengths × (r1, θ1, θ2) for one tip goal.

    links : (m, 3) [m] — the link-length sets;  u : (k,) normalized r1 slices
    r1, r1_lo, r1_hi : (m, k), (m,), (m,) [m];  theta1, theta2 : (a,), (b,) [rad]
    status : (m, k, a, b) int — NO_IK, LIMITS, COLLISION, VALID;  clearance : (m, k, a, b) [m], NaN unless valid
    """

    tip: np.ndarray
    links: np.ndarray
    u: np.ndarray
    r1: np.ndarray
    r1_lo: np.ndarray
    r1_hi: np.ndarray
    theta1: np.ndarray
    theta2: np.ndarray
    status: np.ndarray
    clearance: np.ndarray
    sections: np.ndarray

    def space(self, i: int = 0) -> SolutionSpace:
        """The map's ``i``-th link set as a :class:`SolutionSpace` (what the picture draws)."""
        return SolutionSpace(self.tip, self.links[i], (float(self.r1_lo[i]), float(self.r1_hi[i])), self.u,
                             self.r1[i], self.theta1, self.theta2, self.status[i], self.clearance[i],
                             self.sections[i])

    def save_npz(self, path) -> None:
        """Machine-readable: the grid axes, the feasibility class and clearance arrays (``np.load``)."""
        np.savez_compressed(path, tip=self.tip, links=self.links, u=self.u, r1=self.r1, r1_lo=self.r1_lo,
                            r1_hi=self.r1_hi, theta1=self.theta1, theta2=self.theta2,
                            status=self.status.astype(np.int8), clearance=self.clearance,
                            class_names=np.array(CLASS_NAMES))


def sample_solution_map(scene_path, tip, link_sets, u, angles: int = 48, clearance: bool = True,
                        mapper=None, show_progress: bool = True) -> SolutionMap:
    """Sample every (link set, r1 slice) chunk with :func:`map_chunk`.

    ``mapper(fn, items, progress)`` computes ``[fn(*item) for item in items]`` — by default in this
    process; ``trunkplan.cluster.sweep.fan_out`` runs the chunks as Ray tasks (same results).
    """
    tip = np.asarray(tip, dtype=float).reshape(3)
    links = np.atleast_2d(np.asarray(link_sets, dtype=float))
    u = np.clip(np.asarray(u, dtype=float).reshape(-1), 0.0, 1.0)
    items = [(str(scene_path), tip.tolist(), lk.tolist(), float(uu), int(angles), bool(clearance))
             for lk in links for uu in u]
    with progress("solution map", total=len(items), enabled=show_progress) as bar:
        def step(done: int, total: int) -> None:
            bar.advance(1)

        if mapper is None:
            chunks = []
            for item in items:
                chunks.append(map_chunk(*item))
                step(len(chunks), len(items))
        else:
            chunks = mapper(map_chunk, items, step)
    m, k = len(links), len(u)
    th = -np.pi + 2.0 * np.pi * np.arange(angles) / angles

    def stack(name):
        return np.stack([c[name] for c in chunks]).reshape((m, k) + np.shape(chunks[0][name]))

    bounds = np.array([chunks[i * k]["r1_bounds"] for i in range(m)])
    return SolutionMap(tip, links, u, stack("r1"), bounds[:, 0], bounds[:, 1], th, th.copy(), stack("status"),
                       stack("clearance"), stack("sections"))
