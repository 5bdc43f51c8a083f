"""Scene files (``trunkplan-scene/1``, ARCHITECTURE.md §4): typed, validated scenes with obstacles and queries.

Convention of every scene: the world frame is the robot's base frame. The trunk is mounted
at the origin and its first section starts along +z; obstacle poses are given in that frame
(``position`` [m], ``orientation`` [qx, qy, qz, qw]), SI units throughout.

:func:`load_scene` reads a file, :func:`scene_from_mapping` validates an already parsed
mapping (the service's inline scenes). The schema and its validation are
:mod:`trunkplan.formats.scene`'s; this module builds the planner's objects from the validated
document (meshes, collision geometry, the checks that need the robot). Every problem raises one
:class:`trunkplan.formats.InputError` naming the file, the field and the problem.
"""

from __future__ import annotations

import contextlib
import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from trunkplan import locations
from trunkplan.formats import InputError, PlanStatus, SceneRef, load_robot, robot_file, robot_from_mapping, sha256_hex
from trunkplan.formats.common import parse_yaml, read_text
from trunkplan.formats.robot import is_robot_name, robot_to_mapping
from trunkplan.formats.scene import (
    DEFAULT_ANGLE_TOLERANCE,
    DEFAULT_LIVE_TOLERANCE,
    DEFAULT_TIME_LIMIT,
    DEFAULT_TOLERANCE,
    FILE_REVISION,
    MODES,
    SCENE_FORMAT,
    SHAPES,
    parse_query,
    parse_scene,
    scene_hash,
)
from trunkplan.kinematics import Robot, Section, forward

if TYPE_CHECKING:  # trimesh (with scipy) is imported only by scenes that build meshes
    import trimesh
    from trunkplan.formats.scene import GoalFile, ObstacleFile, QueryFile  # (pydantic: imported when validating)

__all__ = ["DEFAULT_TIME_LIMIT", "DEFAULT_TOLERANCE", "MODES", "SCENE_FORMAT", "SHAPES"]  # re-exported constants

#: Default limit on mesh faces: bigger meshes make every validity check slow.
MAX_FACES = 200_000


# ---------------------------------------------------------------------------- domain types


@dataclass(frozen=True, eq=False)
class Obstacle:
    """One obstacle, in the world (= robot base) frame.

    name : str
    shape : 'box' | 'sphere' | 'cylinder' | 'capsule' | 'mesh'
    dims : tuple of float — box (x, y, z) full sides; sphere (radius,); cylinder and capsule
        (radius, length) with length along local z (a capsule's cylindrical part); mesh the
        scale (sx, sy, sz) already applied to ``mesh``
    position : ndarray, shape (3,) [m]
    orientation : ndarray, shape (4,) — unit quaternion [qx, qy, qz, qw]
    mesh : trimesh.Trimesh or None — mesh shapes: vertices in the obstacle's local frame, scaled
    file : str or None — mesh shapes: the path as written in the scene file
    """

    name: str
    shape: str
    dims: tuple[float, ...]
    position: np.ndarray
    orientation: np.ndarray
    mesh: trimesh.Trimesh | None = None
    file: str | None = None

    @property
    def rotation(self) -> np.ndarray:
        """Rotation matrix of ``orientation``, shape (3, 3)."""
        return rotation_from_quaternion(self.orientation)

    @property
    def transform(self) -> np.ndarray:
        """local2world, shape (4, 4)."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.position
        return T

    def world_mesh(self) -> trimesh.Trimesh:
        """A triangle mesh of the obstacle in the world frame (primitives tessellated)."""
        import trimesh

        if self.mesh is not None:
            m = self.mesh.copy()
        elif self.shape == "box":
            m = trimesh.creation.box(extents=self.dims)
        elif self.shape == "sphere":
            m = trimesh.creation.icosphere(subdivisions=3, radius=self.dims[0])
        elif self.shape == "cylinder":
            m = trimesh.creation.cylinder(radius=self.dims[0], height=self.dims[1], sections=48)
        else:
            m = trimesh.creation.capsule(height=self.dims[1], radius=self.dims[0], count=[24, 24])
        m.apply_transform(self.transform)
        return m


@dataclass(frozen=True)
class TipGoal:
    """Reach ``tip`` (shape (3,), m) within ``tolerance`` [m] (modes posture, goal).

    direction : unit (3,) or None — a direction goal: the tip tangent (z axis of the last
        section frame) within ``angle_tolerance`` [rad] of it (``kinematics.direction``)
    """

    tip: tuple[float, float, float]
    tolerance: float = DEFAULT_TOLERANCE
    direction: tuple[float, float, float] | None = None
    angle_tolerance: float = DEFAULT_ANGLE_TOLERANCE


@dataclass(frozen=True)
class PathGoal:
    """Advance the tip along the polyline ``path`` ((k, 3), m) within ``tolerance`` [m] (mode follow)."""

    path: tuple[tuple[float, float, float], ...]
    tolerance: float = DEFAULT_TOLERANCE


@dataclass(frozen=True)
class RedundancyGoal:
    """Reach the redundancy (self_motion; the tip stays where the start puts it).

    radii : (r_1 … r_{n−2}) [m]; dihedrals : (θ_1 … θ_{n−1}) [rad]. For three sections
    these are the paper's (r1,) and (θ1, θ2), also readable as ``r1``, ``theta1``, ``theta2``.
    """

    radii: tuple[float, ...]
    dihedrals: tuple[float, ...]

    @property
    def r1(self) -> float:
        return self.radii[0]

    @property
    def theta1(self) -> float:
        return self.dihedrals[0]

    @property
    def theta2(self) -> float:
        return self.dihedrals[1]


@dataclass(frozen=True)
class SectionEndGoal:
    """Move the boundary after section ``section`` (1-based) to ``point`` (3,) [m], tip held (self_motion)."""

    section: int
    point: tuple[float, float, float]


Goal = TipGoal | PathGoal | RedundancyGoal | SectionEndGoal


@dataclass(frozen=True)
class Expect:
    """What a correct planner must achieve: status, and optional bounds on the result's metrics."""

    status: PlanStatus = PlanStatus.SUCCESS
    max_tip_error: float | None = None
    min_clearance: float | None = None


