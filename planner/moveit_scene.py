"""MoveIt's text ``.scene`` format: import into a :class:`Scene`, export a scene to it.

The format (``PlanningScene::saveGeometryToStream``/``loadGeometryFromStream``):

    SCENE_NAME
    * OBJECT_NAME
    x y z                 # object pose (new layout only)
    qx qy qz qw
    SHAPE_COUNT
    SHAPE                 # box | sphere | cylinder | cone | mesh (| plane: not supported)
    DIMENSIONS            # box: x y z; sphere: r; cylinder/cone: r l; mesh: "V T", V vertex lines, T index lines
    x y z                 # shape pose, relative to the object
    qx qy qz qw
    r g b a               # colour
    SUBFRAME_COUNT        # new layout only, then per subframe: name, x y z, qx qy qz qw
    .

The old layout has no object pose and no subframes; like MoveIt, the layout is recognised by
whether the line after the first ``*`` holds several numbers (a position) or one (a count).
A cone (apex on +z, origin halfway along) imports as a mesh (default) or as the cylinder
that contains it. A capsule has no MoveIt shape: it exports as one object of a cylinder and
two spheres, which is the same solid.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import trimesh
from trunkplan.formats import InputError, load_robot
from trunkplan.kinematics import Robot

from .scene import Obstacle, Scene, quaternion_from_rotation, rotation_from_quaternion


class _Reader:
    """Whitespace tokens over lines, plus MoveIt's 'rest of the line' for object names."""

    def __init__(self, text: str, source) -> None:
        self.lines = text.splitlines()
        self.source = source
        self.row = 0
        self.tokens: list[str] = []

    def _fill(self) -> bool:
        while not self.tokens:
            if self.row >= len(self.lines):
                return False
            self.tokens = self.lines[self.row].split()
            self.row += 1
        return True

    def error(self, problem: str) -> InputError:
        return InputError(self.source, f"line {max(self.row, 1)}", problem)

    def token(self, what: str) -> str:
        if not self._fill():
            raise self.error(f"unexpected end of file, expected {what}")
        return self.tokens.pop(0)

    def number(self, what: str) -> float:
        tok = self.token(what)
        try:
            x = float(tok)
        except ValueError:
            raise self.error(f"expected a number for {what}, got {tok!r}") from None
        if not math.isfinite(x):
            raise self.error(f"expected a finite number for {what}, got {tok!r}")
        return x

    def count(self, what: str) -> int:
        tok = self.token(what)
        if not tok.isdigit():
            raise self.error(f"expected a count for {what}, got {tok!r}")
        return int(tok)

    def rest_of_line(self) -> str:
        out = " ".join(self.tokens)
        self.tokens = []
        return out

    def pose(self, what: str) -> np.ndarray:
        t = [self.number(f"{what} position") for _ in range(3)]
        q = np.array([self.number(f"{what} orientation") for _ in range(4)])
        norm = float(np.linalg.norm(q))
        if norm < 1e-9:
            raise self.error(f"{what} orientation: cannot normalize the quaternion {q.tolist()}")
        T = np.eye(4)
        T[:3, :3] = rotation_from_quaternion(q / norm)
        T[:3, 3] = t
        return T


def _new_layout(lines: list[str]) -> bool:
    for i, line in enumerate(lines[1:], start=1):
        if line.startswith("*"):
            nxt = lines[i + 1].strip() if i + 1 < len(lines) else ""
            return " " in nxt
    return True


def _shape(rd: _Reader, cone: str) -> tuple[str, tuple[float, ...], trimesh.Trimesh | None]:
    kind = rd.token("a shape type")
    if kind == "box":
        dims = tuple(rd.number("box size") for _ in range(3))
    elif kind == "sphere":
        dims = (rd.number("sphere radius"),)
    elif kind in ("cylinder", "cone"):
        dims = (rd.number(f"{kind} radius"), rd.number(f"{kind} length"))
    elif kind == "mesh":
        nv, nt = rd.count("mesh vertex count"), rd.count("mesh triangle count")
        v = np.array([[rd.number("mesh vertex") for _ in range(3)] for _ in range(nv)]).reshape(nv, 3)
        f = np.array([[rd.count("mesh triangle index") for _ in range(3)] for _ in range(nt)], dtype=np.int64)
        if nt == 0 or f.size and f.max() >= nv:
            raise rd.error("mesh: triangle indices must refer to its vertices (and it needs at least one)")
        return "mesh", (1.0, 1.0, 1.0), trimesh.Trimesh(v, f.reshape(nt, 3), process=False)
    elif kind == "plane":
        raise rd.error("shape 'plane' (an infinite half-space) is not supported; use a large box")
    else:
        raise rd.error(f"unknown shape {kind!r} (expected box, sphere, cylinder, cone or mesh)")
    if any(d <= 0 for d in dims):
        raise rd.error(f"{kind}: sizes must be > 0, got {list(dims)}")
    if kind == "cone":
        r, h = dims
        if cone == "cylinder":
            return "cylinder", dims, None
        m = trimesh.creation.cone(radius=r, height=h, sections=32)
        m.apply_translation([0.0, 0.0, -h / 2.0])  # trimesh puts the base at z = 0; MoveIt centres the cone
        return "mesh", (1.0, 1.0, 1.0), m
    return kind, dims, None


