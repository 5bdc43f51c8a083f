"""Shared test helpers for the planner tests: small real scenes and independent trajectory checks."""

from __future__ import annotations

import numpy as np
from trunkplan.formats import load_robot
from trunkplan.kinematics import Section, forward
from trunkplan.planner.scene import Obstacle, Query, Scene

STRAIGHT = (Section(0.38, 0.0, 0.0), Section(0.33, 0.0, 0.0), Section(0.31, 0.0, 0.0))


def sphere(name: str, center, radius: float) -> Obstacle:
    return Obstacle(name, "sphere", (radius,), np.asarray(center, dtype=float), np.array([0.0, 0.0, 0.0, 1.0]))


def box(name: str, center, size) -> Obstacle:
    return Obstacle(name, "box", tuple(size), np.asarray(center, dtype=float), np.array([0.0, 0.0, 0.0, 1.0]))


def octarm_scene(*obstacles: Obstacle, robot: str = "octarm-vi") -> Scene:
    return Scene("test", load_robot(robot), tuple(obstacles))


def query(mode: str, goal, start=STRAIGHT, links=None, planner="RRTConnect", time_limit=2.0, seed=3) -> Query:
    return Query("q", mode, goal, links, start, planner, time_limit, seed)


def sections_of(result) -> list[tuple[Section, ...]]:
    return [tuple(Section(**sec) for sec in w.sections) for w in result.trajectory]


def backbone_of(robot, sections, per: int = 12) -> np.ndarray:
    return forward(sections, robot.dead_lengths, points_per_section=per).backbone


def max_backbone_step(robot, result) -> float:
    """Largest displacement of any backbone point between consecutive waypoints [m] (independent FK)."""
    pts = np.array([backbone_of(robot, secs) for secs in sections_of(result)])
    if len(pts) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=-1).max())


def cloud_clearances(points: np.ndarray, caps) -> np.ndarray:
    """Exact clearance of each posture's capsules to a point set, (B,) [m]: what the dense oracle
    :func:`planner.pointcloud.point_capsule_clearance` gives, found through a k-d tree.

    For a capsule's segment (mid point m, half length h), let d be the distance from m to its
    nearest point p*. A point p with |p − m| > d + h is farther from the segment than p* is
    (|p, segment| ≥ |p − m| − h > d ≥ |p*, segment|), so the points within that ball hold the minimum.
    """
    from scipy.spatial import cKDTree
    from trunkplan.planner.pointcloud import point_capsule_clearance

    pts = np.asarray(points, dtype=np.float64)
    tree = cKDTree(pts)
    B, C = caps.radius.shape
    start, end, r = caps.start.reshape(-1, 3), caps.end.reshape(-1, 3), caps.radius.reshape(-1)
    mid = 0.5 * (start + end)
    half = 0.5 * np.linalg.norm(end - start, axis=1)
    nearest, _ = tree.query(mid)
    balls = tree.query_ball_point(mid, (nearest + half) * (1 + 1e-9) + 1e-12)
    out = np.array([point_capsule_clearance(pts[idx], start[k][None], end[k][None], r[k][None])[0]
                    for k, idx in enumerate(balls)])
    return out.reshape(B, C).min(axis=1)
