"""Scene files (``trunkplan-scene/1``, ARCHITECTURE.md §4): typed, validated scenes with obstacles and queries.

Convention of every scene: the world frame is the robot's base frame. The trunk is mounted
at the origin and its first section starts along +z; obstacle poses are given in that frame
(``position`` [m], ``orientation`` [qx, qy, qz, qw]), SI units throughout.

:func:`load_scene` reads a file, :func:`scene_from_mapping` validates an already parsed
mapping (the service's inline scenes). Every problem raises one :class:`SceneError` naming
the file, the field and the problem.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import trimesh
from pydantic import Field, ValidationError, field_validator, model_validator
from trunkplan import locations
from trunkplan.kinematics import Robot, Section

from .files import Finite, NonNegative, Positive, SceneError, Strict, Vec3, raise_validation, read_yaml
from .robots import load_robot, robot_from_mapping

SCENE_FORMAT = "trunkplan-scene/1"
SHAPES = ("box", "sphere", "cylinder", "capsule", "mesh")
MODES = ("posture", "self_motion", "goal", "follow")
STATUSES = (
    "SUCCESS", "PLANNING_FAILED", "TIMED_OUT", "START_STATE_IN_COLLISION", "START_STATE_INVALID",
    "GOAL_IN_COLLISION", "NO_IK_SOLUTION", "INVALID_GOAL",
)
#: Default limit on mesh faces: bigger meshes make every validity check slow.
MAX_FACES = 200_000
DEFAULT_TOLERANCE = 1e-3  # [m] tip goal tolerance when a query gives none
DEFAULT_TIME_LIMIT = 2.0  # [s]

_REQUIRED = {"box": ("size",), "sphere": ("radius",), "cylinder": ("radius", "length"),
             "capsule": ("radius", "length"), "mesh": ("file",)}
_OPTIONAL = {"mesh": ("scale",)}
_SIZE_FIELDS = ("size", "radius", "length", "file", "scale")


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
    """Reach ``tip`` (shape (3,), m) within ``tolerance`` [m] (modes posture, goal)."""

    tip: tuple[float, float, float]
    tolerance: float = DEFAULT_TOLERANCE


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

    status: str = "SUCCESS"
    max_tip_error: float | None = None
    min_clearance: float | None = None


@dataclass(frozen=True)
class Query:
    """One planning request stored in a scene (ARCHITECTURE.md §4, §5)."""

    name: str
    mode: str
    goal: Goal
    links: str | None = None
    start: tuple[Section, ...] | None = None
    planner: str = "RRTConnect"
    time_limit: float = DEFAULT_TIME_LIMIT
    seed: int | None = None
    expect: Expect | None = None


@dataclass(frozen=True)
class Scene:
    """A robot, its obstacles and stored queries. ``path`` is the file it came from (or None)."""

    name: str
    robot: Robot
    obstacles: tuple[Obstacle, ...] = ()
    queries: tuple[Query, ...] = ()
    path: Path | None = None
    description: str = ""
    extra: Mapping = field(default_factory=dict)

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


# ---------------------------------------------------------------------------- file schema


class ObstacleFile(Strict):
    name: str = Field(min_length=1)
    shape: Literal["box", "sphere", "cylinder", "capsule", "mesh"]
    size: tuple[Positive, Positive, Positive] | None = None
    radius: Positive | None = None
    length: Positive | None = None
    file: str | None = None
    scale: Positive | tuple[Positive, Positive, Positive] | None = None
    position: Vec3 = (0.0, 0.0, 0.0)
    orientation: tuple[Finite, Finite, Finite, Finite] = (0.0, 0.0, 0.0, 1.0)
    color: list[NonNegative] | None = None

    @model_validator(mode="after")
    def _fields_of_shape(self) -> ObstacleFile:
        need = _REQUIRED[self.shape]
        allowed = need + _OPTIONAL.get(self.shape, ())
        for f in need:
            if getattr(self, f) is None:
                raise ValueError(f"shape {self.shape} needs '{f}'")
        for f in _SIZE_FIELDS:
            if f not in allowed and getattr(self, f) is not None:
                raise ValueError(f"'{f}' does not apply to shape {self.shape} (it takes {', '.join(allowed)})")
        if math.sqrt(sum(q * q for q in self.orientation)) < 1e-9:
            raise ValueError(f"orientation: cannot normalize the quaternion {list(self.orientation)} (zero length)")
        return self


class SectionState(Strict):
    s: NonNegative
    kappa: NonNegative
    phi: Finite = 0.0


class StartFile(Strict):
    sections: list[SectionState] = Field(min_length=1)


class RedundancyFile(Strict):
    r1: Finite | None = None
    theta1: Finite | None = None
    theta2: Finite | None = None
    radii: list[Finite] | None = None
    dihedrals: list[Finite] | None = None

    @model_validator(mode="after")
    def _one_form(self) -> RedundancyFile:
        paper = (self.r1, self.theta1, self.theta2)
        general = (self.radii, self.dihedrals)
        if all(v is not None for v in paper) and all(v is None for v in general):
            return self
        if all(v is None for v in paper) and all(v is not None for v in general):
            return self
        raise ValueError("give either {r1, theta1, theta2} (three sections) or {radii, dihedrals}")


class SectionEndFile(Strict):
    section: int = Field(ge=1)
    point: Vec3


class GoalFile(Strict):
    tip: Vec3 | None = None
    path: list[Vec3] | None = Field(default=None, min_length=2)
    tolerance: Positive | None = None
    redundancy: RedundancyFile | None = None
    section_end: SectionEndFile | None = None

    @model_validator(mode="after")
    def _one_form(self) -> GoalFile:
        forms = [k for k in ("tip", "path", "redundancy", "section_end") if getattr(self, k) is not None]
        if len(forms) != 1:
            raise ValueError(f"expected exactly one of tip, path, redundancy, section_end; got {forms or 'none'}")
        if self.tolerance is not None and forms[0] not in ("tip", "path"):
            raise ValueError("tolerance applies to tip and path goals only")
        return self


class ExpectFile(Strict):
    status: Literal[STATUSES] = "SUCCESS"  # type: ignore[valid-type]
    max_tip_error: NonNegative | None = None
    min_clearance: Finite | None = None


_GOALS_OF_MODE = {"posture": ("tip",), "goal": ("tip",), "follow": ("path",),
                  "self_motion": ("redundancy", "section_end")}


class QueryFile(Strict):
    name: str = Field(min_length=1)
    mode: Literal["posture", "self_motion", "goal", "follow"]
    links: Literal["free", "fixed"] | None = None
    start: StartFile | None = None
    goal: GoalFile
    planner: str = "RRTConnect"
    time_limit: Positive = DEFAULT_TIME_LIMIT
    seed: int | None = Field(default=None, ge=0)
    expect: ExpectFile | None = None

    @model_validator(mode="after")
    def _mode_fits(self) -> QueryFile:
        forms = [k for k in ("tip", "path", "redundancy", "section_end") if getattr(self.goal, k) is not None]
        allowed = _GOALS_OF_MODE[self.mode]
        if forms and forms[0] not in allowed:
            raise ValueError(f"mode {self.mode} takes a goal with {' or '.join(allowed)}, got {forms[0]}")
        if self.mode in ("self_motion", "goal", "follow") and self.start is None:
            raise ValueError(f"mode {self.mode} needs a start posture ('start: {{sections: [...]}}')")
        return self


class SceneFile(Strict):
    format: Literal["trunkplan-scene/1"]
    name: str = Field(min_length=1)
    description: str = ""
    robot: str | dict[str, Any]
    obstacles: list[ObstacleFile] = Field(default_factory=list)
    queries: list[QueryFile] = Field(default_factory=list)

    @field_validator("obstacles")
    @classmethod
    def _unique_obstacles(cls, v: list[ObstacleFile]) -> list[ObstacleFile]:
        _unique([o.name for o in v], "obstacle")
        return v

    @field_validator("queries")
    @classmethod
    def _unique_queries(cls, v: list[QueryFile]) -> list[QueryFile]:
        _unique([q.name for q in v], "query")
        return v


def _unique(names: list[str], what: str) -> None:
    seen = set()
    for n in names:
        if n in seen:
            raise ValueError(f"duplicate {what} name {n!r}")
        seen.add(n)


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
    q = trimesh.transformations.quaternion_from_matrix(np.asarray(R, dtype=float))  # [w, x, y, z]
    q = np.array([q[1], q[2], q[3], q[0]])
    return -q if q[3] < 0 else q


def _load_mesh(rel: str, base_dir: Path, source, fpath: str, max_faces: int) -> trimesh.Trimesh:
    root = base_dir.resolve()
    target = (base_dir / rel).resolve()
    if not target.is_relative_to(root):
        raise SceneError(source, fpath, f"mesh path {rel!r} leaves the scene's folder {root}")
    if not target.is_file():
        raise SceneError(source, fpath, f"mesh file not found: {target}")
    try:
        mesh = trimesh.load(target, force="mesh")
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise SceneError(source, fpath, f"cannot load mesh {rel!r}: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise SceneError(source, fpath, f"mesh {rel!r} has no triangles")
    if len(mesh.faces) > max_faces:
        raise SceneError(source, fpath, f"mesh {rel!r} has {len(mesh.faces)} faces, over the limit of {max_faces}")
    if not np.all(np.isfinite(mesh.vertices)):
        raise SceneError(source, fpath, f"mesh {rel!r} has non-finite vertices")
    return mesh


def _obstacle(o: ObstacleFile, i: int, base_dir: Path, source, max_faces: int) -> Obstacle:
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
        mesh = _load_mesh(o.file, base_dir, source, f"obstacles[{i}].file", max_faces)
        mesh.apply_scale(dims)
    return Obstacle(o.name, o.shape, tuple(float(v) for v in dims), np.array(o.position, dtype=float), q, mesh,
                    o.file)


def _goal(g: GoalFile) -> Goal:
    tol = g.tolerance if g.tolerance is not None else DEFAULT_TOLERANCE
    if g.tip is not None:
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
            raise SceneError(source, f"{where}.start.sections",
                             f"robot {robot.name} has {robot.n} sections, got {len(q.start.sections)}")
        start = tuple(Section(s.s, s.kappa, s.phi) for s in q.start.sections)
    goal = _goal(q.goal)
    if isinstance(goal, RedundancyGoal):
        want = (max(robot.n - 2, 0), max(robot.n - 1, 0))
        if (len(goal.radii), len(goal.dihedrals)) != want:
            raise SceneError(source, f"{where}.goal.redundancy",
                             f"robot {robot.name} has {robot.n} sections: expected {want[0]} radii and "
                             f"{want[1]} dihedrals, got {len(goal.radii)} and {len(goal.dihedrals)}")
    if isinstance(goal, SectionEndGoal) and goal.section >= robot.n:
        raise SceneError(source, f"{where}.goal.section_end.section",
                         f"expected a section boundary 1 … {robot.n - 1} (the tip is held), got {goal.section}")
    if q.links == "free" and not any(s.extensible for s in robot.sections):
        raise SceneError(source, f"{where}.links", f"robot {robot.name} has no extensible section: use 'fixed'")
    e = q.expect
    expect = None if e is None else Expect(e.status, e.max_tip_error, e.min_clearance)
    return Query(q.name, q.mode, goal, q.links, start, q.planner, q.time_limit, q.seed, expect)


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
    base = Path(base_dir) if base_dir is not None else locations.scenes_dir()
    if not isinstance(data, Mapping):
        raise SceneError(source, None, f"expected a scene mapping, got {type(data).__name__}")
    try:
        model = SceneFile.model_validate(dict(data))
    except ValidationError as exc:
        raise_validation(exc, source)
    robot = _robot(model.robot, base, source, robots_dir)
    obstacles = tuple(_obstacle(o, i, base, source, max_faces) for i, o in enumerate(model.obstacles))
    queries = tuple(_query(q, i, robot, source) for i, q in enumerate(model.queries))
    path = Path(source) if source is not None and Path(str(source)).suffix in (".yaml", ".yml") else None
    return Scene(model.name, robot, obstacles, queries, path, model.description)


def _robot(spec: str | dict, base: Path, source, robots_dir) -> Robot:
    if isinstance(spec, dict):
        return robot_from_mapping(spec, source, "robot")
    local = base / "robots" / f"{spec}.yaml"
    try:
        if robots_dir is None and local.is_file():
            return load_robot(local)
        return load_robot(spec, robots_dir)
    except SceneError as exc:
        if exc.field == "robot":  # unknown name: report it against the scene file
            raise SceneError(source, "robot", exc.problem) from None
        raise


def load_scene(path: str | Path, *, robots_dir: str | Path | None = None, max_faces: int = MAX_FACES) -> Scene:
    """Load and validate a scene file (meshes relative to its folder). Raises :class:`SceneError`."""
    p = Path(path)
    data = read_yaml(p)
    return scene_from_mapping(data, p.parent, p, robots_dir=robots_dir, max_faces=max_faces)


# ---------------------------------------------------------------------------- writing


def _goal_mapping(g: Goal) -> dict[str, Any]:
    if isinstance(g, TipGoal):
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
    meshes with a file keep their path, which must then be valid relative to ``folder``.
    """
    from .robots import robot_to_mapping

    folder = Path(folder)
    obstacles = []
    for ob in scene.obstacles:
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
        m["goal"] = _goal_mapping(q.goal)
        m.update(planner=q.planner, time_limit=q.time_limit)
        if q.seed is not None:
            m["seed"] = q.seed
        if q.expect is not None:
            m["expect"] = {k: v for k, v in vars(q.expect).items() if v is not None}
        queries.append(m)
    out: dict[str, Any] = {"format": SCENE_FORMAT, "name": scene.name}
    if scene.description:
        out["description"] = scene.description
    out["robot"] = scene.robot.name if robot_by_name else robot_to_mapping(scene.robot)
    out["obstacles"] = obstacles
    if queries:
        out["queries"] = queries
    return out


def save_scene(scene: Scene, path: str | Path, *, robot_by_name: bool = True) -> Path:
    """Write ``scene`` as YAML to ``path`` (meshes beside it, see :func:`scene_to_mapping`)."""
    import yaml

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    data = scene_to_mapping(scene, p.parent, robot_by_name=robot_by_name)
    p.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None), encoding="utf-8")
    return p


def query_from_mapping(data: Any, robot: Robot, source: str | Path | None = None) -> Query:
    """One query given on its own (e.g. an HTTP request body) for ``robot``.

    ``data`` has the fields of a scene's query (ARCHITECTURE.md §4); ``name`` defaults to ``request``.
    Raises :class:`SceneError` naming the field (without a ``queries[i]`` prefix).
    """
    if not isinstance(data, Mapping):
        raise SceneError(source, None, f"expected a query mapping, got {type(data).__name__}")
    try:
        model = QueryFile.model_validate({"name": "request", **dict(data)})
    except ValidationError as exc:
        raise_validation(exc, source)
    try:
        return _query(model, 0, robot, source)
    except SceneError as exc:
        raise SceneError(source, exc.field.removeprefix("queries[0]").lstrip("."), exc.problem) from None