def scene_from_moveit(text: str, robot: Robot | str, *, name: str | None = None, source=None,
                      cone: str = "mesh") -> Scene:
    """Parse MoveIt ``.scene`` text into a :class:`Scene` for ``robot`` (a Robot or a robot name).

    Objects with one shape keep their name; the shapes of multi-shape objects become
    ``NAME.1``, ``NAME.2``, …. ``cone``: ``"mesh"`` (exact) or ``"cylinder"`` (the enclosing cylinder).
    """
    if cone not in ("mesh", "cylinder"):
        raise ValueError(f"cone: expected 'mesh' or 'cylinder', got {cone!r}")
    if isinstance(robot, str):
        robot = load_robot(robot)
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise InputError(source, "line 1", "expected the scene name on the first line")
    new = _new_layout(lines)
    rd = _Reader(text, source)
    rd.row = 1
    scene_name = name or lines[0].strip()
    obstacles: list[Obstacle] = []
    while True:
        marker = rd.token("'*' (an object) or '.' (the end)")
        if marker == ".":
            break
        if not marker.startswith("*"):
            raise rd.error(f"unknown marker {marker!r} (expected '*' or '.')")
        obj_name = (marker[1:] + " " + rd.rest_of_line()).strip()
        if not obj_name:
            raise rd.error("object without a name")
        obj_pose = rd.pose(f"object {obj_name!r}") if new else np.eye(4)
        shapes = []
        for _ in range(rd.count(f"object {obj_name!r} shape count")):
            kind, dims, mesh = _shape(rd, cone)
            pose = obj_pose @ rd.pose(f"object {obj_name!r} shape")
            for _ in range(4):
                rd.number("colour")
            shapes.append((kind, dims, mesh, pose))
        if new:
            for _ in range(rd.count(f"object {obj_name!r} subframe count")):
                rd.token("subframe name")
                rd.pose("subframe")
        for k, (kind, dims, mesh, pose) in enumerate(shapes, start=1):
            label = obj_name if len(shapes) == 1 else f"{obj_name}.{k}"
            if any(o.name == label for o in obstacles):
                raise rd.error(f"duplicate object name {label!r}")
            obstacles.append(Obstacle(label, kind, dims, pose[:3, 3].copy(), quaternion_from_rotation(pose[:3, :3]),
                                      mesh))
    return Scene(scene_name, robot, tuple(obstacles), (), None, f"imported from MoveIt scene {source or ''}".strip())


def load_moveit_scene(path: str | Path, robot: Robot | str, *, cone: str = "mesh") -> Scene:
    """Read a MoveIt ``.scene`` file (see :func:`scene_from_moveit`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(p, None, f"cannot read the file: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise InputError(p, None, "not a MoveIt .scene file: not UTF-8 text") from None
    return scene_from_moveit(text, robot, source=p, cone=cone)


def _num(x: float) -> str:
    return repr(float(x))


def _pose_lines(position, quaternion) -> list[str]:
    return [" ".join(_num(v) for v in position), " ".join(_num(v) for v in quaternion)]


def moveit_from_scene(scene: Scene) -> str:
    """MoveIt ``.scene`` text (new layout) of a scene's obstacles, full float precision.

    Point-cloud obstacles are refused (InputError naming the obstacle): a ``.scene`` file holds
    primitives and meshes, and thousands of voxel boxes would be no use to MoveIt, which takes a
    depth sensor's points into its own octomap instead.
    """
    for name, cloud in getattr(scene, "clouds", {}).items():
        raise InputError(scene.path or scene.name, "obstacles", f"obstacle {name!r} is a point cloud ({cloud.file}): "
                         "MoveIt .scene files hold primitives and meshes only; give MoveIt the points through its "
                         "octomap (a PointCloud2 or octomap message) and export the other obstacles from a scene "
                         "without the cloud")
    out = [scene.name]
    for ob in scene.obstacles:
        out.append(f"* {ob.name}")
        out += _pose_lines(ob.position, ob.orientation)  # object pose = the obstacle's pose
        if ob.shape == "capsule":
            r, h = ob.dims
            parts = [("cylinder", f"{_num(r)} {_num(h)}", 0.0), ("sphere", _num(r), h / 2), ("sphere", _num(r), -h / 2)]
            out.append(str(len(parts)))
            for kind, dims, z in parts:
                out += [kind, dims, *_pose_lines([0.0, 0.0, z], [0.0, 0.0, 0.0, 1.0]), "0 0 0 0"]
        else:
            out.append("1")
            if ob.shape == "mesh":
                v, f = ob.mesh.vertices, ob.mesh.faces
                out += ["mesh", f"{len(v)} {len(f)}"]
                out += [" ".join(_num(c) for c in row) for row in v]
                out += [" ".join(str(int(i)) for i in row) for row in f]
            else:
                out += [ob.shape, " ".join(_num(d) for d in ob.dims)]
            out += [*_pose_lines([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]), "0 0 0 0"]
        out.append("0")  # no subframes
    out.append(".")
    return "\n".join(out) + "\n"