@dataclass(frozen=True)
class MovingObstacle:
    """A live query's scripted obstacle: its centre goes from its scene position through ``waypoints`` at ``speed``."""

    obstacle: str
    waypoints: tuple[tuple[float, float, float], ...]
    speed: float


@dataclass(frozen=True)
class Query:
    """One planning request stored in a scene (ARCHITECTURE.md §4, §5).

    A live query (``mode == "live"``) has ``hold == "tip"`` (and ``goal`` the start's tip with the
    hold tolerance) or a tip goal to work towards, and its scripted obstacles in ``moving``.
    """

    name: str
    mode: str
    goal: Goal
    links: str | None = None
    start: tuple[Section, ...] | None = None
    planner: str = "RRTConnect"
    time_limit: float = DEFAULT_TIME_LIMIT
    seed: int | None = None
    expect: Expect | None = None
    hold: str | None = None
    moving: tuple[MovingObstacle, ...] = ()


@dataclass(frozen=True)
class Scene:
    """A robot, its obstacles and stored queries. ``path`` is the file it came from (or None).

    hash : str — content hash of the scene document (:func:`trunkplan.formats.scene_hash`);
        empty for scenes built in code, whose :attr:`ref` hashes their built content instead
    revision : int — 1 for files
    clouds : the ``pointcloud`` obstacles as written (file, resolution, model); each one's
        octree chunks are obstacles of shape ``octree`` named ``NAME#i`` in ``obstacles``
    """

    name: str
    robot: Robot
    obstacles: tuple[Obstacle, ...] = ()
    queries: tuple[Query, ...] = ()
    path: Path | None = None
    description: str = ""
    extra: Mapping = field(default_factory=dict)
    hash: str = ""
    revision: int = FILE_REVISION
    #: point-cloud obstacles by name (their chunks are in ``obstacles``, shape ``octree``)
    clouds: Mapping[str, CloudSource] = field(default_factory=dict)

    @property
    def ref(self) -> SceneRef:
        """The scene's identity as a plan document carries it: name, revision, content hash."""
        return SceneRef(self.name, self.revision, self.hash or self._built_hash())

    def _built_hash(self) -> str:
        obstacles = []
        for o in self.obstacles:
            item = {"name": o.name, "shape": o.shape, "dims": [float(v) for v in o.dims],
                    "position": [float(v) for v in o.position], "orientation": [float(v) for v in o.orientation]}
            if o.mesh is not None:
                h = hashlib.sha256(np.ascontiguousarray(o.mesh.vertices, dtype="<f8").tobytes())
                h.update(np.ascontiguousarray(o.mesh.faces, dtype="<i8").tobytes())
                item["mesh_sha256"] = h.hexdigest()
            if o.shape == "octree":  # a point-cloud chunk: its voxels
                item["keys_sha256"] = hashlib.sha256(np.ascontiguousarray(o.keys, dtype="<i8").tobytes()).hexdigest()
            obstacles.append(item)
        return sha256_hex({"name": self.name, "robot": robot_to_mapping(self.robot), "obstacles": obstacles})

    @property
    def obstacle_count(self) -> int:
        """Obstacles as the scene file declares them (a point cloud counts once, not per chunk)."""
        return len(self.obstacles) - sum(len(c.model.chunks) - 1 for c in self.clouds.values())

    def query(self, name: str) -> Query:
        for q in self.queries:
            if q.name == name:
                return q
        known = ", ".join(q.name for q in self.queries) or "none"
        raise KeyError(f"scene {self.name!r} has no query {name!r} (queries: {known})")

    def obstacle(self, name: str) -> Obstacle:
        for o in self.obstacles:
            if o.name == name:
                return o
        raise KeyError(f"scene {self.name!r} has no obstacle {name!r}")


