"""Scenes and plans the viewer tests build themselves (independent of the shipped scene files)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from trunkplan.formats import robot_hash, robot_to_mapping
from trunkplan.planner.scene import load_scene
from trunkplan.viewer.operator import Operator

#: A bent octarm-vi posture clear of the obstacles of :func:`write_scene`; its tip goal's solution
#: space has valid, colliding (the ball) and out-of-limit postures.
BENT = np.array([[0.40, 2.5, 3.1], [0.38, 3.0, 0.0], [0.33, 2.0, 1.5]])

SCENE_YAML = """\
format: trunkplan-scene/1
name: view-test
robot: octarm-vi
obstacles:
  - {name: ball, shape: sphere, radius: 0.08, position: [0.0, 0.25, 0.55]}
  - {name: crate, shape: box, size: [0.2, 0.2, 0.2], position: [-0.1, 0.45, 0.1]}
queries:
  - name: hold-tip
    mode: self_motion
    links: fixed
    start:
      sections: [{s: 0.40, kappa: 2.5, phi: 3.1}, {s: 0.38, kappa: 3.0, phi: 0.0}, {s: 0.33, kappa: 2.0, phi: 1.5}]
    goal: {redundancy: {r1: 0.78917, theta1: -0.418, theta2: 1.381}}
  - name: reach
    mode: posture
    goal: {tip: [0.2, 0.1, 0.9], tolerance: 0.002}
"""


def write_scene(folder: Path) -> Path:
    path = Path(folder) / "view-test.yaml"
    path.write_text(SCENE_YAML)
    return path


def scene(folder: Path):
    return load_scene(write_scene(folder))


def self_motion_plan(robot, start=BENT, steps: int = 11, dt: float = 0.1) -> dict:
    """A ARCHITECTURE.md §5 plan made from kinematics: θ1 swept by π/2 with the tip held."""
    op = Operator(robot, start)
    t1, t2 = op.dihedrals
    waypoints = []
    for k, th in enumerate(np.linspace(t1, t1 + math.pi / 2, steps)):
        op.set_redundancy(dihedrals=[th, t2])
        waypoints.append({
            "t": dt * k,
            "tip": op.tip.tolist(),
            "sections": [{"s": s, "kappa": kp, "phi": p} for s, kp, p in op.sections],
            "redundancy": {"r1": op.radii[0], "theta1": float(th), "theta2": float(t2)},
        })
    return {"id": "test", "status": "SUCCESS", "detail": "", "mode": "self_motion", "planner": "none",
            "robot": robot_to_mapping(robot), "robot_hash": robot_hash(robot), "scene": None,
            "links": op.links.tolist(), "trajectory": waypoints,
            "metrics": {"min_clearance": 0.05, "duration": dt * (steps - 1)}}


def write_plan(folder: Path, robot, **kw) -> Path:
    path = Path(folder) / "plan.json"
    path.write_text(json.dumps(self_motion_plan(robot, **kw)))
    return path
