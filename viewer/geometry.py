"""What the viewer and the renderer draw, as plain arrays: trunk tubes, boundaries, skeleton, obstacles.

Everything here is computed from :mod:`kinematics` (forward kinematics of the constant-curvature
arcs, evaluated exactly at each sample, frames included) and the scene's obstacle meshes, so
both front ends draw the same geometry. World frame = the robot's base frame (ARCHITECTURE.md §2).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from trunkplan.kinematics import (
    Robot,
    Section,
    check_sections,
    frames_from_sections,
    rotations_from_sections,
    tips_from_sections,
)

#: Distinct section colours, base first (RGB 0–255): blue, green, purple, cyan, brown, olive. None
#: of them is near the red, yellow and orange that mark collisions, limit violations and goals.
SECTION_COLORS = ((31, 119, 180), (44, 160, 44), (148, 103, 189), (23, 190, 207), (140, 86, 75), (188, 189, 34))
#: Colour of a section in contact with an obstacle or with the trunk itself.
COLLISION_COLOR = (214, 39, 40)
#: Colour of a section outside its s / κ limits.
LIMIT_COLOR = (255, 215, 0)
#: Obstacles.
OBSTACLE_COLOR = (150, 150, 160)
#: Tip goal markers.
GOAL_COLOR = (255, 127, 14)


def section_color(i: int) -> tuple[int, int, int]:
    """Colour of 0-based section ``i`` (RGB 0–255)."""
    return SECTION_COLORS[i % len(SECTION_COLORS)]


def as_section_array(sections) -> np.ndarray:
    """Sections as an (n, 3) array of (s, kappa, phi) from Sections, mappings or triples."""
    rows = []
    for sec in sections:
        if isinstance(sec, dict):
            rows.append((sec["s"], sec["kappa"], sec.get("phi", 0.0)))
        else:
            rows.append(tuple(sec)[:3])
    return np.asarray(rows, dtype=float).reshape(-1, 3)


@dataclass(frozen=True)
class SectionCurve:
    """Backbone samples of one section with their frames (world frame).

    points : ndarray, shape (m, 3) — from the section's base to its end (dead piece included) [m]
    frames : ndarray, shape (m, 3, 3) — rotation at each point; column 2 is the tangent
    radius : float — tube radius [m]
    """

    points: np.ndarray
    frames: np.ndarray
    radius: float


@dataclass(frozen=True)
class PostureGeometry:
    """One posture, ready to draw.

    curves : one SectionCurve a section, base first
    boundaries : ndarray, shape (n, 3) — section ends p1 … pn (after the dead pieces) [m]
    bending_ends : ndarray, shape (n, 3) — ends of the bending parts [m]
    tip : ndarray, shape (3,) [m]
    """

    curves: tuple[SectionCurve, ...]
    boundaries: np.ndarray
    bending_ends: np.ndarray
    tip: np.ndarray

    @property
    def skeleton(self) -> np.ndarray:
        """The rigid-link skeleton of §IV: base, p1 … pn, shape (n + 1, 3)."""
        return np.vstack([np.zeros(3), self.boundaries])

    @property
    def backbone(self) -> np.ndarray:
        """All backbone points base to tip, shape (N, 3)."""
        return np.vstack([self.curves[0].points[:1]] + [c.points[1:] for c in self.curves])


def posture_geometry(robot: Robot, sections, samples: int = 24) -> PostureGeometry:
    """Sample every section of a posture along its arc, with exact frames.

    Parameters
    ----------
    robot : kinematics.Robot — dead lengths and tube radii
    sections : sequence of Section / mappings / triples, or ndarray (n, 3) of (s, kappa, phi)
    samples : int — points along each bending part (its base included, >= 2)
    """
    arr = as_section_array(sections)
    n = robot.n
    if arr.shape != (n, 3):
        raise ValueError(f"sections: expected {n} (s, kappa, phi) triples for robot {robot.name!r}, got {len(arr)}")
    if samples < 2:
        raise ValueError(f"samples: expected >= 2, got {samples}")
    s, kappa, phi = arr.T
    dead = robot.dead_lengths
    ends = frames_from_sections(s, kappa, phi, dead)  # (n, 4, 4) base2boundary
    f = np.linspace(0.0, 1.0, samples)
    curves = []
    bending_ends = np.empty((n, 3))
    base = np.eye(4)
    for i in range(n):
        local_p = tips_from_sections(s[i] * f, kappa[i], phi[i])  # (m, 3)
        local_R = rotations_from_sections(s[i] * f, kappa[i], phi[i])  # (m, 3, 3)
        R0, p0 = base[:3, :3], base[:3, 3]
        pts = p0 + local_p @ R0.T
        frames = R0 @ local_R
        bending_ends[i] = pts[-1]
        if dead[i] > 0:  # the dead piece: straight along the end tangent
            pts = np.vstack([pts, ends[i, :3, 3]])
            frames = np.concatenate([frames, frames[-1:]], axis=0)
        curves.append(SectionCurve(pts, frames, float(robot.sections[i].radius)))
        base = ends[i]
    boundaries = ends[:, :3, 3].copy()
    return PostureGeometry(tuple(curves), boundaries, bending_ends, boundaries[-1].copy())


def tube_mesh(curve: SectionCurve, around: int = 16, caps: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """A closed tube of ``curve.radius`` around the curve: vertices (m·around [+2], 3), faces (F, 3).

    Rings are built in each sample's own frame, so the tube follows the arc exactly and never
    twists (the frames have no twist by the convention of ARCHITECTURE.md §2).
    """
    m = len(curve.points)
    a = np.linspace(0.0, 2.0 * np.pi, around, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=-1) * curve.radius  # (k, 3) local
    verts = curve.points[:, None, :] + np.einsum("mij,kj->mki", curve.frames, ring)  # (m, k, 3)
    verts = verts.reshape(-1, 3)
    i, j = np.meshgrid(np.arange(m - 1), np.arange(around), indexing="ij")
    a0 = i * around + j
    a1 = i * around + (j + 1) % around
    b0, b1 = a0 + around, a1 + around
    faces = np.concatenate([np.stack([a0, a1, b1], -1).reshape(-1, 3), np.stack([a0, b1, b0], -1).reshape(-1, 3)])
    if caps:
        c0, c1 = len(verts), len(verts) + 1
        verts = np.vstack([verts, curve.points[0], curve.points[-1]])
        k = np.arange(around)
        first = np.stack([np.full(around, c0), (k + 1) % around, k], -1)
        last = np.stack([np.full(around, c1), (m - 1) * around + k, (m - 1) * around + (k + 1) % around], -1)
        faces = np.concatenate([faces, first, last])
    return verts, faces.astype(np.int64)


#: Boxes drawn at most for one point cloud [-]: its voxels are merged onto a coarser grid.
CLOUD_BOXES = 3000


@dataclass(frozen=True)
class CloudPreview:
    """How a point cloud is drawn: boxes on a grid coarse enough for at most CLOUD_BOXES of them,
    each containing the cloud's voxels there (never smaller than the collision model)."""

    name: str
    cell: float
    centres: np.ndarray

    def world_mesh(self):
        import trimesh

        box = trimesh.creation.box(extents=[self.cell] * 3)
        k = len(self.centres)
        v = (np.asarray(box.vertices)[None] + self.centres[:, None, :]).reshape(-1, 3)
        f = (np.asarray(box.faces)[None] + 8 * np.arange(k)[:, None, None]).reshape(-1, 3)
        return trimesh.Trimesh(v, f, process=False)