# ---------------------------------------------------------------------------- building


def rotation_from_quaternion(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion [qx, qy, qz, qw], shape (3, 3)."""
    x, y, z, w = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quaternion_from_rotation(R) -> np.ndarray:
    """Unit quaternion [qx, qy, qz, qw] (qw >= 0) of a rotation matrix."""
    import trimesh

    q = trimesh.transformations.quaternion_from_matrix(np.asarray(R, dtype=float))  # [w, x, y, z]
    q = np.array([q[1], q[2], q[3], q[0]])
    return -q if q[3] < 0 else q


def _load_mesh(rel: str, base_dir: Path, source, fpath: str, max_faces: int,
               digests: dict[str, str]) -> trimesh.Trimesh:
    target = _scene_file(rel, base_dir, source, fpath, "mesh", digests)
    import trimesh  # only scenes with meshes pay for it

    try:
        mesh = trimesh.load(target, force="mesh")
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise InputError(source, fpath, f"cannot load mesh {rel!r}: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(source, fpath, f"mesh {rel!r} has no triangles")
    if len(mesh.faces) > max_faces:
        raise InputError(source, fpath, f"mesh {rel!r} has {len(mesh.faces)} faces, over the limit of {max_faces}")
    if not np.all(np.isfinite(mesh.vertices)):
        raise InputError(source, fpath, f"mesh {rel!r} has non-finite vertices")
    return mesh


def _scene_path(rel: str, base_dir: Path, source, fpath: str, what: str) -> Path:
    """The file of a mesh or cloud obstacle: inside the scene's folder, existing (not opened)."""
    if any(ord(c) < 32 for c in rel):
        raise InputError(source, fpath, f"{what} path holds a control character (NUL or below space)")
    if Path(rel).is_absolute() or rel.startswith("\\"):
        raise InputError(source, fpath, f"{what} path must be relative to the scene's folder")
    root = base_dir.resolve()
    target = (base_dir / rel).resolve()
    if not target.is_relative_to(root):
        raise InputError(source, fpath, f"{what} path {rel!r} leaves the scene's folder")
    if target.is_dir():
        raise InputError(source, fpath, f"{what} file {rel} is a folder")
    if not target.is_file():
        raise InputError(source, fpath, f"{what} file not found: {rel}")
    return target


def _scene_file(rel: str, base_dir: Path, source, fpath: str, what: str, digests: dict[str, str]) -> Path:
    """The file of a mesh or cloud obstacle: inside the scene's folder, existing; its SHA-256 recorded."""
    target = _scene_path(rel, base_dir, source, fpath, what)
    digests[rel] = hashlib.sha256(target.read_bytes()).hexdigest()
    return target


@dataclass(frozen=True)
class CloudSource:
    """A ``pointcloud`` obstacle as written in its scene: the chunks in ``Scene.obstacles`` come from it.

    model : planner.pointcloud.CloudModel — voxels, error bound, metadata
    """

    name: str
    file: str
    resolution: float
    position: np.ndarray
    orientation: np.ndarray
    model: Any = None


def _cloud(o: ObstacleFile, i: int, base_dir: Path, source, digests: dict[str, str]) -> CloudSource:
    from .pointcloud import PointCloudError, cloud_collision_objects, load_points

    fpath = f"obstacles[{i}].file"
    target = _scene_file(o.file, base_dir, source, fpath, "point cloud", digests)
    q = np.array(o.orientation, dtype=float)
    q /= np.linalg.norm(q)
    try:
        pts, dropped = load_points(target, fpath)
    except PointCloudError as exc:
        raise InputError(source, fpath, f"cannot read point cloud {o.file!r}: {str(exc).removeprefix(fpath + ': ')}"
                         ) from None
    # the points are in the obstacle frame; position and orientation (default identity) place them
    pts = pts @ rotation_from_quaternion(q).T + np.asarray(o.position, dtype=float)
    try:
        model = cloud_collision_objects(pts, o.resolution, o.name, dropped)
    except PointCloudError as exc:  # "resolution: …" is the obstacle's resolution field
        field, sep, problem = str(exc).partition(": ")
        if sep and field == "resolution":
            raise InputError(source, f"obstacles[{i}].resolution", problem) from None
        raise InputError(source, f"obstacles[{i}]", str(exc)) from None
    chunks = [replace(c, file=o.file) for c in model.chunks]
    model = replace(model, chunks=chunks)
    return CloudSource(o.name, o.file, float(o.resolution), np.array(o.position, dtype=float), q, model)


def _obstacle(o: ObstacleFile, i: int, base_dir: Path, source, max_faces: int, digests: dict[str, str]) -> Obstacle:
    q = np.array(o.orientation, dtype=float)
    q /= np.linalg.norm(q)
    mesh = None
    if o.shape == "box":
        dims = tuple(o.size)
    elif o.shape == "sphere":
        dims = (o.radius,)
    elif o.shape in ("cylinder", "capsule"):
        dims = (o.radius, o.length)
    else:
        scale = o.scale if o.scale is not None else 1.0
        dims = tuple(scale) if isinstance(scale, tuple) else (scale, scale, scale)
        mesh = _load_mesh(o.file, base_dir, source, f"obstacles[{i}].file", max_faces, digests)
        mesh.apply_scale(dims)
    return Obstacle(o.name, o.shape, tuple(float(v) for v in dims), np.array(o.position, dtype=float), q, mesh,
                    o.file)


def _goal(g: GoalFile) -> Goal:
    tol = g.tolerance if g.tolerance is not None else DEFAULT_TOLERANCE
    if g.tip is not None:
        if g.direction is not None:
            at = g.angle_tolerance if g.angle_tolerance is not None else DEFAULT_ANGLE_TOLERANCE
            return TipGoal(tuple(g.tip), tol, tuple(g.direction), at)
        return TipGoal(tuple(g.tip), tol)
    if g.path is not None:
        return PathGoal(tuple(tuple(p) for p in g.path), tol)
    if g.redundancy is not None:
        r = g.redundancy
        if r.r1 is not None:
            return RedundancyGoal((r.r1,), (r.theta1, r.theta2))
        return RedundancyGoal(tuple(r.radii), tuple(r.dihedrals))
    return SectionEndGoal(g.section_end.section, tuple(g.section_end.point))


def _query(q: QueryFile, i: int, robot: Robot, source) -> Query:
    where = f"queries[{i}]"
    start = None
    if q.start is not None:
        if len(q.start.sections) != robot.n:
            raise InputError(source, f"{where}.start.sections",
                             f"robot {robot.name} has {robot.n} sections, got {len(q.start.sections)}")
        start = tuple(Section(s.s, s.kappa, s.phi) for s in q.start.sections)
    if q.hold is not None:  # live: hold the start's tip
        tol = q.tolerance if q.tolerance is not None else DEFAULT_LIVE_TOLERANCE
        goal = TipGoal(tuple(float(v) for v in forward(start, robot.dead_lengths).tip), tol)
    else:
        goal = _goal(q.goal)
    if isinstance(goal, RedundancyGoal):
        want = (max(robot.n - 2, 0), max(robot.n - 1, 0))
        if (len(goal.radii), len(goal.dihedrals)) != want:
            raise InputError(source, f"{where}.goal.redundancy",
                             f"robot {robot.name} has {robot.n} sections: expected {want[0]} radii and "
                             f"{want[1]} dihedrals, got {len(goal.radii)} and {len(goal.dihedrals)}")
    if isinstance(goal, SectionEndGoal) and goal.section >= robot.n:
        raise InputError(source, f"{where}.goal.section_end.section",
                         f"expected a section boundary 1 … {robot.n - 1} (the tip is held), got {goal.section}")
    if q.links == "free" and not any(s.extensible for s in robot.sections):
        raise InputError(source, f"{where}.links", f"robot {robot.name} has no extensible section: use 'fixed'")
    if isinstance(goal, TipGoal) and goal.direction is not None and (
            q.links == "fixed" or (q.links is None and not any(s.extensible for s in robot.sections))):
        # fixed chords leave a direction goal a 1-dimensional family (3 sections) that the
        # closed form does not enumerate: rejected rather than searched numerically
        raise InputError(source, f"{where}.links", "a goal with a direction needs links: free (the closed-form "
                         "direction solver varies the chord lengths); links: fixed is not supported with a direction")
    from .registry import PLANNERS  # a table of names: no OMPL import

    if q.planner not in PLANNERS:
        raise InputError(source, f"{where}.planner", f"unknown planner {q.planner!r}; known: {', '.join(PLANNERS)}")
    e = q.expect
    expect = None if e is None else Expect(e.status, e.max_tip_error, e.min_clearance)
    moving = tuple(MovingObstacle(m.obstacle, tuple(tuple(w) for w in m.waypoints), m.speed) for m in q.moving)
    return Query(q.name, q.mode, goal, q.links, start, q.planner, q.time_limit, q.seed, expect, q.hold, moving)


def scene_from_mapping(data: Any, base_dir: str | Path | None = None, source: str | Path | None = None,
                       *, robots_dir: str | Path | None = None, max_faces: int = MAX_FACES) -> Scene:
    """Validate a parsed ``trunkplan-scene/1`` mapping and build the :class:`Scene`.

    Parameters
    ----------
    data : mapping — the parsed YAML (or a JSON body)
    base_dir : str or Path, optional — folder that mesh paths are relative to and may not leave
        (default: the scenes folder in effect, :func:`trunkplan.locations.scenes_dir`, as for
        an inline scene sent to the service; never the working directory)
    source : str or Path, optional — named in error messages (default ``<scene>``)
    robots_dir : str or Path, optional — where robot names are looked up; a scene's own
        ``robots/`` folder is searched first
    max_faces : int — largest mesh accepted
    """
    base, model, robot = _parsed(data, base_dir, source, robots_dir)
    digests: dict[str, str] = {}
    obstacles: list[Obstacle] = []
    clouds: dict[str, CloudSource] = {}
    for i, o in enumerate(model.obstacles):
        if o.shape == "pointcloud":  # one obstacle of shape octree per chunk of the cloud
            clouds[o.name] = _cloud(o, i, base, source, digests)
            obstacles.extend(clouds[o.name].model.chunks)
        else:
            obstacles.append(_obstacle(o, i, base, source, max_faces, digests))
    queries = tuple(_query(q, i, robot, source) for i, q in enumerate(model.queries))
    path = Path(source) if source is not None and Path(str(source)).suffix in (".yaml", ".yml") else None
    return Scene(model.name, robot, tuple(obstacles), queries, path, model.description,
                 hash=scene_hash(model, digests), clouds=clouds)


@dataclass(frozen=True)
class SceneOutline:
    """A scene document checked and built without its geometry (:func:`scene_outline`): the robot,
    the queries and the declared obstacles, no mesh or point cloud opened. What the service
    process needs to admit a plan or list a scene; the planning worker builds the :class:`Scene`."""

    name: str
    robot: Robot
    queries: tuple[Query, ...] = ()
    description: str = ""
    obstacle_count: int = 0
    #: the content hash the built scene has (:attr:`Scene.hash`): the document and the SHA-256 of
    #: each mesh and cloud file's bytes (read, not parsed)
    hash: str = ""

    query = Scene.query


def scene_outline(data: Any, base_dir: str | Path | None = None, source: str | Path | None = None,
                  *, robots_dir: str | Path | None = None) -> SceneOutline:
    """Everything :func:`scene_from_mapping` checks except what needs the geometry's files opened:
    the schema (sizes, counts, bounds, unknown keys), the robot, the queries, and that each mesh or
    point-cloud path stays inside the scene's folder and names a file, whose bytes are hashed for
    the scene's content hash. Cheap: no mesh or cloud is parsed.
    Raises :class:`~trunkplan.formats.InputError` naming the field."""
    base, model, robot = _parsed(data, base_dir, source, robots_dir)
    digests: dict[str, str] = {}
    for i, o in enumerate(model.obstacles):
        if o.shape in ("mesh", "pointcloud"):
            _scene_file(o.file, base, source, f"obstacles[{i}].file", "mesh" if o.shape == "mesh" else "point cloud",
                        digests)
    queries = tuple(_query(q, i, robot, source) for i, q in enumerate(model.queries))
    return SceneOutline(model.name, robot, queries, model.description or "", len(model.obstacles),
                        scene_hash(model, digests))


def _parsed(data: Any, base_dir, source, robots_dir):
    """The folder mesh paths are relative to, the validated document and its robot."""
    base = Path(base_dir) if base_dir is not None else locations.scenes_dir()
    if isinstance(data, Mapping) and not isinstance(data, dict):
        data = dict(data)
    model = parse_scene(data, source)
    return base, model, _robot(model.robot, base, source, robots_dir)


def _robot(spec: str | dict, base: Path, source, robots_dir) -> Robot:
    if isinstance(spec, dict):
        return robot_from_mapping(spec, source, "robot")
    if not is_robot_name(spec):  # a name, never a path (the schema says so too)
        robot_file(spec, robots_dir, str(source) if source is not None else "<scene>", "robot")
    local = base / "robots" / f"{spec}.yaml"
    if robots_dir is None and local.is_file():
        return load_robot(local)
    return load_robot(robot_file(spec, robots_dir, str(source) if source is not None else "<scene>", "robot"))


def load_scene(path: str | Path, *, robots_dir: str | Path | None = None, max_faces: int = MAX_FACES) -> Scene:
    """Load and validate a scene file (meshes relative to its folder). Raises :class:`~trunkplan.formats.InputError`.

    A scene of primitive obstacles built before from the same text, path, robots folder and robot
    file comes from the per-user cache of built scenes (:mod:`.scene_cache`) without validating
    (or importing pydantic) again."""
    from . import scene_cache

    p = Path(path)
    text = read_text(p)
    cached = scene_cache.lookup(text, p, robots_dir, max_faces)
    if cached.scene is not None:
        return cached.scene
    data = parse_yaml(text, p)
    cached.depend_on(_robot_files(data, p.parent, robots_dir))
    scene = scene_from_mapping(data, p.parent, p, robots_dir=robots_dir, max_faces=max_faces)
    cached.store(scene)
    return scene


def _robot_files(data: Any, base: Path, robots_dir) -> list[Path]:
    """The files :func:`_robot` looks the scene's robot up in (none for an inline robot)."""
    spec = data.get("robot") if isinstance(data, dict) else None
    if not isinstance(spec, str) or not is_robot_name(spec):
        return []
    local = [base / "robots" / f"{spec}.yaml"] if robots_dir is None else []
    return [*local, (Path(robots_dir) if robots_dir is not None else locations.robots_dir()) / f"{spec}.yaml"]


# ---------------------------------------------------------------------------- writing


def _goal_mapping(g: Goal) -> dict[str, Any]:
    if isinstance(g, TipGoal):
        if g.direction is not None:
            return {"tip": list(g.tip), "tolerance": g.tolerance, "direction": list(g.direction),
                    "angle_tolerance": g.angle_tolerance}
        return {"tip": list(g.tip), "tolerance": g.tolerance}
    if isinstance(g, PathGoal):
        return {"path": [list(p) for p in g.path], "tolerance": g.tolerance}
    if isinstance(g, RedundancyGoal):
        if len(g.radii) == 1 and len(g.dihedrals) == 2:
            return {"redundancy": {"r1": g.r1, "theta1": g.theta1, "theta2": g.theta2}}
        return {"redundancy": {"radii": list(g.radii), "dihedrals": list(g.dihedrals)}}
    return {"section_end": {"section": g.section, "point": list(g.point)}}


def scene_to_mapping(scene: Scene, folder: str | Path, *, robot_by_name: bool = True) -> dict[str, Any]:
    """A ``trunkplan-scene/1`` mapping of ``scene`` to be saved in ``folder``.

    Meshes without a file (imported ones) are written to ``folder/meshes/SCENE-OBSTACLE.stl``;
    meshes with a file keep their path, which must then be valid relative to ``folder``; so do
    point clouds (one ``pointcloud`` obstacle for all the chunks of a cloud).
    """
    folder = Path(folder)
    obstacles = []
    written_clouds: set[str] = set()
    for ob in scene.obstacles:
        if ob.shape == "octree":
            obstacles.extend(_cloud_mapping(scene, ob, written_clouds))
            continue
        o: dict[str, Any] = {"name": ob.name, "shape": ob.shape}
        if ob.shape == "box":
            o["size"] = list(ob.dims)
        elif ob.shape == "sphere":
            o["radius"] = ob.dims[0]
        elif ob.shape in ("cylinder", "capsule"):
            o["radius"], o["length"] = ob.dims
        else:
            if ob.file is None:
                safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in f"{scene.name}-{ob.name}")
                rel = f"meshes/{safe}.stl"
                (folder / "meshes").mkdir(parents=True, exist_ok=True)
                ob.mesh.export(folder / rel)
                o["file"] = rel
            else:
                o["file"] = ob.file
                if tuple(ob.dims) != (1.0, 1.0, 1.0):
                    o["scale"] = list(ob.dims)
        o["position"] = [float(v) for v in ob.position]
        o["orientation"] = [float(v) for v in ob.orientation]
        obstacles.append(o)
    queries = []
    for q in scene.queries:
        m: dict[str, Any] = {"name": q.name, "mode": q.mode}
        if q.links is not None:
            m["links"] = q.links
        if q.start is not None:
            m["start"] = {"sections": [s.as_dict() for s in q.start]}
        if q.hold is not None:
            m.update(hold=q.hold, tolerance=q.goal.tolerance)
        else:
            m["goal"] = _goal_mapping(q.goal)
        if q.moving:
            m["moving"] = [{"obstacle": mv.obstacle, "waypoints": [list(w) for w in mv.waypoints], "speed": mv.speed}
                           for mv in q.moving]
        m.update(planner=q.planner, time_limit=q.time_limit)
        if q.seed is not None:
            m["seed"] = q.seed
        if q.expect is not None:
            m["expect"] = {k: (str(v) if k == "status" else v) for k, v in vars(q.expect).items() if v is not None}
        queries.append(m)
    out: dict[str, Any] = {"format": SCENE_FORMAT, "name": scene.name}
    if scene.description:
        out["description"] = scene.description
    out["robot"] = scene.robot.name if robot_by_name else robot_to_mapping(scene.robot)
    out["obstacles"] = obstacles
    if queries:
        out["queries"] = queries
    return out


