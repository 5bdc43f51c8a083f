"""Point-cloud obstacles: fcl OcTree chunks against the dense point-to-capsule oracle, side by side.

The cloud is 100 000 points of the shipped synthetic depth scan of the shelf
(``scenes/clouds/shelf-scan.npy``, made by ``scenes/make_scan.py``), modelled at 1 cm voxels.
Postures are random within-limit octarm-vi postures (many of them reach into the shelf).

* validity checks/s: ``TrunkChecker.is_valid_many`` (AABB pre-filter, fcl narrowphase against
  the octree chunks) on batches of postures;
* clearance queries/s: ``TrunkChecker.check`` (contacts, then the nearest chunk by best-first fcl
  distance);
* the baseline: the dense oracle itself — exact distance from every point to every capsule
  segment minus its radius (numpy, 100 000 × capsules) — as checks/s, and as the truth the
  verdicts and clearances are compared with: verdicts must agree wherever the true clearance
  is outside (0, √3·r], and the modelled clearance must never exceed the truth.
"""

from __future__ import annotations

import math
import time

import numpy as np
from trunkplan import locations
from trunkplan.benchmarks.common import Report, make_progress, parser

RESOLUTION = 0.01
POINTS = 100_000


def main(argv=None) -> int:
    from trunkplan.formats import load_robot
    from trunkplan.planner.collision import TrunkChecker
    from trunkplan.planner.pointcloud import cloud_collision_objects, load_points, point_capsule_clearance

    args = parser("pointcloud", __doc__.splitlines()[0]).parse_args(argv)
    rng = np.random.default_rng(args.seed)
    n_valid = 500 if args.quick else 5000
    n_clear = 50 if args.quick else 500
    n_oracle = 20 if args.quick else 200
    pts, _ = load_points(locations.shipped_scenes_dir() / "clouds" / "shelf-scan.npy")
    pts = pts[rng.choice(len(pts), min(POINTS, len(pts)), replace=False)]
    robot = load_robot("octarm-vi")

    t0 = time.perf_counter()
    model = cloud_collision_objects(pts, RESOLUTION, "shelf-scan")
    build = time.perf_counter() - t0
    checker = TrunkChecker(robot, model.chunks)
    report = Report("pointcloud", meta={"robot": robot.name, "seed": args.seed, **model.metadata()})

    B = max(n_valid, n_clear, n_oracle)
    S = np.column_stack([rng.uniform(s.s_min, s.s_max, B) for s in robot.sections])
    K = np.column_stack([rng.uniform(0.0, s.kappa_max, B) for s in robot.sections])
    P = rng.uniform(-math.pi, math.pi, (B, robot.n))

    with make_progress() as prog:
        task = prog.add_task("octree model", total=3)
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            valid = checker.is_valid_many(S[:n_valid], K[:n_valid], P[:n_valid])
            best = min(best, time.perf_counter() - t0)
        report.row(case="validity (is_valid_many), octree chunks", postures=n_valid, per_second=n_valid / best,
                   free_share=float(valid.mean()), build_s=build, chunks=len(model.chunks), voxels=model.voxels)
        prog.advance(task)
        t0 = time.perf_counter()
        results = [checker.check(np.stack([S[b], K[b], P[b]], axis=-1)) for b in range(n_clear)]
        dt = time.perf_counter() - t0
        report.row(case="clearance (check), octree chunks", postures=n_clear, per_second=n_clear / dt,
                   median_ms=dt / n_clear * 1e3)
        prog.advance(task)

        # the dense oracle on the same postures: truth and baseline speed
        caps = checker.capsules(S[:n_oracle], K[:n_oracle], P[:n_oracle])
        t0 = time.perf_counter()
        truth = np.array([point_capsule_clearance(pts, caps.start[b], caps.end[b], caps.radius[b]).min()
                          for b in range(n_oracle)])
        dt = time.perf_counter() - t0
        report.row(case="baseline: dense point-to-capsule oracle", postures=n_oracle, per_second=n_oracle / dt,
                   median_ms=dt / n_oracle * 1e3)
        prog.advance(task)

    res = results + [checker.check(np.stack([S[b], K[b], P[b]], axis=-1)) for b in range(n_clear, n_oracle)]
    res = res[:n_oracle]
    hit = np.array([r.in_collision for r in res])
    clear = np.array([r.min_clearance for r in res])
    bound = model.error_bound
    outside = (truth <= 0) | (truth > bound)
    agree = hit == (truth <= 0)
    free = ~hit
    gap = truth[free] - clear[free]
    above = int(np.sum(clear[free] > truth[free] + 1e-9))
    fast = checker.is_valid_many(S[:n_oracle], K[:n_oracle], P[:n_oracle])
    report.row(case="verdicts vs oracle", postures=n_oracle, agreement=float(agree.mean()),
               agreement_outside_bound=float(agree[outside].mean()), inside_bound=int((~outside).sum()),
               fast_path_equals_full=bool(np.all(fast == free)), clearance_above_truth=above,
               max_clearance_gap_m=float(gap.max()) if len(gap) else None,
               median_clearance_gap_m=float(np.median(gap)) if len(gap) else None, error_bound_m=bound)
    v = report.rows[0]["per_second"]
    c = report.rows[1]["per_second"]
    o = report.rows[2]["per_second"]
    report.target("verdicts agree where |truth| is outside the error bound", "100 %",
                  100 * float(agree[outside].mean()), bool(agree[outside].all()))
    report.target("modelled clearance above the truth", "0 postures", above, above == 0)
    report.target("clearance gap within sqrt(3) r", f"<= {bound:.4f} m", float(gap.max()) if len(gap) else 0.0,
                  bool(len(gap) == 0 or gap.max() <= bound + 1e-6))
    # speed against the oracle is reported, not a target: rows, so that nothing reads as met that cannot fail
    report.row(case="ratio validity checks/s / the dense oracle's", ratio=v / o)
    report.row(case="ratio clearance queries/s / the dense oracle's", ratio=c / o)
    report.emit(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
