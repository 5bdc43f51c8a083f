"""Trunk-tube collision, self-collision and clearance with python-fcl (after trimesh's CollisionManager).

:class:`TrunkChecker` owns every fcl object of one scene: the obstacles (built once, in a
DynamicAABBTree manager) and the trunk's capsules (their own manager, updated per posture).
Two ways in:

* :meth:`TrunkChecker.check` / :meth:`TrunkChecker.clearance` — the full answer: obstacle
  contacts through the broadphase managers (with fcl's signed penetration for primitives),
  self-contact, clearance by a best-first search over cheap distance bounds, and which
  obstacle and section;
* :meth:`TrunkChecker.is_valid` / :meth:`TrunkChecker.is_valid_many` — the planners' fast path:
  a numpy AABB pre-filter over all capsule/obstacle pairs of a batch of postures, then fcl
  narrowphase only for the pairs whose boxes overlap (typically a few a posture).

Both use the same capsule model (:mod:`planner.tube`) and agree exactly (tests check it).
fcl results accumulate, so every query gets fresh request/result objects.

Point clouds arrive as octree chunks (shape ``octree``, :mod:`planner.pointcloud`): fcl
collides and measures capsules against them directly; their contact depth stands in for a
signed distance, as for meshes.

Watertight meshes are solids: fcl only tests their surface, but the tube is connected, so a
posture that touches no surface is either wholly outside or wholly inside; which one is fixed
by whether the trunk's base lies inside the mesh, decided once per scene.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace

import fcl
import numpy as np
from trunkplan.kinematics import Robot, Section, limit_arrays, within_limits_many

from . import kernels as _kernels
from .scene import Obstacle
from .signed_distance import capsule_signed_distance
from .tube import CHORD_TOL_REL, Capsules, Tube, refinement, rotations_from_axes

#: Capsules a group of the self-collision pre-filter, and the pair count from which it is used [-]
#: (long tubes: 85 capsules have 2674 non-neighbour pairs, most of them between far-apart groups).
GROUP, GROUPED_FROM = 8, 400

#: Largest chord error of the fine tube that clearance is measured on [m]: the reported clearance is
#: at most twice this (plus the model's 10 µm pad) below the true tube's, and never above it.
CLEARANCE_TOL = 4e-4

#: Obstacle AABBs are padded by this much [m] so that round-off never drops a touching pair.
AABB_PAD = 1e-7

#: Triangles a patch of a mesh's bounding spheres [-]: the lower bounds of the clearance search and
#: of the fast path's narrowphase pairs, and the small fcl meshes distances are measured on. Of 16,
#: 32 and 64, 32 measured fastest on the shipped meshes' plans (thread-the-ring ~0.75x of 16).
PATCH = 32


def _bisection_order(B: int) -> np.ndarray:
    """Indices 0 … B − 1 coarse to fine: the last one, the middle, the quarters, … (each index once)."""
    out, seen, step = [B - 1], {B - 1}, 1
    while len(out) < B and step <= 2 * B:
        step *= 2
        for k in range(1, step, 2):
            i = (k * B) // step
            if i not in seen:
                seen.add(i)
                out.append(i)
    out += [i for i in range(B) if i not in seen]
    return np.array(out, dtype=np.int64)


def _best_first(order: list[int], bounds: list[float], best: float, by_parent, measure,
                skip: int = -1, stop=None) -> tuple[float, int]:
    """(smallest distance, its candidate or -1) of a best-first search over lower bounds.

    ``order``: candidate indices in increasing order of their lower bounds ``bounds`` (aligned
    with ``order``); ``best``: a distance already found (inf if none). A candidate is taken while
    its bound is below ``best``; ``by_parent(k, cutoff)`` then gives a second, measured bound
    (the coarse parent's distance minus the fine capsule's slack): a candidate it rules out waits
    in a heap under that bound, and is dropped once the bound is no smaller than ``best``. The
    rest are measured with ``measure(k, cutoff)``, exact below ``cutoff``, so the result is the
    minimum over every candidate. ``skip``: a candidate already measured (its distance is
    ``best``). NaN once ``stop`` (a flag, ``is_set()``) is set: polled before each candidate's
    distance query."""
    deferred: list[tuple[float, int]] = []
    arg = -1
    pos, n = 0, len(order)
    while True:
        if pos < n and (not deferred or bounds[pos] <= deferred[0][0]):
            k, lower = order[pos], bounds[pos]
            pos += 1
        elif deferred:
            lower, k = heapq.heappop(deferred)
        else:
            break
        if lower >= best:
            break
        if k == skip:
            continue
        if stop is not None and stop.is_set():
            return math.nan, -1
        bound = by_parent(k, best)
        if bound > lower:
            if bound < best:
                heapq.heappush(deferred, (bound, k))
            continue
        d = measure(k, best)
        if d < best:
            best, arg = d, k
    return best, arg


def _patch_faces(mesh) -> list[np.ndarray]:
    """A mesh's faces in groups of PATCH consecutive ones (measured on the shipped meshes: spatially
    compact groups by a median split pruned far worse on the ring, whose consecutive faces are slices)."""
    T = len(mesh.faces)
    return [np.arange(a, min(a + PATCH, T)) for a in range(0, T, PATCH)]


def _mesh_patches(mesh, groups: list[np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Spheres (centres (M, 3) in mesh coordinates, radii (M,)) that together contain a mesh's
    surface: one a group of faces (:func:`_patch_faces`), each about its faces' vertices' mean and
    through its farthest vertex (a triangle lies in the convex hull of its vertices)."""
    tri = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)]  # (T, 3, 3)
    centres, radii = [], []
    for idx in _patch_faces(mesh) if groups is None else groups:
        v = tri[idx].reshape(-1, 3)
        c = v.mean(axis=0)
        centres.append(c)
        radii.append(float(np.linalg.norm(v - c, axis=1).max()) + AABB_PAD)
    return np.array(centres).reshape(-1, 3), np.array(radii)


def _mesh_chunks(ob: Obstacle, groups: list[np.ndarray]) -> list[fcl.CollisionObject]:
    """The mesh's face groups (:func:`_patch_faces`) as fcl meshes of their own, posed as the obstacle."""
    v = np.asarray(ob.mesh.vertices, dtype=np.float64)
    f = np.asarray(ob.mesh.faces, dtype=np.int64)
    out = []
    for idx in groups:
        used, inv = np.unique(f[idx], return_inverse=True)
        m = fcl.BVHModel()
        m.beginModel(len(used), len(idx))
        m.addSubModel(np.ascontiguousarray(v[used]), np.ascontiguousarray(inv.reshape(-1, 3), dtype=np.int64))
        m.endModel()
        out.append(fcl.CollisionObject(m, fcl.Transform(ob.rotation, ob.position)))
    return out


