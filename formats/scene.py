"""Scene files (``trunkplan-scene/1``, ARCHITECTURE.md §4): the schema, its validation and the scene's content hash.

This module says what a valid scene document is; :mod:`trunkplan.planner.scene` builds the
planner's :class:`~trunkplan.planner.scene.Scene` from the validated document (meshes, collision
geometry, the robot's own checks on queries).

**Content hash.** :func:`scene_hash` is the SHA-256 hex of the canonical JSON (sorted keys, no
whitespace, floats as Python's repr) of the *normalized* scene: the validated document with
every default filled in, an inline robot replaced by its normalized definition, and each mesh
or point-cloud obstacle carrying ``file_sha256``, the SHA-256 of its file's bytes. Re-ordering keys or
writing ``1`` for ``1.0`` leaves it unchanged; any changed number, name or file byte changes it.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .common import read_yaml, sha256_hex
from .errors import InputError
from .robot import robot_definition, robot_from_mapping

if TYPE_CHECKING:
    from ._scene_schema import QueryFile, SceneFile

SCENE_FORMAT = "trunkplan-scene/1"
SHAPES = ("box", "sphere", "cylinder", "capsule", "mesh", "pointcloud")
MODES = ("posture", "self_motion", "goal", "follow", "live")
DEFAULT_TOLERANCE = 1e-3  # [m] tip goal tolerance when a query gives none
DEFAULT_TIME_LIMIT = 2.0  # [s]
#: A scene read from a file has revision 1 (stored revisions come with a durable scene store).
FILE_REVISION = 1
MAX_OBSTACLES = 256  #: obstacles of one scene
MAX_MESHES = 32  #: mesh obstacles of one scene (each mesh is bounded by planner.scene.MAX_FACES triangles)
MAX_QUERIES = 64  #: queries of one scene
MAX_PATH_POINTS = 10000  #: points of one path goal
MAX_TIME_LIMIT = 300.0  #: [s] a query's time_limit (the service has its own, lower maximum)
MAX_TOLERANCE = 1.0  #: [m]

_REQUIRED = {"box": ("size",), "sphere": ("radius",), "cylinder": ("radius", "length"),
             "capsule": ("radius", "length"), "mesh": ("file",), "pointcloud": ("file", "resolution")}
_OPTIONAL = {"mesh": ("scale",)}
_SIZE_FIELDS = ("size", "radius", "length", "file", "scale", "resolution")

# --- point-cloud obstacles (issue 14 §3) ------------------------------------------------------
#: Voxel size bounds of a ``pointcloud`` obstacle [m]: finer than 2 mm is below any depth
#: sensor's noise (and makes huge octrees), coarser than 0.5 m is no longer a model of the scan.
CLOUD_RESOLUTION = (0.002, 0.5)
CLOUD_SUFFIXES = (".npy", ".ply", ".pcd")


# --- tip direction goals (issue 14 §1) ----------------------------------------------------------
#: A direction must be a unit vector within this (then it is normalized); anything further off
#: is rejected, as it is most likely a point given where a direction was meant [-].
DIRECTION_UNIT_TOL = 1e-3
DEFAULT_ANGLE_TOLERANCE = 0.05  # [rad]


GOALS_OF_MODE = {"posture": ("tip",), "goal": ("tip",), "follow": ("path",),
                 "self_motion": ("redundancy", "section_end")}


# -- live mode (README "Live mode"): hold the tip or work towards a tip while obstacles move --------
#: Fastest scripted obstacle [m/s]: beyond it no trunk (actuators at ~0.1 m/s) can get out of the way.
MAX_OBSTACLE_SPEED = 2.0
#: Tip tolerance of ``hold: tip`` when a live query gives none [m].
DEFAULT_LIVE_TOLERANCE = 0.005

#: the schema's names, importable from here as before (PEP 562): importing this module does not import pydantic
_SCHEMA_NAMES = frozenset({"ObstacleFile", "SectionState", "StartFile", "RedundancyFile", "SectionEndFile", "GoalFile",
                           "ExpectFile", "MovingFile", "QueryFile", "SceneFile"})


def __getattr__(name: str):
    if name in _SCHEMA_NAMES:
        from . import _scene_schema

        return getattr(_scene_schema, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")



def parse_scene(data: Any, source: str | Path | None = None) -> SceneFile:
    """Validate a parsed ``trunkplan-scene/1`` mapping (an inline robot is validated too). Raises InputError."""
    from ._scene_schema import SceneFile
    from .schema import validate

    fmt = data.get("format") if isinstance(data, Mapping) else None
    if isinstance(fmt, str) and fmt != SCENE_FORMAT and fmt.startswith("trunkplan-"):  # the real cause first
        raise InputError(source, "format", f"expected {SCENE_FORMAT}, got {fmt[:40]!r}: this is not a scene file")
    if fmt is None and isinstance(data, Mapping) and {"trajectory", "robot_hash"} <= data.keys():
        raise InputError(source, "format", f"missing: this is a plan document, not a scene file ({SCENE_FORMAT})")
    model: SceneFile = validate(SceneFile, data, source, "", "scene mapping")
    if isinstance(model.robot, dict):
        robot_from_mapping(model.robot, source, "robot")
    names = {o.name for o in model.obstacles}
    for i, q in enumerate(model.queries):
        for k, m in enumerate(q.moving):
            if m.obstacle not in names:
                known = ", ".join(sorted(names)) or "none"
                raise InputError(source, f"queries[{i}].moving[{k}].obstacle",
                                 f"no obstacle {m.obstacle!r} in the scene (obstacles: {known})")
    return model


def parse_query(data: Any, source: str | Path | None = None) -> QueryFile:
    """One query given on its own (e.g. an HTTP request body); ``name`` defaults to ``request``."""
    if isinstance(data, Mapping) and not isinstance(data, dict):
        data = dict(data)
    if isinstance(data, dict):
        data = {"name": "request", **data}
    from ._scene_schema import QueryFile
    from .schema import validate

    return validate(QueryFile, data, source, "", "query mapping")


def read_scene(path: str | Path) -> SceneFile:
    """Read and validate a scene file (meshes are not opened here). Raises InputError."""
    return parse_scene(read_yaml(path), path)


def normalized_scene(model: SceneFile, mesh_sha256: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The normalized scene mapping hashed by :func:`scene_hash` (see the module docstring)."""
    doc = model.model_dump(mode="json")
    _drop_unset_extensions(doc)
    if isinstance(model.robot, dict):
        doc["robot"] = robot_definition(robot_from_mapping(model.robot))
    for ob in doc["obstacles"]:
        if ob.get("file") is not None:
            digest = (mesh_sha256 or {}).get(ob["file"])
            if digest is None:
                raise InputError(model.name, "obstacles.file", f"no content hash for mesh {ob['file']!r}")
            ob["file_sha256"] = digest
    return doc


def _drop_unset_extensions(doc: dict[str, Any]) -> None:
    """Direction and point-cloud fields are left out when unused (scenes without them hash as before);
    a direction goal's angle_tolerance is filled in."""
    for ob in doc["obstacles"]:
        if ob.get("resolution") is None:
            ob.pop("resolution", None)
    for q in doc["queries"]:
        g = q.get("goal") or {}  # (a query without a goal has nothing to drop)
        for k in ("direction", "angle_tolerance", "orientation"):
            if g.get(k) is None:
                g.pop(k, None)
        if "direction" in g:
            g.setdefault("angle_tolerance", DEFAULT_ANGLE_TOLERANCE)


def scene_hash(model: SceneFile, mesh_sha256: Mapping[str, str] | None = None) -> str:
    """SHA-256 hex of the normalized scene's canonical JSON; ``mesh_sha256``: mesh file (as written) -> SHA-256."""
    return sha256_hex(normalized_scene(model, mesh_sha256))
