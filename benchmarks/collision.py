"""Collision benchmark: validity checks and clearance queries per second for octarm-vi in a 20-obstacle scene.

Run with ``trunkplan bench collision [--quick] [--json] [--out FILE]``. The scene has 19 random
primitives and one 2000-face mesh around the trunk's reach. Measured side by side in one process:

* trunkplan's :class:`planner.collision.TrunkChecker`: ``is_valid`` one posture at a time,
  ``is_valid_many`` in batches, and ``clearance`` (fcl broadphase distance);
* the baseline: a dense backbone point cloud (kinematics.forward) tested against every obstacle's
  triangle mesh with trimesh's proximity queries (signed distance minus the tube radius), with a
  bounding-box pre-filter on the points so the baseline is not needlessly slow.

The verdicts are compared: the tube model is conservative, so a posture the baseline finds in
contact must never be free for trunkplan (up to the tessellation of the baseline's meshes).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from trunkplan.benchmarks.common import out_path, seed, write_results


@dataclass
class Settings:
    seed: int = 1
    postures: int = 20_000  # validity checks timed
    batch: int = 64  # is_valid_many batch size (a motion's interpolated states)
    singles: int = 4_000  # is_valid calls timed one by one
    clearance: int = 1_000  # clearance queries timed
    baseline: int = 60  # postures for the trimesh baseline
    oracle: int = 120  # postures compared with the dense-capsule oracle
    points_per_section: int = 32  # baseline backbone density (spacing ≈ 1.4 cm at s_max)
    repeats: int = 3  # best of this many timings


def bench_scene(seed: int = 1):
    """octarm-vi among 19 random primitives (boxes, spheres, cylinders, capsules) and a torus mesh."""
    import trimesh
    from trunkplan.formats import load_robot
    from trunkplan.planner.scene import Obstacle

    rng = np.random.default_rng(seed)
    obstacles = []
    for i in range(19):
        rr, ang, z = rng.uniform(0.3, 0.9), rng.uniform(-math.pi, math.pi), rng.uniform(0.1, 1.2)
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        shape = ("box", "sphere", "cylinder", "capsule")[i % 4]
        dims = {"box": tuple(rng.uniform(0.05, 0.2, 3)), "sphere": (rng.uniform(0.03, 0.1),),
                "cylinder": (rng.uniform(0.02, 0.06), rng.uniform(0.1, 0.3)),
                "capsule": (rng.uniform(0.02, 0.06), rng.uniform(0.1, 0.3))}[shape]
        obstacles.append(Obstacle(f"{shape}{i}", shape, dims, np.array([rr * math.cos(ang), rr * math.sin(ang), z]), q))
    torus = trimesh.creation.torus(major_radius=0.35, minor_radius=0.04, major_sections=50, minor_sections=20)
    obstacles.append(Obstacle("torus", "mesh", (1.0, 1.0, 1.0), np.array([0.0, 0.0, 0.75]),
                              np.array([0.0, 0.0, 0.0, 1.0]), torus))
    return load_robot("octarm-vi"), obstacles


def random_postures(robot, n: int, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lo = np.array([s.s_min for s in robot.sections])
    hi = np.array([s.s_max for s in robot.sections])
    km = np.array([s.kappa_max for s in robot.sections])
    return (rng.uniform(lo, hi, (n, robot.n)), rng.uniform(0, km, (n, robot.n)),
            rng.uniform(-math.pi, math.pi, (n, robot.n)))


class Baseline:
    """Dense backbone points against trimesh proximity queries, obstacle by obstacle."""

    def __init__(self, robot, obstacles, points_per_section: int) -> None:
        import trimesh.proximity

        self.robot = robot
        self.meshes = [o.world_mesh() for o in obstacles]
        self.queries = [trimesh.proximity.ProximityQuery(m) for m in self.meshes]
        self.pps = points_per_section
        self.reach = float(robot.radii.max())

    def clearance(self, s, kappa, phi) -> float:
        from trunkplan import kinematics as K

        f = K.forward([K.Section(*x) for x in zip(s, kappa, phi, strict=True)], self.robot.dead_lengths, self.pps)
        pts, radius = f.backbone, self.robot.radii[f.backbone_section]
        best = math.inf
        for mesh, query in zip(self.meshes, self.queries, strict=True):
            lo, hi = mesh.bounds
            near = np.all((pts >= lo - self.reach - best) & (pts <= hi + self.reach + best), axis=1) if math.isfinite(
                best) else np.ones(len(pts), dtype=bool)
            if not near.any():
                continue
            signed = query.signed_distance(pts[near])  # trimesh: positive inside
            best = min(best, float(np.min(-signed - radius[near])))
        return best

    def is_valid(self, s, kappa, phi) -> bool:
        return self.clearance(s, kappa, phi) > 0.0


#: Spacing of the points a mesh's distance is taken at along a dead piece's axis [m] (the arcs'
#: backbone points are ~1.5 mm apart already): the distance along a segment is 1-Lipschitz, so the
#: sampled minimum is at most half this above the true one (and far less near a smooth surface).
MESH_STEP = 2.5e-4


def _along(pts: np.ndarray, seg_r: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points at most ``step`` apart along the polyline's segments longer than 8 steps (its vertices
    included), with the radius of the segment each lies on."""
    seg = pts[1:] - pts[:-1]
    n = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / step).astype(int))
    n[n <= 8] = 1  # the arcs' chords, ~1.5 mm: their ends are close enough (the dead pieces are not)
    idx = np.repeat(np.arange(len(seg)), n + 1)
    frac = np.concatenate([np.arange(m + 1) / m for m in n])
    return pts[idx] + seg[idx] * frac[:, None], seg_r[idx]