@dataclass(frozen=True)
class CheckResult:
    """Validity of one posture.

    within_limits : bool — every section within its s and κ limits
    in_collision : bool — the tube touches an obstacle
    self_collision : bool — two non-neighbouring parts of the tube touch
    min_clearance : float — smallest tube-obstacle distance [m]; ≤ 0 on contact (minus the
        deepest penetration fcl reports); ``inf`` without obstacles
    nearest_obstacle : str or None — the obstacle at ``min_clearance``
    section : int or None — 1-based section of the tube part nearest that obstacle
    """

    within_limits: bool
    in_collision: bool
    self_collision: bool
    min_clearance: float
    nearest_obstacle: str | None
    section: int | None

    @property
    def valid(self) -> bool:
        return self.within_limits and not self.in_collision and not self.self_collision

    def as_dict(self) -> dict:
        """JSON-ready mapping (an infinite clearance becomes None)."""
        d = asdict(self)
        if not math.isfinite(d["min_clearance"]):
            d["min_clearance"] = None
        return d


def _geometry(ob: Obstacle):
    if ob.shape == "octree":  # a point-cloud chunk (planner.pointcloud): its fcl OcTree is built already
        return ob.geometry
    if ob.shape == "box":
        return fcl.Box(*ob.dims)
    if ob.shape == "sphere":
        return fcl.Sphere(ob.dims[0])
    if ob.shape == "cylinder":
        return fcl.Cylinder(*ob.dims)
    if ob.shape == "capsule":
        return fcl.Capsule(*ob.dims)
    m = fcl.BVHModel()
    v = np.ascontiguousarray(ob.mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(ob.mesh.faces, dtype=np.int64)
    m.beginModel(len(v), len(f))
    m.addSubModel(v, f)
    m.endModel()
    return m


def _aabb(ob: Obstacle) -> tuple[np.ndarray, np.ndarray]:
    """World AABB of an obstacle (exact for primitives)."""
    if ob.shape == "octree":
        lo, hi = ob.aabb()
        return lo - AABB_PAD, hi + AABB_PAD
    R = ob.rotation
    if ob.shape == "mesh":
        v = ob.mesh.vertices @ R.T + ob.position
        return v.min(axis=0) - AABB_PAD, v.max(axis=0) + AABB_PAD
    if ob.shape == "box":
        ext = np.abs(R) @ (np.asarray(ob.dims) / 2.0)
    elif ob.shape == "sphere":
        ext = np.full(3, ob.dims[0])
    else:
        r, h = ob.dims
        a = R[:, 2]
        ext = np.abs(a) * h / 2.0 + (r if ob.shape == "capsule" else r * np.sqrt(np.clip(1.0 - a * a, 0.0, 1.0)))
    return ob.position - ext - AABB_PAD, ob.position + ext + AABB_PAD


def _bounding_radius(ob: Obstacle) -> float:
    """Radius of a sphere about the obstacle's position that contains it [m]."""
    if ob.shape == "octree":
        return ob.bounding_radius() + AABB_PAD
    if ob.shape == "box":
        return 0.5 * math.sqrt(sum(v * v for v in ob.dims)) + AABB_PAD
    if ob.shape == "sphere":
        return ob.dims[0] + AABB_PAD
    if ob.shape == "cylinder":
        return math.hypot(ob.dims[0], 0.5 * ob.dims[1]) + AABB_PAD
    if ob.shape == "capsule":
        return ob.dims[0] + 0.5 * ob.dims[1] + AABB_PAD
    return float(np.linalg.norm(ob.mesh.vertices, axis=1).max()) + AABB_PAD


def _as_arrays(sections, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if isinstance(sections, np.ndarray):
        arr = np.asarray(sections, dtype=float)
    else:
        rows = []
        for i, sec in enumerate(sections):
            if isinstance(sec, Section):
                rows.append((sec.s, sec.kappa, sec.phi))
            elif isinstance(sec, dict):
                try:
                    rows.append((sec["s"], sec["kappa"], sec.get("phi", 0.0)))
                except KeyError as exc:
                    raise ValueError(f"sections[{i}]: missing {exc.args[0]!r}") from None
            else:
                rows.append(tuple(sec))
        try:
            arr = np.asarray(rows, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"sections: expected (s, kappa, phi) triples, got {sections!r}") from exc
    if arr.shape != (n, 3):
        raise ValueError(f"sections: expected {n} (s, kappa, phi) triples, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"sections: expected finite numbers, got {arr.tolist()}")
    return arr[:, 0], arr[:, 1], arr[:, 2]


class TrunkChecker:
    """Collision checking of one robot in one scene's obstacles.

    Parameters
    ----------
    robot : kinematics.Robot
    obstacles : sequence of Obstacle — fixed for the checker's life
    tol_rel : float, optional — chord-error tolerance of the tube model, relative to the radius

    A checker moves its own fcl capsule objects on every query: use one checker per thread.
    """

    def __init__(self, robot: Robot, obstacles: Sequence[Obstacle] = (), tol_rel: float | None = None) -> None:
        self.robot = robot
        self.tube = Tube(robot) if tol_rel is None else Tube(robot, tol_rel)
        # the fine tube of clearance queries: each capsule split so that its chord error is ≤ CLEARANCE_TOL
        tol = CHORD_TOL_REL if tol_rel is None else tol_rel
        self.fine = Tube(robot, tol, refine=refinement(robot, CLEARANCE_TOL, tol))
        self.obstacles = tuple(obstacles)
        n = robot.n
        self._limits = limit_arrays(robot)  # the kinematics' limits with their slack, for the compiled check
        self._n = n

        # obstacles: geometry, objects, manager, AABBs
        self._ob_geom = [_geometry(o) for o in self.obstacles]
        self._ob_obj = [fcl.CollisionObject(g, fcl.Transform(o.rotation, o.position))
                        for g, o in zip(self._ob_geom, self.obstacles, strict=True)]
        self._ob_manager = fcl.DynamicAABBTreeCollisionManager()
        # octree chunks stay out of the manager: its traversal calls back once per touching octree
        # cell (~1600 Python callbacks a posture on a scan); they are tested pair by pair instead
        self._octree = np.array([o.shape == "octree" for o in self.obstacles], dtype=bool)
        managed = [obj for obj, is_oct in zip(self._ob_obj, self._octree, strict=True) if not is_oct]
        if managed:
            self._ob_manager.registerObjects(managed)
        self._ob_manager.setup()
        boxes = [_aabb(o) for o in self.obstacles]
        N = len(boxes)
        self._ob_lo = np.array([b[0] for b in boxes]).reshape(N, 3)
        self._ob_hi = np.array([b[1] for b in boxes]).reshape(N, 3)

        # trunk: one capsule object a tube part, in its own manager
        C = self.tube.size
        self._cap_geom = [fcl.Capsule(0.01, 0.01) for _ in range(C)]
        self._cap_obj = [fcl.CollisionObject(g) for g in self._cap_geom]
        self._trunk_manager = fcl.DynamicAABBTreeCollisionManager()
        self._trunk_manager.registerObjects(self._cap_obj)
        self._trunk_manager.setup()
        self._fine_geom = [fcl.Capsule(0.01, 0.01) for _ in range(self.fine.size)]
        self._fine_obj = [fcl.CollisionObject(g) for g in self._fine_geom]
        self._owner = {id(g): ("obstacle", j) for j, g in enumerate(self._ob_geom)}
        self._owner.update({id(g): ("capsule", c) for c, g in enumerate(self._cap_geom)})

        self.mount_obstacles = self._find_mount_obstacles()
        # pairs the mount rule exempts: (capsule, obstacle) -> bool, shape (C, N)
        self._exempt = self.tube.mount[:, None] & self.mount_obstacles[None, :]
        self._fine_exempt = self._exempt[self.fine.parent]  # a fine capsule is exempt where its parent is
        self.buried = self._find_buried()
        self._buried_any = bool(self.buried.any())
        self._checked = np.ascontiguousarray(~self._exempt)
        self._ob_centre = np.array([o.position for o in self.obstacles]).reshape(N, 3)
        self._ob_bound = np.array([_bounding_radius(o) for o in self.obstacles], dtype=np.float64)
        groups = {j: _patch_faces(o.mesh) for j, o in enumerate(self.obstacles) if o.shape == "mesh"}
        self._patches = {j: _mesh_patches(self.obstacles[j].mesh, g) for j, g in groups.items()}
        # each patch's triangles as a small fcl mesh of its own: a distance to a mesh is the smallest to
        # the patches its sphere bounds leave (a capsule near a ring is near hundreds of its triangles)
        self._chunks = {j: _mesh_chunks(self.obstacles[j], g) for j, g in groups.items()}
        self._place_patches()
        # an octree chunk's voxels as spheres (about each voxel's centre, through its corners): a lower
        # bound of a capsule's distance to the chunk far tighter than its box, ahead of fcl's distance
        self._voxels = {j: self._voxel_spheres(o) for j, o in enumerate(self.obstacles) if o.shape == "octree"}
        self._pi = np.ascontiguousarray(self.tube.pairs[:, 0], dtype=np.int64)
        self._pj = np.ascontiguousarray(self.tube.pairs[:, 1], dtype=np.int64)
        self._group_pairs()
        self._compile_kernels()

    @staticmethod
    def _voxel_spheres(ob: Obstacle) -> tuple[np.ndarray, np.ndarray]:
        centres = np.ascontiguousarray(ob.voxel_centres(), dtype=np.float64).reshape(-1, 3)
        radius = 0.5 * math.sqrt(3.0) * float(ob.dims[0]) + AABB_PAD
        return centres, np.full(len(centres), radius)

    def _place_patches(self) -> None:
        """Every mesh's patch spheres in world coordinates, one array (obstacle j's are rows
        ``_patch_first[j]`` … ``+ _patch_count[j]``; no rows for other shapes): the fast path's
        pre-filter of mesh narrowphase pairs."""
        N = len(self.obstacles)
        first, count, centres, radii = np.zeros(N, np.int64), np.zeros(N, np.int64), [np.zeros((0, 3))], [np.zeros(0)]
        at = 0
        for j, (c, r) in self._patches.items():
            ob = self.obstacles[j]
            centres.append(c @ ob.rotation.T + ob.position)
            radii.append(r)
            first[j], count[j] = at, len(r)
            at += len(r)
        self._patch_first, self._patch_count = first, count
        self._patch_centres = np.ascontiguousarray(np.concatenate(centres), dtype=np.float64)
        self._patch_radii = np.ascontiguousarray(np.concatenate(radii), dtype=np.float64)

    def _group_pairs(self) -> None:
        """Capsules in groups of GROUP consecutive ones, pairs sorted into blocks by group pair (for
        :func:`_kernels.self_candidates_grouped`, used on tubes with more than GROUPED_FROM pairs)."""
        C = self.tube.size
        self._group = np.ascontiguousarray(np.arange(C) // GROUP, dtype=np.int64)
        self._n_groups = int(self._group.max(initial=0)) + 1
        key = self._group[self._pi] * self._n_groups + self._group[self._pj]
        order = np.argsort(key, kind="stable")
        self._pi, self._pj, key = (np.ascontiguousarray(a[order]) for a in (self._pi, self._pj, key))
        edges = np.flatnonzero(np.diff(key)) + 1 if len(key) else np.zeros(0, dtype=np.int64)
        self._block_lo = np.ascontiguousarray(np.r_[0, edges] if len(key) else edges, dtype=np.int64)
        self._block_hi = np.ascontiguousarray(np.r_[edges, len(key)] if len(key) else edges, dtype=np.int64)
        self._grouped = len(self._pi) > GROUPED_FROM

    def _self_candidates(self, caps: Capsules, rows: np.ndarray) -> np.ndarray:
        if self._grouped:
            return _kernels.self_candidates_grouped(caps.start, caps.end, caps.radius, caps.length, self._pi,
                                                    self._pj, rows, self._group, self._n_groups, self._block_lo,
                                                    self._block_hi)
        return _kernels.self_candidates(caps.start, caps.end, caps.radius, caps.length, self._pi, self._pj, rows)

    def _compile_kernels(self) -> None:
        """Run every numba kernel once, so that their first compilation (seconds, on a fresh
        install) happens here and not inside a planner's time limit."""
        mid = np.array([[(sec.s_min + sec.s_max) / 2 for sec in self.robot.sections]])
        zero = np.zeros_like(mid)
        self.is_valid_many(mid, zero, zero)
        self.check(np.stack([mid[0], zero[0], zero[0]], axis=-1))

    # ------------------------------------------------------------------ scene-level facts

    def _find_mount_obstacles(self) -> np.ndarray:
        """Obstacles within reach of the base disc: the wall or floor the trunk is mounted on."""
        mount = self.tube.mount
        reach = float((self.tube._r + self.tube.max_inflation)[mount].max())
        probe = fcl.CollisionObject(fcl.Sphere(reach), fcl.Transform())
        out = np.zeros(len(self.obstacles), dtype=bool)
        for j, obj in enumerate(self._ob_obj):
            out[j] = fcl.collide(probe, obj, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
        return out

    def _find_buried(self) -> np.ndarray:
        """Watertight meshes (not mount obstacles) that contain the base: every posture is inside them."""
        out = np.zeros(len(self.obstacles), dtype=bool)
        for j, ob in enumerate(self.obstacles):
            if ob.shape == "mesh" and not self.mount_obstacles[j] and ob.mesh.is_watertight:
                local = (np.zeros(3) - ob.position) @ ob.rotation  # the base point in mesh coordinates
                out[j] = bool(ob.mesh.contains(local[None, :])[0])
        return out

    # ------------------------------------------------------------------ model

    def capsules(self, s, kappa, phi) -> Capsules:
        """The conservative capsule model of postures (see :mod:`planner.tube`)."""
        return self.tube.capsules(s, kappa, phi)

    def within_limits_many(self, S, K) -> np.ndarray:
        """Limit check of postures, (B, n) arrays -> (B,) bool (:func:`kinematics.within_limits_many`)."""
        return np.all(within_limits_many(self.robot, S, K), axis=-1)

    # ------------------------------------------------------------------ fast path

    def is_valid(self, s, kappa, phi) -> bool:
        """Within limits, no obstacle contact, no self-contact. ``s, kappa, phi`` shape (n,)."""
        n = self._n
        S = np.require(s, np.float64, ("C", "W")).reshape(1, n)
        K = np.require(kappa, np.float64, ("C", "W")).reshape(1, n)
        P = np.require(phi, np.float64, ("C", "W")).reshape(1, n)
        return bool(self._valid(S, K, P)[0])

    def is_valid_many(self, S, K, P) -> np.ndarray:
        """Vectorized :meth:`is_valid`: arrays of shape (B, n) -> bool array (B,)."""
        # writeable C arrays: numba compiles one signature for them (read-only views would add another)
        S, K, P = (np.require(v, np.float64, ("C", "W")) for v in (S, K, P))
        if S.ndim != 2 or S.shape[1] != self._n or K.shape != S.shape or P.shape != S.shape:
            raise ValueError(f"S, K, P: expected equal shapes (B, {self._n}), got {S.shape}, {K.shape}, {P.shape}")
        return self._valid(S, K, P)

    def all_valid(self, S, K, P) -> bool:
        """True when every posture (B, n) is valid (:meth:`is_valid_many` all True), answered at the
        first invalid one: a motion check needs no more. Postures are visited coarse to fine (the
        last one, the middle, the quarters, …), where a motion's contact shows up soonest."""
        S, K, P = (np.require(v, np.float64, ("C", "W")) for v in (S, K, P))
        B = len(S)
        if B == 0:
            return True
        if self._buried_any or not _kernels.within_limits(S, K, P, *self._limits).all():
            return False
        caps = self.tube.capsules_flat(S, K, P)
        rows = np.arange(B)
        rank = np.empty(B, dtype=np.int64)
        rank[_bisection_order(B)] = rows
        if self.obstacles:
            cand = self._obstacle_candidates(caps, rows)
            if len(cand):
                cand = cand[np.argsort(rank[cand[:, 0]], kind="stable")]
                if self._narrow_obstacles(caps, cand, np.ones(B, dtype=bool), first=True):
                    return False
        if len(self._pi):
            cand = self._self_candidates(caps, rows)
            if len(cand):
                cand = cand[np.argsort(rank[cand[:, 0]], kind="stable")]
                flag = np.ones(B, dtype=bool)
                self._narrow_self(caps, cand, flag, first=True)
                if not flag.all():
                    return False
        return True

    def _valid(self, S: np.ndarray, K: np.ndarray, P: np.ndarray) -> np.ndarray:
        valid = _kernels.within_limits(S, K, P, *self._limits)
        if self._buried_any:
            valid[:] = False
            return valid
        rows = np.nonzero(valid)[0]
        if len(rows) == 0:
            return valid
        caps = self.tube.capsules_flat(S, K, P)
        if self.obstacles:
            cand = self._obstacle_candidates(caps, rows)
            if len(cand):
                self._narrow_obstacles(caps, cand, valid)
                rows = np.nonzero(valid)[0]
        if len(rows) and len(self._pi):
            cand = self._self_candidates(caps, rows)
            if len(cand):
                self._narrow_self(caps, cand, valid)
        return valid

    def _obstacle_candidates(self, caps: Capsules, rows: np.ndarray) -> np.ndarray:
        """(b, c, j) capsule/obstacle pairs of postures ``rows`` that may touch: the AABB and
        bounding-sphere test, then, for meshes, a patch sphere within reach (a mesh's surface lies
        inside its patch spheres, so a capsule clear of every one cannot touch it; 1 µm margin)."""
        cand = _kernels.obstacle_candidates(caps.start, caps.end, caps.radius, self._ob_lo, self._ob_hi,
                                            self._ob_centre, self._ob_bound, self._checked, rows)
        if len(cand) and self._patches:
            cand = cand[_kernels.may_touch_spheres(cand, caps.start, caps.end, caps.radius, self._patch_first,
                                                   self._patch_count, self._patch_centres, self._patch_radii, 1e-6)]
        return cand

    def _place(self, caps: Capsules, b: int, c: int, R: np.ndarray | None = None,
               local_aabb: bool = False, fine: bool = False) -> fcl.CollisionObject:
        """Size and pose capsule c's fcl object as in posture b of the batch (of the fine tube's
        objects with ``fine``).

        Narrowphase reads the geometry's size directly; only the broadphase managers need the
        local AABB refreshed (``local_aabb``), which setRotation/setTranslation then carry to the world AABB.
        """
        g = (self._fine_geom if fine else self._cap_geom)[c]
        g.radius = float(caps.radius[b, c])
        g.lz = float(caps.length[b, c])
        if local_aabb:
            g.computeLocalAABB()
        obj = (self._fine_obj if fine else self._cap_obj)[c]
        if R is None:
            obj.setQuatRotation(caps.quat[b, c])
        else:
            obj.setRotation(R)
        obj.setTranslation(caps.centre[b, c])
        return obj

    def _narrow_obstacles(self, caps: Capsules, cand: np.ndarray, valid: np.ndarray, first: bool = False) -> bool:
        """fcl narrowphase of candidate (b, c, j) triples, capsule first; clears ``valid[b]`` on contact
        (``first``: stops at the first contact). True when a contact was found."""
        req = fcl.CollisionRequest()
        collide, Result, obs, place = fcl.collide, fcl.CollisionResult, self._ob_obj, self._place
        last_b = last_c = -1
        obj = None
        hit = False
        for b, c, j in cand.tolist():
            if not valid[b]:
                continue
            if b != last_b or c != last_c:
                obj = place(caps, b, c)
                last_b, last_c = b, c
            if collide(obj, obs[j], req, Result()):
                valid[b] = False
                hit = True
                if first:
                    break
        return hit

    def _narrow_self(self, caps: Capsules, cand: np.ndarray, valid: np.ndarray, first: bool = False) -> None:
        req = fcl.CollisionRequest()
        pi, pj = self._pi, self._pj
        for b, p in cand.tolist():
            if not valid[b]:
                continue
            o1 = self._place(caps, b, int(pi[p]))
            o2 = self._place(caps, b, int(pj[p]))
            if fcl.collide(o1, o2, req, fcl.CollisionResult()):
                valid[b] = False
                if first:
                    break

    # ------------------------------------------------------------------ full answer (managers)

    def _update_trunk(self, s, kappa, phi) -> Capsules:
        caps = self.tube.capsules(s[None], kappa[None], phi[None])
        Rs = rotations_from_axes(caps.axis[0])
        for c in range(self.tube.size):
            self._place(caps, 0, c, Rs[c], local_aabb=True)
        self._trunk_manager.update()
        return caps

    def _pair(self, geoms) -> tuple[int, int] | None:
        """(capsule, obstacle) indices of an fcl result's two geometries, or None for a capsule pair."""
        a, b = (self._owner[id(g)] for g in geoms)
        if a[0] == b[0]:
            return None
        return (a[1], b[1]) if a[0] == "capsule" else (b[1], a[1])

    def _contacts(self, caps: Capsules) -> list[tuple[int, int, float]]:
        """Every non-exempt (capsule, obstacle, depth) contact of the current trunk pose.

        The trunk manager traverses first, so fcl hands the capsule as o1: fcl's box-capsule
        distance is wrong by up to a millimetre in the other order (capsule-box is exact), and
        every narrowphase call here keeps the capsule first.
        """
        found: list[tuple[int, int, float]] = []

        def callback(o1, o2, _data):
            req = fcl.CollisionRequest(num_max_contacts=1, enable_contact=True)
            res = fcl.CollisionResult()
            if fcl.collide(o1, o2, req, res) and res.contacts:
                ct = res.contacts[0]
                pair = self._pair((ct.o1, ct.o2))
                if pair is not None and not self._exempt[pair]:
                    found.append((pair[0], pair[1], float(ct.penetration_depth)))
            return False

        self._trunk_manager.collide(self._ob_manager, None, callback)
        if self._octree.any():
            cand = _kernels.obstacle_candidates(caps.start, caps.end, caps.radius, self._ob_lo, self._ob_hi,
                                                self._ob_centre, self._ob_bound, self._checked,
                                                np.zeros(1, dtype=np.int64))
            req = fcl.CollisionRequest(num_max_contacts=1, enable_contact=True)
            for _, c, j in cand.tolist():
                if not self._octree[j]:
                    continue
                res = fcl.CollisionResult()
                if fcl.collide(self._cap_obj[c], self._ob_obj[j], req, res):  # capsule first
                    depth = float(res.contacts[0].penetration_depth) if res.contacts else 0.0
                    found.append((c, j, depth))
        return found

    def _self_contact(self, caps: Capsules) -> bool:
        """Self-contact of posture 0 of ``caps``: the fast path's filter and narrowphase.

        The trunk manager's own self-collision would visit every touching neighbour pair (~70 a
        posture, each a Python callback); the non-neighbour pairs are known, so test only those.
        """
        if len(self._pi) == 0:
            return False
        flag = np.ones(1, dtype=bool)
        cand = _kernels.self_candidates(caps.start, caps.end, caps.radius, caps.length, self._pi, self._pj,
                                        np.zeros(1, dtype=np.int64))
        if len(cand):
            self._narrow_self(caps, cand, flag)
        return not flag[0]

    def _distance(self, obj: fcl.CollisionObject, j: int, caps: Capsules, b: int, c: int, cutoff: float,
                  req: fcl.DistanceRequest) -> float:
        """fcl distance of a posed capsule (capsule c of posture b of ``caps``) to obstacle j, or a lower
        bound of it that is ≥ ``cutoff``: exact whenever the result is below ``cutoff``.

        A mesh is measured patch by patch (:func:`_mesh_chunks`) in the order of the gaps to their
        bounding spheres, until the next gap is no smaller than the distance found or than
        ``cutoff``: the smallest patch distance is the mesh's (the same triangles). An octree chunk
        is measured only when the gap to its voxels' spheres is below ``cutoff``."""
        chunks = self._chunks.get(j)
        if chunks is None:
            voxels = self._voxels.get(j)
            if voxels is not None and len(voxels[1]):  # an octree: its voxel spheres first
                g = float(_kernels.segment_sphere_gaps(caps.start[b, c], caps.end[b, c], float(caps.radius[b, c]),
                                                       *voxels).min()) - 1e-6
                if g >= cutoff:
                    return g
            return fcl.distance(obj, self._ob_obj[j], req, fcl.DistanceResult())  # capsule first
        a = int(self._patch_first[j])
        gaps = _kernels.segment_sphere_gaps(caps.start[b, c], caps.end[b, c], float(caps.radius[b, c]),
                                            self._patch_centres[a:a + len(chunks)],
                                            self._patch_radii[a:a + len(chunks)]) - 1e-6
        best = math.inf
        for m in np.argsort(gaps, kind="stable").tolist():
            g = float(gaps[m])
            if g >= best:
                break
            if g >= cutoff:
                return g
            d = fcl.distance(obj, chunks[m], req, fcl.DistanceResult())  # capsule first
            if d < best:
                best = d
        return best

    def _nearest(self, caps: Capsules) -> tuple[float, int | None, int | None]:
        """(distance, obstacle, capsule) of the nearest non-exempt pair of posture 0 of ``caps``.

        Best-first over cheap lower bounds (AABB gap, bounding-sphere gap), stopping when the
        next bound exceeds the best fcl distance so far. Exact like the managers' distance
        traversal (tests compare them), which cost 2.5x more: its Python callback visits ~38
        pairs a posture where the bounds leave ~7.
        """
        lb = _kernels.distance_lower_bounds(caps.start, caps.end, caps.radius, self._ob_lo, self._ob_hi,
                                            self._ob_centre, self._ob_bound, 0)
        lb[self._exempt] = math.inf
        flat = lb.ravel()
        N = len(self.obstacles)
        best, arg = math.inf, (None, None)
        req = fcl.DistanceRequest()
        for k in np.argsort(flat, kind="stable").tolist():
            if flat[k] >= best:
                break
            c, j = divmod(k, N)
            d = self._distance(self._cap_obj[c], j, caps, 0, c, best, req)
            if d < best:
                best, arg = d, (j, c)
        return best, arg[0], arg[1]

    def _nearest_fine(self, fine: Capsules, coarse_caps: Capsules) -> tuple[float, int | None, int | None]:
        """(distance, obstacle, fine capsule) of the nearest non-exempt pair of the fine tube,
        posture 0 of ``fine``, while the coarse tube holds the same posture (:meth:`_update_trunk`;
        ``coarse_caps``: its capsules).

        The same best-first search (:func:`_best_first`), with a second bound: a fine capsule lies inside its coarse
        parent dilated by its own inflation, so its distance is at least the parent's minus that.
        The parent's distance is measured (one fcl call for up to four children) the first time
        one of its children comes up; children that bound rules out wait in a heap and are
        mostly never measured. Exact: the result is the minimum over every fine pair (tests
        compare it with brute force).
        """
        lb = _kernels.distance_lower_bounds(fine.start, fine.end, fine.radius, self._ob_lo, self._ob_hi,
                                            self._ob_centre, self._ob_bound, 0)
        lb[self._fine_exempt] = math.inf
        flat = lb.ravel()
        N = len(self.obstacles)
        parent, bend = self.fine.parent, self.fine._bend
        slack = (fine.radius[0] - self.fine._r).tolist()  # ≥ each fine capsule's chord error
        order = np.argsort(flat, kind="stable")
        bounds = flat[order].tolist()
        req = fcl.DistanceRequest()
        coarse: dict[int, float] = {}
        placed = set()

        def by_parent(k: int, cutoff: float) -> float:
            f, j = divmod(k, N)
            key = int(parent[f]) * N + j
            if key not in coarse:  # exact, or a lower bound ≥ the cutoff (the best so far, which only falls)
                coarse[key] = self._distance(self._cap_obj[key // N], j, coarse_caps, 0, key // N, cutoff, req)
            return coarse[key] - slack[f]

        def measure(k: int, cutoff: float) -> float:
            f, j = divmod(k, N)
            if not bend[f]:  # a dead piece is the same capsule in both tubes
                return coarse[int(parent[f]) * N + j]
            if f not in placed:
                self._place(fine, 0, f, fine=True)
                placed.add(f)
            return self._distance(self._fine_obj[f], j, fine, 0, f, cutoff, req)

        best, k = _best_first(order.tolist(), bounds, math.inf, by_parent, measure)
        if k < 0:
            return best, None, None
        f, j = divmod(k, N)
        return best, j, f

    def _nearest_by_managers(self) -> tuple[float, int | None, int | None]:
        """The same answer as :meth:`_nearest` from the broadphase managers' distance traversal (for tests)."""
        best = [math.inf, None, None]

        def callback(o1, o2, _data):
            res = fcl.DistanceResult()
            d = fcl.distance(o1, o2, fcl.DistanceRequest(), res)
            first = self._owner[id(res.o1)]
            if first[0] == "obstacle":  # keep the capsule first (see _contacts)
                res = fcl.DistanceResult()
                d = fcl.distance(o2, o1, fcl.DistanceRequest(), res)
            pair = self._pair((res.o1, res.o2))
            if pair is not None and not self._exempt[pair] and d < best[0]:
                best[:] = [d, pair[1], pair[0]]
            return False, best[0]

        self._trunk_manager.distance(self._ob_manager, None, callback)
        return best[0], best[1], best[2]

    def _penetration(self, caps: Capsules, c: int, j: int, contact_depth: float) -> float:
        """Signed distance (≤ 0) of a touching capsule/obstacle pair.

        Primitives: exact, computed analytically (:mod:`planner.signed_distance`) because fcl's
        signed distance can loop forever on degenerate contacts (a sphere centred on the
        capsule's axis). Meshes: fcl's contact depth stands in (no signed distance exists for
        an open triangle soup).
        """
        ob = self.obstacles[j]
        if ob.shape in ("mesh", "octree"):
            return -max(contact_depth, 0.0)
        d = capsule_signed_distance(caps.start[0, c], caps.end[0, c], float(caps.radius[0, c]), ob.shape,
                                    ob.dims, ob.position, ob.rotation)
        return min(d, 0.0)

    def check(self, sections) -> CheckResult:
        """Full validity of one posture.

        Parameters
        ----------
        sections : sequence of kinematics.Section (or mappings / triples), or ndarray (n, 3) of (s, kappa, phi)
        """
        s, kappa, phi = _as_arrays(sections, self._n)
        within = bool(self.within_limits_many(s[None], kappa[None])[0])
        if np.any(s < 0) or np.any(kappa < 0):
            raise ValueError("sections: expected s >= 0 and kappa >= 0")
        caps = self._update_trunk(s, kappa, phi)
        self_hit = self._self_contact(caps)
        if not self.obstacles:
            return CheckResult(within, False, self_hit, math.inf, None, None)
        contacts = self._contacts(caps)
        if self.buried.any() and not contacts:
            # wholly inside a solid mesh: report how deep the nearest tube part is below its surface
            j = int(np.nonzero(self.buried)[0][0])
            d = [fcl.distance(o, self._ob_obj[j], fcl.DistanceRequest(), fcl.DistanceResult()) for o in self._cap_obj]
            c = int(np.argmin(d))
            return CheckResult(within, True, self_hit, -max(d[c], 0.0), self.obstacles[j].name,
                               int(caps.section[c]) + 1)
        if contacts:
            c, j, depth = min(((c, j, self._penetration(caps, c, j, d)) for c, j, d in contacts), key=lambda t: t[2])
            return CheckResult(within, True, self_hit, depth, self.obstacles[j].name, int(caps.section[c]) + 1)
        # free: the clearance of the fine tube, which lies within 2 CLEARANCE_TOL + PAD below the true tube's
        fine = self.fine.capsules_flat(*(np.ascontiguousarray(v.reshape(1, -1)) for v in (s, kappa, phi)))
        d, j, c = self._nearest_fine(fine, caps)
        if j is None:
            return CheckResult(within, False, self_hit, math.inf, None, None)
        if d <= 0.0:  # the fine tube is not inside the coarse one: a sliver of it may touch; both are conservative
            d, j, c = self._nearest(caps)
            fine = caps
        return CheckResult(within, False, self_hit, float(d), self.obstacles[j].name, int(fine.section[c]) + 1)

    def clearance(self, s, kappa, phi) -> float:
        """Smallest tube-obstacle distance of one posture [m] (≤ 0 on contact, inf without obstacles)."""
        return self.check(np.stack([np.asarray(v, dtype=float) for v in (s, kappa, phi)], axis=-1)).min_clearance

    def move_obstacle(self, j: int, position) -> None:
        """Put obstacle j's centre at ``position`` [m] (live mode): its fcl transform, broadphase entry,
        AABB and bounding sphere move with it. Which obstacles the base is mounted on is decided when
        the checker is built and is not re-decided."""
        ob = replace(self.obstacles[j], position=np.asarray(position, dtype=float).reshape(3).copy())
        self.obstacles = self.obstacles[:j] + (ob,) + self.obstacles[j + 1:]
        obj = self._ob_obj[j]
        obj.setTranslation(ob.position)
        if not self._octree[j]:
            self._ob_manager.update(obj)
        self._ob_lo[j], self._ob_hi[j] = _aabb(ob)
        self._ob_centre[j] = ob.position
        if j in self._voxels:
            self._voxels[j] = self._voxel_spheres(ob)
        if j in self._patches:
            for chunk in self._chunks[j]:
                chunk.setTranslation(ob.position)
            self._place_patches()

    def min_clearance(self, S, K, P, stride: int = 8, valid: bool = False, stop=None) -> float:
        """The smallest :meth:`clearance` of postures (B, n) [m], without a distance query for every one.

        Made for a path's waypoints: the clearance is queried exactly at every ``stride``-th
        posture (the anchors); any other posture's clearance is at least an anchor's minus how far
        its capsules moved from the anchor's (the largest end-point displacement plus the radius
        change: a capsule's distance to a fixed obstacle is 1-Lipschitz in those), and at least
        the AABB / bounding-sphere gaps of :meth:`_nearest`. Postures are then queried in order
        of that lower bound until the next bound is no smaller than the best clearance found, so
        the answer is that of querying every posture (inf without obstacles or postures).

        Two tubes are involved (the coarse one decides contact, the fine one measures clearance;
        either lies within its dilation, twice its inflation, of the true tube), so a posture's
        bound from an anchor is the smaller of the fine tube's (the anchor's clearance minus the
        fine capsules' motion and the fine dilation) and the coarse tube's (minus the coarse
        capsules' motion and the coarse dilation; it reaches 0 before a coarse contact can start).

        Postures free of coarse contact are instead searched all at once (:meth:`_nearest_fine_many`,
        with a mesh's patch-sphere bounds): the same value, with a fraction of the fcl calls (and,
        measured on the shipped scenes' paths, 2-30x less time than the anchors). Contacts, buried
        bases and a fine clearance ≤ 0 take the way above. ``valid``: the caller has checked every
        posture with :meth:`is_valid_many` (true for all), so none has a coarse contact and that
        test is skipped. ``stop``: a flag (``is_set()``, :class:`planner.attempts.StopFlag`) polled
        between distance queries; once it is set the search is abandoned and NaN returned (another
        attempt won: the caller drops the value).
        """
        S, K, P = (np.require(v, np.float64, ("C", "W")) for v in (S, K, P))
        B = len(S)
        if not self.obstacles or B == 0:
            return math.inf
        caps = self.tube.capsules_flat(S, K, P)
        fine = self.fine.capsules_flat(S, K, P)
        measure = self._clearance_at
        if not self._buried_any and np.all(S >= 0) and np.all(K >= 0):
            free = np.ones(B, dtype=bool)
            if not valid:
                cand = self._obstacle_candidates(caps, np.arange(B))
                if len(cand):
                    self._narrow_obstacles(caps, cand, free)
            if free.all():  # no coarse contact: each posture's clearance is its fine tube's (see check)
                measure = self._free_clearance_at
                best = self._nearest_fine_many(caps, fine, stop)
                if best > 0.0 or best != best:  # (NaN: stopped)
                    return best
        lb = _kernels.all_lower_bounds(caps.start, caps.end, caps.radius, self._ob_lo, self._ob_hi,
                                       self._ob_centre, self._ob_bound)
        lb[:, self._exempt] = math.inf
        lbf = _kernels.all_lower_bounds(fine.start, fine.end, fine.radius, self._ob_lo, self._ob_hi,
                                        self._ob_centre, self._ob_bound)
        lbf[:, self._fine_exempt] = math.inf
        lower = np.minimum(lb.min(axis=(1, 2)), lbf.min(axis=(1, 2)))
        clear = np.full(B, math.nan)
        anchors = list(range(0, B, max(1, stride)))  # sorted and distinct (np.unique imports numpy.ma)
        if anchors[-1] != B - 1:
            anchors.append(B - 1)
        for a in anchors:
            clear[a] = measure(S[a], K[a], P[a])
        best = float(np.nanmin(clear))
        if best <= 0:  # a contact: no bound helps below zero, measure every posture
            return float(min(best, *(self.clearance(S[b], K[b], P[b]) for b in range(B))))
        rows = np.arange(B)
        dil_c = 2.0 * (caps.radius - self.tube._r).max(axis=1)  # per posture
        dil_f = 2.0 * (fine.radius - self.fine._r).max(axis=1)

        def motion(cp: Capsules, a: np.ndarray) -> np.ndarray:
            move = np.maximum(np.linalg.norm(cp.start - cp.start[a], axis=-1),
                              np.linalg.norm(cp.end - cp.end[a], axis=-1))
            return (move + np.abs(cp.radius - cp.radius[a])).max(axis=1)

        at = np.asarray(anchors)
        for side in (np.searchsorted(at, rows, side="right") - 1, np.searchsorted(at, rows, side="left")):
            a = at[np.clip(side, 0, len(at) - 1)]
            drop = np.maximum(motion(fine, a) + dil_f[a], motion(caps, a) + dil_c[a])
            lower = np.maximum(lower, clear[a] - drop)
        lower[anchors] = math.inf  # measured already
        for b in np.argsort(lower, kind="stable").tolist():
            if lower[b] >= best:
                break
            if stop is not None and stop.is_set():
                return math.nan
            best = min(best, measure(S[b], K[b], P[b]))
        return float(best)

    def _clearance_at(self, s: np.ndarray, kappa: np.ndarray, phi: np.ndarray) -> float:
        return self.clearance(s, kappa, phi)

    def _free_clearance_at(self, s: np.ndarray, kappa: np.ndarray, phi: np.ndarray) -> float:
        """:meth:`clearance` of a posture known to have no coarse obstacle contact (nor a buried base):
        :meth:`check`'s fine-tube distance without its contact and self-contact queries, the fcl
        objects posed as there (the same number); a fine clearance ≤ 0 is left to :meth:`check`."""
        caps = self.tube.capsules(s[None], kappa[None], phi[None])
        Rs = rotations_from_axes(caps.axis[0])
        for c in range(self.tube.size):
            self._place(caps, 0, c, Rs[c])
        fine = self.fine.capsules_flat(*(np.ascontiguousarray(v.reshape(1, -1)) for v in (s, kappa, phi)))
        d, j, _ = self._nearest_fine(fine, caps)
        if j is None:
            return math.inf
        if d <= 0.0:
            return self.clearance(s, kappa, phi)
        return float(d)

    def _nearest_fine_many(self, caps: Capsules, fine: Capsules, stop=None) -> float:
        """The smallest :meth:`_nearest_fine` distance over every posture of ``caps`` / ``fine``
        (the coarse and fine tubes of the same postures).

        One best-first search (:func:`_best_first`) over every (posture, fine capsule, obstacle)
        triple, with the bounds of :meth:`_nearest_fine`: a triple is measured only while its lower bound is below the
        smallest distance found over all postures so far, so a posture far from the minimum costs
        no fcl call at all (querying the postures one by one certifies each one's own minimum).
        The triple of the smallest bound is measured first; only triples bounded below that
        distance are sorted and searched. The fcl objects are posed exactly as
        :meth:`_update_trunk` and :meth:`_nearest_fine` pose them, so the result is the same number.
        NaN once ``stop`` (a flag, ``is_set()``) is set: polled before each distance query.
        """
        B, F = fine.radius.shape
        N = len(self.obstacles)
        parent, bend = self.fine.parent, self.fine._bend
        slack = fine.radius - self.fine._r[None, :]  # ≥ each fine capsule's chord error
        lb = _kernels.all_lower_bounds(fine.start, fine.end, fine.radius, self._ob_lo, self._ob_hi,
                                       self._ob_centre, self._ob_bound)
        lb[:, self._fine_exempt] = math.inf
        for j, (centres, radii) in self._patches.items():  # meshes: the patch spheres bound far tighter
            # on the coarse tube (a third of the capsules); a fine capsule is within its parent dilated by its slack
            lb[:, :, j] = np.maximum(lb[:, :, j], self._patch_bounds(caps, j, centres, radii)[:, parent] - slack)
        flat = lb.ravel()
        FN = F * N
        req = fcl.DistanceRequest()
        coarse: dict[tuple[int, int, int], float] = {}
        rots: dict[int, np.ndarray] = {}

        def parent_distance(b: int, c: int, j: int, cutoff: float) -> float:
            """Exact, or a lower bound ≥ the cutoff (the best so far, which only falls)."""
            key = (b, c, j)
            if key not in coarse:
                if b not in rots:
                    rots[b] = rotations_from_axes(caps.axis[b])
                obj = self._place(caps, b, c, rots[b][c])
                coarse[key] = self._distance(obj, j, caps, b, c, cutoff, req)
            return coarse[key]

        def by_parent(k: int, cutoff: float) -> float:
            b, rest = divmod(k, FN)
            f, j = divmod(rest, N)
            return parent_distance(b, int(parent[f]), j, cutoff) - float(slack[b, f])

        def measure(k: int, cutoff: float) -> float:
            b, rest = divmod(k, FN)
            f, j = divmod(rest, N)
            if not bend[f]:  # a dead piece is the same capsule in both tubes
                return parent_distance(b, int(parent[f]), j, cutoff)
            obj = self._place(fine, b, f, fine=True)
            return self._distance(obj, j, fine, b, f, cutoff, req)

        k0 = int(np.argmin(flat)) if len(flat) else 0
        if not len(flat) or not math.isfinite(flat[k0]):
            return math.inf
        best = measure(k0, math.inf)
        cand = np.flatnonzero(flat < best)
        order = cand[np.argsort(flat[cand], kind="stable")]
        best, _ = _best_first(order.tolist(), flat[order].tolist(), best, by_parent, measure, skip=k0, stop=stop)
        return float(best)

    def _patch_bounds(self, caps: Capsules, j: int, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Lower bounds (B, C) on the distance of every capsule to mesh obstacle j: the smallest gap
        between the capsule and a patch sphere (:func:`_mesh_patches`), less 1 µm for fcl's round-off."""
        ob = self.obstacles[j]
        W = np.ascontiguousarray(centres @ ob.rotation.T + ob.position)  # (M, 3) world centres
        return _kernels.sphere_gaps(caps.start, caps.end, caps.radius, W, np.ascontiguousarray(radii)) - 1e-6

    def check_many(self, sections_list) -> list[CheckResult]:
        """:meth:`check` for each posture of a list."""
        return [self.check(x) for x in sections_list]
