"""Generate the mesh obstacles of the shipped scenes (run from anywhere: ``python scenes/make_meshes.py``).

The meshes are made with trimesh.creation from fixed parameters and a fixed seed, so the
output is reproducible; every file format trimesh reads is represented (STL, OBJ, PLY, GLB).
Sizes are in metres, each mesh centred on its own origin.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import trimesh

OUT = Path(__file__).resolve().parent / "meshes"


def ring() -> trimesh.Trimesh:
    """A torus with a 0.11 m hole radius: the insertion ring (axis along local z)."""
    return trimesh.creation.torus(major_radius=0.14, minor_radius=0.03, major_sections=48, minor_sections=16)


def rock(seed: int = 7, radius: float = 0.1) -> trimesh.Trimesh:
    """A lumpy, watertight boulder: an icosphere with smooth radial noise (star-shaped, so it stays manifold)."""
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    rng = np.random.default_rng(seed)
    dirs = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    bumps = sum(a * np.cos(dirs @ rng.normal(size=3) * f + p)
                for a, f, p in zip([0.12, 0.07, 0.04], [2.0, 3.5, 6.0], rng.uniform(0, 6.28, 3), strict=True))
    m.vertices = dirs * radius * (1.0 + bumps)[:, None]
    return m


def pipe() -> trimesh.Trimesh:
    """A pipe section: an annulus (inner radius 0.10 m, wall 0.02 m, 0.4 m long) along local z."""
    return trimesh.creation.annulus(r_min=0.10, r_max=0.12, height=0.4, sections=48)


def boulder() -> trimesh.Trimesh:
    """A flatter boulder for the cluttered shelf, saved as PLY."""
    m = rock(seed=11, radius=0.07)
    m.apply_scale([1.4, 1.0, 0.7])
    return m


MESHES = {"ring.stl": ring, "rock.obj": rock, "pipe.glb": pipe, "boulder.ply": boulder}


def main(argv: list[str] | None = None) -> int:
    OUT.mkdir(exist_ok=True)
    for name, make in MESHES.items():
        mesh = make()
        assert mesh.is_watertight, name  # solids: the checker's inside test relies on it
        mesh.export(OUT / name)
        print(f"{name}: {len(mesh.faces)} faces, extents {np.round(mesh.extents, 3).tolist()}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