class Oracle:
    """The true tube's clearance, densely: short capsules between backbone points ``points_per_section``
    apart (chords of ~1 mm, whose sagitta is far below a micrometre), each with its section's radius,
    against the exact primitives (:func:`planner.signed_distance.capsule_signed_distance`); meshes by
    trimesh's signed distance of points :data:`MESH_STEP` apart along the axis minus the radius. (The
    backbone points alone are not enough for a mesh: a dead piece is one segment of centimetres, and
    its nearest point to the mesh can lie between its ends, as it did by 1.1 mm in the quick run.)"""

    def __init__(self, robot, obstacles, points_per_section: int = 256) -> None:
        import trimesh.proximity
        from trunkplan.planner.collision import _bounding_radius

        self.robot, self.obstacles, self.pps = robot, list(obstacles), points_per_section
        self.bound = [_bounding_radius(o) for o in self.obstacles]
        self.queries = {j: trimesh.proximity.ProximityQuery(o.world_mesh())
                        for j, o in enumerate(self.obstacles) if o.shape == "mesh"}

    def clearance(self, s, kappa, phi) -> float:
        from trunkplan import kinematics as K
        from trunkplan.planner.signed_distance import capsule_signed_distance

        f = K.forward([K.Section(*x) for x in zip(s, kappa, phi, strict=True)], self.robot.dead_lengths, self.pps)
        pts, radius = f.backbone, self.robot.radii[f.backbone_section]
        seg_r = np.minimum(radius[:-1], radius[1:])
        best = math.inf
        for j, ob in enumerate(self.obstacles):
            gap = np.linalg.norm(pts - ob.position, axis=1) - self.bound[j] - radius  # a lower bound a point
            if gap.min() >= best:
                continue
            if j in self.queries:  # along every segment, dead pieces included (one segment of centimetres each)
                dense, dense_r = _along(pts, seg_r, MESH_STEP)
                near = np.linalg.norm(dense - ob.position, axis=1) - self.bound[j] - dense_r < best
                if near.any():  # (the others are farther than the best found: their distance cannot win)
                    best = min(best, float(np.min(-self.queries[j].signed_distance(dense[near]) - dense_r[near])))
                continue
            near = np.minimum(gap[:-1], gap[1:]) < best
            for i in np.nonzero(near)[0]:
                d = capsule_signed_distance(pts[i], pts[i + 1], float(seg_r[i]), ob.shape, ob.dims, ob.position,
                                            ob.rotation)
                best = min(best, d)
        return best


