"""Point-cloud obstacles: PLY, PCD and NPY scans turned into fcl octrees for the trunk-tube checker.

**Model.** The points are binned into cubic voxels of side ``resolution`` r on the grid of
octomap (voxel index ``floor(p / r)``), and the occupied voxels become fcl ``OcTree``
geometries (python-fcl's OcTree, built from octomap's binary tree stream, which this module
writes). fcl answers collision and distance between the trunk's capsules and an octree
directly; the tests check both against a dense point-to-capsule oracle. The cloud is split
into chunks of CHUNK³ voxels, each one octree and one obstacle of the checker, so that the
checker's per-obstacle bounding boxes prune whole regions of the scan before fcl is asked.

**Error bound.** Every point lies inside its voxel, so the voxels contain the point set and
the modelled clearance d of a capsule never exceeds the true point clearance d* (distance from
the nearest point to the capsule's segment minus its radius); a point may sit anywhere in its
voxel, so ``d* − √3·r <= d <= d*``: conservative, off by at most the voxel diagonal. Collision
verdicts therefore agree with the points whenever ``d* <= 0`` or ``d* > √3·r``; in between the
model may report a contact the bare points do not have (never the reverse). A scan is a
sampled surface: the resolution should not be finer than the point spacing, or the surface
has holes the tube could slip through (see :func:`CloudModel.spacing`).

Formats: ``.npy`` — an (N, 3) float array; ``.ply`` — vertices, read with trimesh; ``.pcd`` —
PCL's point cloud format, fields x, y, z, ``DATA ascii`` or ``binary`` (``binary_compressed``
is rejected with a message), read here. Non-finite points (organized clouds mark missing depth
with NaN) are dropped and counted.

The scene builder calls :func:`cloud_obstacles` (or :func:`load_cloud_obstacles` for a file),
which returns :class:`CloudChunk` obstacles that :class:`planner.collision.TrunkChecker` takes
like any other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import fcl
import numpy as np
import trimesh

from .scene import Obstacle

#: octomap trees are 16 levels deep: voxel indices are offset by 2^15 and must fit in 16 bits.
TREE_DEPTH = 16
KEY_OFFSET = 1 << (TREE_DEPTH - 1)

#: Chunk side in voxels (a power of two) [-]: 16 voxels of 1 cm is a 16 cm cube, a few capsule lengths.
CHUNK = 16

#: Largest cloud read [points]: beyond it the file is almost certainly not a scan of a scene.
MAX_POINTS = 20_000_000
#: Octree blocks of one cloud at most (each an fcl OcTree and an obstacle, ~10 kB and up): 500 000
#: points scattered over ±50 m at 2 mm made one block a point and ran out of memory
MAX_CHUNKS = 20_000

SUFFIXES = (".npy", ".ply", ".pcd")

_IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


class PointCloudError(ValueError):
    """A point cloud that cannot be read or modelled; the message names the problem, not the path."""


# ----------------------------------------------------------------------------- reading
def load_points(path: str | Path, name: str = "file") -> tuple[np.ndarray, int]:
    """Points of a ``.npy``, ``.ply`` or ``.pcd`` file, shape (N, 3) float64, and how many were dropped.

    ``name`` is the field named in error messages (e.g. ``obstacles[2].file``); messages
    give the file's name, never its directory.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in SUFFIXES:
        raise PointCloudError(f"{name}: expected a .npy, .ply or .pcd point cloud, got {p.name!r}")
    if not p.is_file():
        raise PointCloudError(f"{name}: no such point cloud file {p.name!r}")
    try:
        if suffix == ".npy":
            pts = _read_npy(p, name)
        elif suffix == ".ply":
            pts = _read_ply(p, name)
        else:
            pts = _read_pcd(p, name)
    except PointCloudError:
        raise
    except (OSError, ValueError, KeyError, IndexError, EOFError) as exc:
        kind = type(exc).__name__
        raise PointCloudError(f"{name}: {p.name!r} is not a readable {suffix} point cloud ({kind})") from None
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    finite = np.all(np.isfinite(pts), axis=1)
    dropped = int(len(pts) - finite.sum())
    pts = pts[finite]
    if len(pts) == 0:
        raise PointCloudError(f"{name}: {p.name!r} holds no finite points")
    return pts, dropped


def _read_npy(p: Path, name: str) -> np.ndarray:
    arr = np.load(p, allow_pickle=False, mmap_mode="r")
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.dtype.kind not in "fiu":
        raise PointCloudError(f"{name}: {p.name!r}: expected an (N, 3) array of numbers, got {arr.dtype} {arr.shape}")
    _check_count(len(arr), p, name)
    return np.array(arr, dtype=np.float64)