def drawable_obstacles(obstacles: Sequence) -> list:
    """The obstacles as drawn: the octree chunks of each point cloud become one :class:`CloudPreview`."""
    out, clouds = [], {}
    for ob in obstacles:
        if getattr(ob, "shape", "") == "octree":
            clouds.setdefault(getattr(ob, "cloud", "") or ob.name, []).append(ob)
        else:
            out.append(ob)
    for name, chunks in clouds.items():
        cen = np.vstack([c.voxel_centres() for c in chunks])
        cell = chunks[0].resolution
        while True:
            keys = np.unique(np.floor(cen / cell).astype(np.int64), axis=0)
            if len(keys) <= CLOUD_BOXES:
                break
            cell *= 2.0
        out.append(CloudPreview(name, cell, (keys + 0.5) * cell))
    return out


def obstacle_meshes(obstacles: Sequence) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, vertices (V, 3), faces (F, 3)) of each obstacle in the world frame (a point cloud: one
    mesh of boxes, :func:`drawable_obstacles`)."""
    out = []
    for ob in drawable_obstacles(obstacles):
        m = ob.world_mesh()
        out.append((ob.name, np.asarray(m.vertices, dtype=float), np.asarray(m.faces, dtype=np.int64)))
    return out


def scene_bounds(obstacles: Sequence, postures: Sequence[PostureGeometry] = (), extra=()) -> tuple[np.ndarray,
                                                                                                     np.ndarray]:
    """Axis-aligned box (lo, hi), each shape (3,), around obstacles, postures (tubes) and extra points."""
    pts = [np.zeros((1, 3))]
    for ob in drawable_obstacles(obstacles):
        pts.append(np.asarray(ob.world_mesh().bounds, dtype=float))
    for g in postures:
        for c in g.curves:
            pts.append(c.points - c.radius)
            pts.append(c.points + c.radius)
    extra = np.asarray(extra, dtype=float).reshape(-1, 3) if len(extra) else np.zeros((0, 3))
    pts.append(extra)
    allp = np.vstack(pts)
    return allp.min(axis=0), allp.max(axis=0)


def straight_posture(robot: Robot) -> tuple[Section, ...]:
    """Every section straight at the middle of its length range: a neutral posture to start from."""
    return tuple(Section(0.5 * (sec.s_min + sec.s_max), 0.0, 0.0) for sec in robot.sections)


def section_violations(robot: Robot, sections) -> list[bool]:
    """Per section: True when outside its s / κ limits (:func:`kinematics.check_sections`)."""
    return [not ok for ok in check_sections(robot, as_section_array(sections)).within_limits]
