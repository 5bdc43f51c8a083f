"""A demo robot (``demo-trunk``, OctArm-VI-like) and a self-motion trajectory made with kinematics alone.

Used by the streaming benchmark, the README example and the tests, where no planner runs:
the tip stays put while the redundancy angle θ1 swings (the paper's Fig. 1 maneuver) under a
cosine time law slow enough for the actuator speed limit.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from trunkplan.kinematics import ActuatorSpec, Robot, SectionSpec, forward, redundancy_from_endpoints, solve

from .model import OctArmModel

#: The demo robot's name: its limits differ from the shipped ``octarm-vi``, so it has a name of its own.
DEMO_ROBOT = "demo-trunk"


def example_robot(name: str = DEMO_ROBOT, angles_deg=(90.0, 210.0, 330.0)) -> Robot:
    """Three sections with OctArm-VI-like numbers, tapering to the tip (not the shipped ``octarm-vi``)."""
    return Robot(
        name=name,
        sections=(
            SectionSpec("base", 0.30, 0.45, 4.5, 0.055, 0.03),
            SectionSpec("middle", 0.25, 0.40, 6.0, 0.045, 0.02),
            SectionSpec("tip", 0.20, 0.35, 8.0, 0.035, 0.0),
        ),
        actuators=ActuatorSpec(angles_deg=tuple(angles_deg), ring_radius=(0.033, 0.027, 0.021),
                               pressure_kpa=(0.0, 800.0), speed=0.10, acceleration=0.5),
    )


#: A curved start posture of :func:`example_robot`, well inside its limits.
START = ((0.38, 1.2, 0.3), (0.33, 1.8, 2.1), (0.28, 2.5, -1.9))


def self_motion(robot: Robot, start=START, swing: float = 0.5, duration: float = 1.0, waypoints: int = 41,
                back: bool = True) -> list[dict]:
    """Waypoints (ARCHITECTURE.md §5 form) of a tip-fixed swing of θ1 by ``swing`` rad (and back).

    The time law is ``θ1(t) = θ1₀ + swing · sin²(π t / T)`` (one way: ``sin²(π t / 2T)``); ``T`` is
    ``duration`` or longer when the actuator speed limit needs it.
    """
    half = 1.0 if back else 0.5
    fk = forward([dict(s=s, kappa=k, phi=p) for s, k, p in start], robot.dead_lengths)
    links = np.linalg.norm(np.diff(np.vstack([np.zeros(3), fk.boundaries]), axis=0), axis=1)
    red = redundancy_from_endpoints(fk.boundaries)
    u = np.linspace(0.0, 1.0, waypoints)
    postures = []
    hints = [p for _, _, p in start]
    for x in u:
        sol = solve(fk.tip, links, red.r1, red.theta1 + swing * math.sin(half * math.pi * x) ** 2, red.theta2,
                    robot.dead_lengths, robot.limits, hints)
        if not sol.valid:
            raise ValueError(f"self_motion: swing {swing} rad leaves the limits of {robot.name!r}")
        hints = [sec.phi for sec in sol.sections]
        postures.append([[sec.s, sec.kappa, sec.phi] for sec in sol.sections])
    q = np.array(postures)
    lengths = OctArmModel(robot).lengths_from_sections(q)
    # max |dl/dt| = max |dl/du| / T for this time law's derivative; 0.8 keeps 20 % headroom.
    rate = np.max(np.abs(np.diff(lengths, axis=0))) / np.diff(u)[0]
    T = max(duration, rate / (0.8 * robot.actuators.speed))
    return [
        {"t": float(x * T), "tip": fk.tip.tolist(),
         "sections": [{"s": s, "kappa": k, "phi": p} for s, k, p in posture.tolist()]}
        for x, posture in zip(u, q, strict=True)
    ]


def plan_document(robot: Robot, trajectory: list[dict]) -> dict:
    """A plan document (ARCHITECTURE.md §5, with the robot's definition and hash) around ``trajectory``.

    It was not planned in a scene, so its ``scene`` is null.
    """
    from trunkplan.formats import PlanResult, waypoints_from_list

    waypoints = waypoints_from_list(trajectory, "trajectory", n=robot.n)
    return PlanResult("SUCCESS", "made by hardware.demo", "self_motion", "none", robot, trajectory=waypoints,
                      metrics={"duration": trajectory[-1]["t"] - trajectory[0]["t"]}, id="demo-self-motion").to_dict()


def robot_document(robot: Robot) -> dict:
    """The ``trunkplan-robot/1`` mapping (ARCHITECTURE.md §4) of ``robot``, for writing a robot file."""
    from trunkplan.formats import robot_to_mapping

    return robot_to_mapping(robot)


def write_demo(folder, duration: float = 2.0) -> tuple[Path, Path]:
    """Write FOLDER/demo-trunk.yaml and FOLDER/plan-self-motion.json (``trunkplan demo FOLDER``); return both."""
    import json

    import yaml

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    robot = example_robot()
    header = ("# Demo robot written by `trunkplan demo` (OctArm-VI-like numbers, not the shipped\n"
              "# octarm-vi; see the README's \"Files\" section for the format).\n"
              "# No actuators.calibration: hardware ASSUMES its default affine calibration (each section's\n"
              "# actuator length range mapped onto pressure_kpa). Measure one before driving hardware.\n")
    robot_path, plan_path = out / f"{robot.name}.yaml", out / "plan-self-motion.json"
    robot_path.write_text(header + yaml.safe_dump(robot_document(robot), sort_keys=False))
    plan = plan_document(robot, self_motion(robot, swing=0.5, duration=duration, back=False))
    plan_path.write_text(json.dumps(plan, indent=1) + "\n")
    return robot_path, plan_path