def _best_time(fn, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run(settings: Settings, progress=None) -> dict:
    from trunkplan.planner.collision import TrunkChecker

    say = progress or (lambda msg: None)
    robot, obstacles = bench_scene(settings.seed)
    say("building the checker")
    t0 = time.perf_counter()
    checker = TrunkChecker(robot, obstacles)
    build = time.perf_counter() - t0
    rng = np.random.default_rng(settings.seed + 1)
    S, K, P = random_postures(robot, settings.postures, rng)
    B = settings.batch
    checker.is_valid_many(S[:B], K[:B], P[:B])  # load the compiled kernels before timing
    checker.clearance(S[0], K[0], P[0])

    say(f"is_valid_many: {settings.postures} postures in batches of {B}")

    def batched():
        for i in range(0, len(S), B):
            checker.is_valid_many(S[i:i + B], K[i:i + B], P[i:i + B])

    t_batch = _best_time(batched, settings.repeats)
    valid = checker.is_valid_many(S, K, P)

    say(f"is_valid: {settings.singles} postures one at a time")
    n1 = min(settings.singles, len(S))

    def singles():
        for i in range(n1):
            checker.is_valid(S[i], K[i], P[i])

    t_single = _best_time(singles, settings.repeats)

    say(f"clearance: {settings.clearance} postures")
    nc = min(settings.clearance, len(S))
    t_clear = _best_time(lambda: [checker.clearance(S[i], K[i], P[i]) for i in range(nc)], 1)

    say(f"baseline: {settings.baseline} postures against trimesh proximity")
    base = Baseline(robot, obstacles, settings.points_per_section)
    nb = min(settings.baseline, len(S))
    t1 = time.perf_counter()
    base_clear = np.array([base.clearance(S[i], K[i], P[i]) for i in range(nb)])
    t_base = time.perf_counter() - t1
    ours_clear = np.array([checker.clearance(S[i], K[i], P[i]) for i in range(nb)])
    base_valid = base_clear > 0
    missed = int(np.sum(valid[:nb] & ~base_valid))  # baseline finds contact, trunkplan says free
    stricter = int(np.sum(~valid[:nb] & base_valid))

    no = min(settings.oracle, len(S))
    say(f"oracle: {no} postures, dense capsules against exact primitives")
    oracle = Oracle(robot, obstacles)
    truth = np.array([oracle.clearance(S[i], K[i], P[i]) for i in range(no)])
    ours_o = np.array([checker.clearance(S[i], K[i], P[i]) for i in range(no)])
    free = truth > 0
    err = (ours_o - truth)[free]
    err_lo = float(err.min(initial=math.inf))
    err_hi = float(err.max(initial=-math.inf))

    ours_rate = len(S) / t_batch
    single_rate = n1 / t_single
    base_rate = nb / t_base
    return {
        "benchmark": "collision",
        "settings": asdict(settings),
        "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine()},
        "scene": {"robot": robot.name, "obstacles": len(obstacles),
                  "primitives": sum(o.shape != "mesh" for o in obstacles),
                  "mesh_faces": int(sum(len(o.mesh.faces) for o in obstacles if o.mesh is not None)),
                  "capsules": checker.tube.size, "self_pairs": int(len(checker.tube.pairs))},
        "build_s": build,
        "valid_fraction": float(valid.mean()),
        "results": {
            "validity_batched_per_s": ours_rate,
            "validity_single_per_s": single_rate,
            "clearance_per_s": nc / t_clear,
            "baseline_validity_per_s": base_rate,
            "baseline_clearance_per_s": base_rate,  # the baseline gets both from one pass
            "ratio_validity_batched": ours_rate / base_rate,
            "ratio_validity_single": single_rate / base_rate,
            "ratio_clearance": (nc / t_clear) / base_rate,
        },
        "agreement": {"postures": nb, "baseline_contact_but_free": missed, "free_for_baseline_but_contact": stricter,
                      # on free postures distances are exact, and the model's may only be smaller
                      "max_clearance_excess": float(np.max((ours_clear - base_clear)[base_valid], initial=-math.inf)),
                      # the README's target holds for both ways of asking (a planner asks one at a time too)
                      "target_validity_per_s": 20_000,
                      "target_met": bool(ours_rate >= 20_000 and single_rate >= 20_000)},
        "oracle": {"postures": no, "free": int(free.sum()), "clearance_error_min_m": err_lo,
                   "clearance_error_max_m": err_hi, "verdicts_agree": bool(np.all((ours_o > 0) == free)),
                   "target": "clearance within [-1 mm, 0] of the oracle's",
                   "target_met": bool(err_lo >= -1e-3 and err_hi <= 0.0)},
        "targets": [
            {"target": f"validity checks/s, batches of {B}", "goal": ">= 20000", "measured": ours_rate,
             "baseline": base_rate, "met": bool(ours_rate >= 20_000)},
            {"target": "validity checks/s, one at a time", "goal": ">= 20000", "measured": single_rate,
             "baseline": base_rate, "met": bool(single_rate >= 20_000)},
            {"target": "reported clearance - the oracle's [mm]", "goal": "within [-1, 0]",
             "measured": [1e3 * err_lo, 1e3 * err_hi], "baseline": None,
             "met": bool(err_lo >= -1e-3 and err_hi <= 0.0 and np.all((ours_o > 0) == free))},
        ],
    }


def _table(result: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    r = result["results"]
    t = Table(title=f"collision: {result['scene']['robot']}, {result['scene']['obstacles']} obstacles "
                    f"({result['scene']['mesh_faces']} mesh faces), {result['scene']['capsules']} capsules")
    for col in ("query", "trunkplan [1/s]", "baseline [1/s]", "ratio"):
        t.add_column(col, justify="right" if col != "query" else "left")
    t.add_row(f"validity, batches of {result['settings']['batch']}", f"{r['validity_batched_per_s']:,.0f}",
              f"{r['baseline_validity_per_s']:,.1f}", f"{r['ratio_validity_batched']:,.0f}x")
    t.add_row("validity, one at a time", f"{r['validity_single_per_s']:,.0f}", f"{r['baseline_validity_per_s']:,.1f}",
              f"{r['ratio_validity_single']:,.0f}x")
    t.add_row("clearance", f"{r['clearance_per_s']:,.0f}", f"{r['baseline_clearance_per_s']:,.1f}",
              f"{r['ratio_clearance']:,.0f}x")
    con = Console(file=sys.stdout)
    con.print(t)
    goals = Table(title="targets")
    for col in ("target", "goal", "measured", "baseline", "met"):
        goals.add_column(col)
    for g in result["targets"]:
        m = g["measured"]
        shown = f"[{m[0]:+.3f}, {m[1]:+.3f}]" if isinstance(m, list) else f"{m:,.0f}"
        goals.add_row(g["target"], g["goal"], shown, "-" if g["baseline"] is None else f"{g['baseline']:,.1f}",
                      "yes" if g["met"] else "NO")
    con.print(goals)
    a = result["agreement"]
    con.print(f"valid fraction {result['valid_fraction']:.2f}; on {a['postures']} postures the baseline found contact "
              f"where trunkplan said free {a['baseline_contact_but_free']} times, and trunkplan was stricter "
              f"{a['free_for_baseline_but_contact']} times. Target 20,000 validity checks/s in "
              f"batches and one at a time: {'met' if a['target_met'] else 'NOT met'}.")
    o = result["oracle"]
    con.print(f"against the dense-capsule oracle on {o['postures']} postures ({o['free']} free): reported clearance "
              f"minus the truth in [{1e3 * o['clearance_error_min_m']:+.3f}, {1e3 * o['clearance_error_max_m']:+.3f}] "
              f"mm, verdicts agree: {o['verdicts_agree']}; target [-1, 0] mm: "
              f"{'met' if o['target_met'] else 'NOT met'}.")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="trunkplan bench collision", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples (for smoke tests)")
    parser.add_argument("--json", action="store_true", help="print the result JSON on stdout and nothing else")
    parser.add_argument("--out", type=out_path(), default="bench-results/collision.json",
                        help="where to write the result JSON")
    parser.add_argument("--seed", type=seed, default=1, help="random seed, 0..2^32-1")
    args = parser.parse_args(argv)
    settings = Settings(seed=args.seed)
    if args.quick:
        settings = Settings(seed=args.seed, postures=2_000, singles=500, clearance=100, baseline=10, oracle=3,
                            repeats=1)

    def progress(msg: str) -> None:
        print(f"[bench collision] {msg}", file=sys.stderr)

    result = run(settings, progress)
    out = Path(args.out)
    if args.json:
        json.dump(result, sys.stdout)
        sys.stdout.write("\n")
    else:
        _table(result)
    sys.stdout.flush()
    write_results(out, json.dumps(result, indent=2), quiet=True)
    if not args.json:
        print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