def _read_ply(p: Path, name: str) -> np.ndarray:
    loaded = trimesh.load(p, process=False)
    if isinstance(loaded, trimesh.Scene):
        parts = [g.vertices for g in loaded.geometry.values() if hasattr(g, "vertices")]
        verts = np.concatenate(parts) if parts else np.empty((0, 3))
    else:
        verts = getattr(loaded, "vertices", None)
        if verts is None:
            raise PointCloudError(f"{name}: {p.name!r} has no vertices")
    _check_count(len(verts), p, name)
    return np.asarray(verts, dtype=np.float64)


_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
              ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def _read_pcd(p: Path, name: str) -> np.ndarray:
    """PCL's .pcd (v0.5–0.7): header, then ``DATA ascii`` or ``DATA binary`` (x, y, z taken)."""
    raw = p.read_bytes()
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise PointCloudError(f"{name}: {p.name!r}: the PCD header has no DATA line")
        line = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    for key in ("FIELDS", "SIZE", "TYPE", "POINTS", "DATA"):
        if key not in header:
            raise PointCloudError(f"{name}: {p.name!r}: the PCD header lacks {key}")
    fields = header["FIELDS"]
    sizes = [int(v) for v in header["SIZE"]]
    types = [v.upper() for v in header["TYPE"]]
    counts = [int(v) for v in header.get("COUNT", ["1"] * len(fields))]
    if not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise PointCloudError(f"{name}: {p.name!r}: FIELDS, SIZE, TYPE and COUNT disagree in length")
    missing = [f for f in "xyz" if f not in fields]
    if missing:
        raise PointCloudError(f"{name}: {p.name!r}: the PCD has no field {missing[0]!r} (fields: {' '.join(fields)})")
    n = int(header["POINTS"][0])
    _check_count(n, p, name)
    mode = header["DATA"][0].lower()
    cols = []
    for f, s, t, c in zip(fields, sizes, types, counts, strict=True):
        if (t, s) not in _PCD_TYPES:
            raise PointCloudError(f"{name}: {p.name!r}: PCD field {f!r} has an unknown type {t}{s}")
        cols.append((f if f != "_" else f"_pad{len(cols)}", "<" + _PCD_TYPES[(t, s)], (c,) if c > 1 else ()))
    if mode == "ascii":
        rows = raw[pos:].decode("ascii", errors="replace").split("\n")
        rows = [r for r in rows if r.strip()][:n]
        width = sum(counts)
        table = np.array([r.split() for r in rows], dtype=np.float64)
        if table.shape != (n, width):
            raise PointCloudError(f"{name}: {p.name!r}: expected {n} rows of {width} numbers, got shape {table.shape}")
        offsets = np.cumsum([0] + counts[:-1])
        return np.stack([table[:, offsets[fields.index(f)]] for f in "xyz"], axis=1)
    if mode == "binary":
        dtype = np.dtype(cols)
        if len(raw) - pos < n * dtype.itemsize:
            raise PointCloudError(f"{name}: {p.name!r}: the PCD data is shorter than {n} points")
        rec = np.frombuffer(raw, dtype=dtype, count=n, offset=pos)
        return np.stack([rec[f].astype(np.float64) for f in "xyz"], axis=1)
    raise PointCloudError(f"{name}: {p.name!r}: PCD DATA {mode} is not supported (use ascii or binary)")


def _check_count(n: int, p: Path, name: str) -> None:
    if n > MAX_POINTS:
        raise PointCloudError(f"{name}: {p.name!r} has {n} points, more than the {MAX_POINTS} read")


# ----------------------------------------------------------------------------- octomap stream
def voxel_keys(points: np.ndarray, resolution: float) -> np.ndarray:
    """Unique octomap voxel keys (K, 3) of the points: ``floor(p / r) + 2^15``, int64."""
    cells = np.floor(np.asarray(points, dtype=np.float64) / resolution)
    span = resolution * KEY_OFFSET
    if cells.size and (cells.min() < -KEY_OFFSET or cells.max() >= KEY_OFFSET):  # (before the cast: 1e300 is no int)
        raise PointCloudError(
            f"resolution: {resolution:g} m voxels cover only ±{span:g} m about the scene origin; "
            "some points lie farther (use a coarser resolution)"
        )
    keys = cells.astype(np.int64) + KEY_OFFSET
    return np.unique(keys, axis=0)


def _morton(keys: np.ndarray) -> np.ndarray:
    """Child-index path of each key from the root, 3 bits a level (octomap's child order), int64."""
    code = np.zeros(len(keys), dtype=np.int64)
    for b in range(TREE_DEPTH - 1, -1, -1):
        child = ((keys[:, 0] >> b) & 1) | (((keys[:, 1] >> b) & 1) << 1) | (((keys[:, 2] >> b) & 1) << 2)
        code = (code << 3) | child
    return code


