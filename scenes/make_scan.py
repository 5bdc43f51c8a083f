"""Synthetic depth scan of a shipped scene: ray-cast its obstacles from a camera into a point cloud.

``python scenes/make_scan.py`` writes ``scenes/clouds/shelf-scan.npy``: the cluttered-shelf scene
(its boxes, cylinders, capsule, sphere and boulder mesh, tessellated by trimesh) seen by a pinhole
depth camera behind and above the trunk base, as an (N, 3) float32 array of points in the scene
frame [m]. Each pixel's ray is cast against the triangles (first hit only); the measured range gets
Gaussian noise (σ = NOISE, a structured-light sensor at about 1 m), rays that hit nothing
are dropped, as a real sensor reports no depth there. The camera, image size and seed are fixed,
so the output is reproducible.

Options: ``--scene PATH``, ``--out PATH`` (.npy, .ply or .pcd), ``--width``/``--height`` [px],
``--noise`` [m], ``--seed``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent
OUT = HERE / "clouds" / "shelf-scan.npy"

#: Camera: position [m], the point it looks at [m], vertical field of view [deg].
CAMERA = np.array([-0.35, -0.15, 1.35])
TARGET = np.array([0.50, 0.0, 0.65])
FOV_DEG = 58.0
WIDTH, HEIGHT = 640, 480
NOISE = 0.002


def camera_rays(position, target, width: int, height: int, fov_deg: float):
    """Unit ray directions (H·W, 3) of a pinhole camera at ``position`` looking at ``target``."""
    forward = target - position
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right)
    up = np.cross(right, forward)
    f = 0.5 * height / np.tan(np.radians(fov_deg) / 2.0)
    u = np.arange(width) - (width - 1) / 2.0
    v = np.arange(height) - (height - 1) / 2.0
    uu, vv = np.meshgrid(u, v)
    d = f * forward + uu.reshape(-1, 1) * right - vv.reshape(-1, 1) * up
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _first_hits(origin, dirs, tri):
    """Range of each ray's first triangle hit (inf for none): Möller–Trumbore, compiled with numba.

    trimesh's own ray queries need embree to be fast; without it 10^5 rays take minutes, so
    the few lines of the standard test are compiled here instead.
    """
    import numba

    @numba.njit(cache=False, parallel=False)
    def kernel(o, D, T):
        out = np.full(D.shape[0], np.inf)
        for i in range(D.shape[0]):
            dx, dy, dz = D[i, 0], D[i, 1], D[i, 2]
            best = np.inf
            for t in range(T.shape[0]):
                ax, ay, az = T[t, 0, 0], T[t, 0, 1], T[t, 0, 2]
                e1x, e1y, e1z = T[t, 1, 0] - ax, T[t, 1, 1] - ay, T[t, 1, 2] - az
                e2x, e2y, e2z = T[t, 2, 0] - ax, T[t, 2, 1] - ay, T[t, 2, 2] - az
                px, py, pz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
                det = e1x * px + e1y * py + e1z * pz
                if abs(det) < 1e-14:
                    continue
                inv = 1.0 / det
                sx, sy, sz = o[0] - ax, o[1] - ay, o[2] - az
                u = (sx * px + sy * py + sz * pz) * inv
                if u < 0.0 or u > 1.0:
                    continue
                qx, qy, qz = sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x
                v = (dx * qx + dy * qy + dz * qz) * inv
                if v < 0.0 or u + v > 1.0:
                    continue
                r = (e2x * qx + e2y * qy + e2z * qz) * inv
                if 1e-9 < r < best:
                    best = r
            out[i] = best
        return out

    return kernel(np.ascontiguousarray(origin, dtype=np.float64), np.ascontiguousarray(dirs, dtype=np.float64),
                  np.ascontiguousarray(tri, dtype=np.float64))


def scan(mesh: trimesh.Trimesh, position, target, width: int, height: int, fov_deg: float, noise: float,
         seed: int) -> np.ndarray:
    """Points (N, 3) where the camera's rays first hit ``mesh``, with range noise ``noise`` [m]."""
    position = np.asarray(position, dtype=float)
    dirs = camera_rays(position, np.asarray(target, float), width, height, fov_deg)
    ranges = _first_hits(position, dirs, mesh.triangles)
    hit = np.isfinite(ranges)
    ranges = ranges[hit] + np.random.default_rng(seed).normal(0.0, noise, int(hit.sum()))
    return position + dirs[hit] * ranges[:, None]


def scene_mesh(path: Path) -> trimesh.Trimesh:
    from trunkplan.planner.scene import load_scene

    scene = load_scene(path)
    return trimesh.util.concatenate([ob.world_mesh() for ob in scene.obstacles])


def write_points(points: np.ndarray, out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    pts = np.ascontiguousarray(points, dtype=np.float32)
    if out.suffix == ".npy":
        np.save(out, pts)
    elif out.suffix == ".ply":
        trimesh.PointCloud(pts).export(out)
    elif out.suffix == ".pcd":
        header = (f"# .PCD v0.7 - trunkplan make_scan\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
                  f"COUNT 1 1 1\nWIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\nDATA binary\n")
        out.write_bytes(header.encode("ascii") + pts.astype("<f4").tobytes())
    else:
        raise SystemExit(f"--out: expected a .npy, .ply or .pcd path, got {out.name}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", type=Path, default=HERE / "cluttered-shelf.yaml")
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--width", type=int, default=WIDTH)
    p.add_argument("--height", type=int, default=HEIGHT)
    p.add_argument("--noise", type=float, default=NOISE)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    pts = scan(scene_mesh(args.scene), CAMERA, TARGET, args.width, args.height, FOV_DEG, args.noise, args.seed)
    write_points(pts, args.out)
    print(f"{len(pts)} points -> {args.out} ({args.out.stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
