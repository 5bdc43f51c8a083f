"""trunkplan's file formats (ARCHITECTURE.md §4): robot files, scene files, plan documents, posture lists.

One schema each (pydantic), the same strictness for every reader (unknown keys are errors), and
one error type, :class:`InputError` (``source``, ``field``, ``problem``). Imports
:mod:`trunkplan.kinematics` only; planner, hardware, service, viewer and cli read files through here.
"""

from .common import canonical_json, parse_json, parse_yaml, read_json, read_text, read_yaml, sha256_hex
from .errors import InputError
from .plan import (
    METRICS,
    PlanDocument,
    PlanResult,
    SceneRef,
    Waypoint,
    load_plan,
    plan_from_dict,
    redundancy_dict,
    waypoints_from_list,
)
from .posture import posture_from_json, postures_from_json, read_posture_text
from .robot import (
    ROBOT_FORMAT,
    load_robot,
    robot_definition,
    robot_file,
    robot_from_mapping,
    robot_hash,
    robot_label,
    robot_names,
    robot_to_mapping,
    short_hash,
)
from .scene import (
    FILE_REVISION,
    SCENE_FORMAT,
    QueryFile,
    SceneFile,
    normalized_scene,
    parse_query,
    parse_scene,
    read_scene,
    scene_hash,
)
from .status import PlanStatus

__all__ = [
    "FILE_REVISION", "METRICS", "ROBOT_FORMAT", "SCENE_FORMAT", "InputError", "PlanDocument", "PlanResult",
    "PlanStatus", "QueryFile", "SceneFile", "SceneRef", "Waypoint", "canonical_json", "load_plan", "load_robot",
    "normalized_scene", "parse_json", "parse_query", "parse_scene", "parse_yaml", "plan_from_dict",
    "posture_from_json", "postures_from_json", "read_json", "read_posture_text", "read_text", "read_scene", "read_yaml",
    "redundancy_dict", "robot_definition", "robot_file", "robot_from_mapping", "robot_hash", "robot_label",
    "robot_names", "robot_to_mapping", "scene_hash", "sha256_hex", "short_hash", "waypoints_from_list",
]
