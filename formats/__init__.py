"""trunkplan's file formats (ARCHITECTURE.md §4): robot files, scene files, plan documents, posture lists.

One schema each (pydantic), the same strictness for every reader (unknown keys are errors), and
one error type, :class:`InputError` (``source``, ``field``, ``problem``). Imports
:mod:`trunkplan.kinematics` only; planner, hardware, service, viewer and cli read files through here.

Names are imported on first use (PEP 562): a process imports only the modules it uses, and
pydantic with the schemas (``schema``, ``_robot_schema``, ``_scene_schema``, ``_plan_schema``)
only when it validates a document.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .common import canonical_json, parse_json, parse_yaml, read_json, read_text, read_yaml, sha256_hex
    from .errors import InputError
    from .plan import (
        METRICS,
        PlanDocument,
        PlanResult,
        SceneRef,
        Waypoint,
        check_plan_for,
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

_MODULE_OF = {
    "canonical_json": "common",
    "parse_json": "common",
    "parse_yaml": "common",
    "read_json": "common",
    "read_text": "common",
    "read_yaml": "common",
    "sha256_hex": "common",
    "InputError": "errors",
    "METRICS": "plan",
    "PlanDocument": "plan",
    "PlanResult": "plan",
    "SceneRef": "plan",
    "Waypoint": "plan",
    "check_plan_for": "plan",
    "load_plan": "plan",
    "plan_from_dict": "plan",
    "redundancy_dict": "plan",
    "waypoints_from_list": "plan",
    "posture_from_json": "posture",
    "postures_from_json": "posture",
    "read_posture_text": "posture",
    "ROBOT_FORMAT": "robot",
    "load_robot": "robot",
    "robot_definition": "robot",
    "robot_file": "robot",
    "robot_from_mapping": "robot",
    "robot_hash": "robot",
    "robot_label": "robot",
    "robot_names": "robot",
    "robot_to_mapping": "robot",
    "short_hash": "robot",
    "FILE_REVISION": "scene",
    "SCENE_FORMAT": "scene",
    "QueryFile": "scene",
    "SceneFile": "scene",
    "normalized_scene": "scene",
    "parse_query": "scene",
    "parse_scene": "scene",
    "read_scene": "scene",
    "scene_hash": "scene",
    "PlanStatus": "status",
}


#: the submodules, as attributes of the package as before (``trunkplan.formats.scene``)
_SUBMODULES = frozenset({"common", "errors", "plan", "posture", "robot", "scene", "schema", "status"})


def __getattr__(name: str):
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE_OF))


__all__ = [
    "FILE_REVISION", "METRICS", "ROBOT_FORMAT", "SCENE_FORMAT", "InputError", "PlanDocument", "PlanResult",
    "PlanStatus", "QueryFile", "SceneFile", "SceneRef", "Waypoint", "canonical_json", "check_plan_for", "load_plan",
    "load_robot",
    "normalized_scene", "parse_json", "parse_query", "parse_scene", "parse_yaml", "plan_from_dict",
    "posture_from_json", "postures_from_json", "read_json", "read_posture_text", "read_text", "read_scene", "read_yaml",
    "redundancy_dict", "robot_definition", "robot_file", "robot_from_mapping", "robot_hash", "robot_label",
    "robot_names", "robot_to_mapping", "scene_hash", "sha256_hex", "short_hash", "waypoints_from_list",
]
