"""trunkplan.formats imports its modules on first use: writing a plan document or hashing a robot
imports no pydantic (nor yaml); every public name and the old schema names still import, and
validating a document imports the schemas it needs."""

import json
import subprocess
import sys

import trunkplan.formats as formats

LIGHT = """
import json, sys
import trunkplan.formats as f
from trunkplan.formats import PlanResult, PlanStatus, SceneRef, Waypoint, robot_hash, robot_to_mapping
from trunkplan.kinematics import Robot, SectionSpec
robot = Robot("r", (SectionSpec("a", 0.1, 0.2, 5.0, 0.01, 0.0),))
doc = PlanResult(PlanStatus.SUCCESS, "", "goal", "RRTConnect", robot, [0.2], [Waypoint(0.0, None,
                 [{"s": 0.2, "kappa": 0.0, "phi": 0.0}])], scene=SceneRef("s", 1, "0" * 64)).to_json()
light = sorted(m for m in ("pydantic", "pydantic_core", "yaml") if m in sys.modules)
back = f.plan_from_dict(json.loads(doc))
print(json.dumps({"light": light, "hash": robot_hash(robot), "back_hash": back.robot_hash,
                  "heavy": sorted(m for m in sys.modules if m.startswith("trunkplan.formats._"))}))
"""


def test_writing_a_plan_imports_no_pydantic_and_reading_it_validates():
    out = subprocess.run([sys.executable, "-c", LIGHT], capture_output=True, text=True, check=True, timeout=120)
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    assert doc["light"] == []  # before plan_from_dict
    assert doc["hash"] == doc["back_hash"]  # the document read back (validated) is the same robot
    assert doc["heavy"] == ["trunkplan.formats._plan_schema", "trunkplan.formats._robot_schema",
                            "trunkplan.formats._scene_schema"]


def test_every_public_name_and_the_old_schema_names_import():
    for name in formats.__all__:
        assert getattr(formats, name) is not None, name
    assert set(formats.__all__) <= set(dir(formats))
    from trunkplan.formats.common import Finite, Strict, validate
    from trunkplan.formats.plan import PlanFile, WaypointFile
    from trunkplan.formats.robot import RobotFile, SectionFile
    from trunkplan.formats.scene import GoalFile, ObstacleFile, QueryFile, SceneFile, SectionState

    for model in (PlanFile, WaypointFile, RobotFile, SectionFile, GoalFile, ObstacleFile, QueryFile, SceneFile,
                  SectionState):
        assert issubclass(model, Strict)
    assert validate(SectionState, {"s": 0.1, "kappa": 1}, "x").kappa == 1.0
    assert Finite is not None
    assert formats.scene.SceneFile is SceneFile and formats.common.Strict is Strict