def octree_stream(keys: np.ndarray) -> bytes:
    """octomap's binary tree data (``OcTree::readBinaryData``) with every key an occupied leaf.

    Each inner node is two bytes, 2 bits a child (children 0–3, then 4–7): ``11`` the child has
    children, ``10`` (bit 2i+1) it is an occupied leaf, ``00`` it does not exist; nodes are
    written in preorder, children in index order. Built level by level with numpy.
    """
    code = np.unique(_morton(np.asarray(keys, dtype=np.int64)))
    starts, levels, masks = [], [], []
    for level in range(TREE_DEPTH):  # inner nodes at this level (root = level 0)
        child = np.unique(code >> (3 * (TREE_DEPTH - 1 - level)))  # prefixes of length level + 1
        parent, inv = np.unique(child >> 3, return_inverse=True)
        kind = 0b11 if level < TREE_DEPTH - 1 else 0b10
        mask = np.zeros(len(parent), dtype=np.int64)
        np.bitwise_or.at(mask, inv, np.int64(kind) << (2 * (child & 7)))
        starts.append(parent << (3 * (TREE_DEPTH - level)))
        levels.append(np.full(len(parent), level))
        masks.append(mask)
    start, level, mask = np.concatenate(starts), np.concatenate(levels), np.concatenate(masks)
    order = np.lexsort((level, start))  # preorder: by first leaf under the node, parents first
    mask = mask[order]
    out = np.empty(2 * len(mask), dtype=np.uint8)
    out[0::2] = mask & 0xFF
    out[1::2] = (mask >> 8) & 0xFF
    return out.tobytes()


def octree_geometry(keys: np.ndarray, resolution: float) -> fcl.OcTree:
    """An fcl OcTree whose occupied leaves are the voxels ``keys`` (octomap keys, see :func:`voxel_keys`)."""
    data = np.frombuffer(octree_stream(keys), dtype=np.int8)  # python-fcl copies into a vector<char>
    return fcl.OcTree(float(resolution), data.tolist())


# ----------------------------------------------------------------------------- obstacles
@dataclass(frozen=True, eq=False)
class CloudChunk(Obstacle):
    """One octree chunk of a point-cloud obstacle, an :class:`Obstacle` of shape ``octree``.

    The fcl geometry is in the chunk's own frame: ``position`` (a multiple of the resolution,
    so the voxel grid is the world's) with identity orientation. ``dims`` is (resolution,).

    geometry : fcl.OcTree
    keys : ndarray (K, 3) — octomap keys of the voxels in the chunk frame
    local_lo, local_hi : ndarray (3,) — the voxels' bounding box in the chunk frame [m]
    cloud : str — the point-cloud obstacle this chunk belongs to (its scene name)
    """

    geometry: object = None
    keys: np.ndarray = field(default_factory=lambda: np.empty((0, 3), dtype=np.int64))
    local_lo: np.ndarray = field(default_factory=lambda: np.zeros(3))
    local_hi: np.ndarray = field(default_factory=lambda: np.zeros(3))
    cloud: str = ""

    @property
    def resolution(self) -> float:
        return float(self.dims[0])

    def voxel_centres(self) -> np.ndarray:
        """World centres of the chunk's voxels, shape (K, 3) [m]."""
        return self.position + (self.keys - KEY_OFFSET + 0.5) * self.resolution

    def world_mesh(self) -> trimesh.Trimesh:
        """The chunk's voxels as boxes in the world frame (for pictures)."""
        boxes = [trimesh.creation.box(extents=[self.resolution] * 3, transform=_translation(c))
                 for c in self.voxel_centres()]
        return trimesh.util.concatenate(boxes)

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        return self.position + self.local_lo, self.position + self.local_hi

    def bounding_radius(self) -> float:
        """Radius about ``position`` of a sphere containing the chunk [m]."""
        far = np.maximum(np.abs(self.local_lo), np.abs(self.local_hi))  # the farthest corner, per axis
        return float(np.linalg.norm(far))


def _translation(c) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = c
    return T


@dataclass(frozen=True)
class CloudModel:
    """A point cloud's collision model: its chunks and what a user needs to trust it.

    chunks : list of CloudChunk — obstacles for the checker
    resolution : float — voxel side r [m]
    points : int — finite points modelled;  dropped : int — non-finite points dropped
    voxels : int — occupied voxels
    error_bound : float — √3·r [m]: ``true − error_bound <= modelled clearance <= true``
    """

    name: str
    chunks: list[CloudChunk]
    resolution: float
    points: int
    dropped: int
    voxels: int
    lo: np.ndarray
    hi: np.ndarray

    @property
    def error_bound(self) -> float:
        return math.sqrt(3.0) * self.resolution

    def metadata(self) -> dict:
        """JSON-ready summary (for plan results and the HTTP API)."""
        return {"name": self.name, "model": "fcl.OcTree voxels", "resolution": self.resolution,
                "points": self.points, "dropped_points": self.dropped, "voxels": self.voxels,
                "chunks": len(self.chunks), "clearance_error_bound": self.error_bound,
                "bounds": [self.lo.tolist(), self.hi.tolist()]}