def _cloud_mapping(scene: Scene, chunk, written: set[str]) -> list[dict[str, Any]]:
    """The ``pointcloud`` obstacle of an octree chunk, once per cloud (its file keeps its path)."""
    name = getattr(chunk, "cloud", "")
    if name in written:
        return []
    src = scene.clouds.get(name)
    if src is None:
        raise ValueError(f"obstacle {chunk.name!r} is an octree chunk of no point-cloud file: it cannot be saved")
    written.add(name)
    return [{"name": src.name, "shape": "pointcloud", "file": src.file, "resolution": src.resolution,
             "position": [float(v) for v in src.position], "orientation": [float(v) for v in src.orientation]}]


def save_scene(scene: Scene, path: str | Path, *, robot_by_name: bool = True) -> Path:
    """Write ``scene`` as YAML to ``path`` (meshes beside it, see :func:`scene_to_mapping`)."""
    import yaml

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    data = scene_to_mapping(scene, p.parent, robot_by_name=robot_by_name)
    p.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None), encoding="utf-8")
    return p


@contextlib.contextmanager
def robot_errors_in(scene: Scene, source):
    """An InputError about the scene's robot raised while the scene is used (its collision tube
    cannot be built: a robot file's bounds hold, and it would need millions of capsules) is named
    at the scene file's ``robot`` field, not at the robot's name alone."""
    try:
        yield
    except InputError as exc:
        if exc.source == scene.robot.name:
            raise exc.within(source, "robot") from None
        raise


def query_from_mapping(data: Any, robot: Robot, source: str | Path | None = None) -> Query:
    """One query given on its own (e.g. an HTTP request body) for ``robot``.

    ``data`` has the fields of a scene's query (ARCHITECTURE.md §4); ``name`` defaults to ``request``.
    Raises :class:`~trunkplan.formats.InputError` naming the field (without a ``queries[i]`` prefix).
    """
    model = parse_query(data, source)
    try:
        return _query(model, 0, robot, source)
    except InputError as exc:
        raise InputError(source, exc.field.removeprefix("queries[0]").lstrip("."), exc.problem) from None