def cloud_collision_objects(points, resolution: float, name: str = "cloud", dropped: int = 0,
                            chunk: int = CHUNK) -> CloudModel:
    """The collision model of a point cloud (scene frame, (N, 3) [m]) at ``resolution`` [m].

    Returns a :class:`CloudModel` whose ``chunks`` are obstacles for
    :class:`planner.collision.TrunkChecker` (one fcl OcTree each, ``chunk``³ voxels at most).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise PointCloudError(f"points: expected a non-empty (N, 3) array, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise PointCloudError("points: expected finite coordinates")
    r = float(resolution)
    if not (math.isfinite(r) and r > 0.0):
        raise PointCloudError(f"resolution: expected a positive voxel size [m], got {resolution}")
    if chunk < 1 or chunk & (chunk - 1):
        raise PointCloudError(f"chunk: expected a power of two, got {chunk}")
    keys = voxel_keys(pts, r)
    shift = int(math.log2(chunk))
    tile = keys >> shift
    order = np.lexsort((tile[:, 2], tile[:, 1], tile[:, 0]))
    keys, tile = keys[order], tile[order]
    cut = np.flatnonzero(np.any(np.diff(tile, axis=0) != 0, axis=1)) + 1
    if len(cut) + 1 > MAX_CHUNKS:  # each is an fcl OcTree and an obstacle: a sparse cloud made one a point
        raise PointCloudError(
            f"resolution: at {r:g} m the cloud's {len(keys)} voxels spread over {len(cut) + 1} blocks of "
            f"{chunk}³ voxels, more than the {MAX_CHUNKS} held (use a coarser resolution, or crop the cloud "
            "to the trunk's reach)")
    chunks = []
    for i, part in enumerate(np.split(keys, cut)):
        # the chunk frame: the voxel grid shifted by a whole number of voxels to the chunk centre
        offset = (part.min(axis=0) + part.max(axis=0)) // 2 - KEY_OFFSET
        local = part - offset
        lo = (local.min(axis=0) - KEY_OFFSET) * r
        hi = (local.max(axis=0) - KEY_OFFSET + 1) * r
        chunks.append(CloudChunk(
            name=f"{name}#{i}", shape="octree", dims=(r,), position=offset * r, orientation=_IDENTITY.copy(),
            geometry=octree_geometry(local, r), keys=local, local_lo=lo, local_hi=hi, cloud=name,
        ))
    lo = (keys.min(axis=0) - KEY_OFFSET) * r
    hi = (keys.max(axis=0) - KEY_OFFSET + 1) * r
    return CloudModel(name, chunks, r, len(pts), dropped, len(keys), lo, hi)


def load_cloud_obstacles(path: str | Path, resolution: float, name: str = "cloud",
                         field_name: str = "file") -> CloudModel:
    """:func:`load_points` then :func:`cloud_collision_objects`."""
    pts, dropped = load_points(path, field_name)
    return cloud_collision_objects(pts, resolution, name, dropped)


def spacing(points, sample: int = 2000, seed: int = 0) -> float:
    """Median nearest-neighbour distance of a sample of the points [m] (how dense the scan is)."""
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    idx = np.random.default_rng(seed).choice(len(pts), min(sample, len(pts)), replace=False)
    d, _ = cKDTree(pts).query(pts[idx], k=2)
    return float(np.median(d[:, 1]))


# ----------------------------------------------------------------------------- the oracle
def point_capsule_clearance(points: np.ndarray, start: np.ndarray, end: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Exact clearance of each capsule to a point set: min over points of segment distance − radius.

    points : (N, 3); start, end : (C, 3); radius : (C,). Returns (C,) [m]. Dense (N × C), in
    blocks; the reference the octree model is tested and benchmarked against.
    """
    pts = np.asarray(points, dtype=np.float64)
    out = np.full(len(start), np.inf)
    ab = end - start
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    for i in range(0, len(pts), 20000):
        P = pts[i : i + 20000]
        ap = P[None, :, :] - start[:, None, :]
        t = np.clip(np.einsum("cnk,ck->cn", ap, ab) / ab2[:, None], 0.0, 1.0)
        d = np.linalg.norm(ap - t[..., None] * ab[:, None, :], axis=-1)
        out = np.minimum(out, d.min(axis=1))
    return out - radius
