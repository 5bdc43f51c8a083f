"""Tip direction goals: the closed-form search against scipy least_squares, side by side in one process.

Goals are tip positions and tangents of random within-limit octarm-vi postures (uniform s in
[s_min, s_max], κ in [0, κ_max], φ), so every goal has a posture within limits. Each method's
answers are checked here with forward kinematics, independently of the solver:

* ``solve_direction`` for one posture (``count=1``) and for the planner's several (``count=8``);
* the baseline: ``scipy.optimize.least_squares`` (trust-region reflective) on the 9 section
  parameters with the section limits as bounds, residual = tip error and (tangent − direction)
  × 1 m, from up to 5 random in-limit starts until one meets the tolerances;
* goals with the direction reversed (mostly unreachable): how often and how fast
  ``NO_IK_SOLUTION`` is answered, and the closest angle reported.

Success: a posture within limits, tip within 1e-4 m, tangent within the angle tolerance (0.05 rad).
Times are wall clock (``median_ms``, what the targets use) and this thread's CPU time
(``median_cpu_ms``, less sensitive to other processes on a shared machine).
"""

from __future__ import annotations

import math
import time

import numpy as np
from trunkplan import kinematics as K
from trunkplan.benchmarks.common import Report, make_progress, parser
from trunkplan.kinematics.direction import DirectionUnreachable, solve_direction

TIP_TOL = 1e-4
ANGLE_TOL = 0.05
RESTARTS = 5


def load_octarm() -> K.Robot:
    from trunkplan.formats import load_robot

    return load_robot("octarm-vi")


def random_pose_goals(robot: K.Robot, rng, count: int):
    """Tips (count, 3) and unit tangents (count, 3) of random within-limit postures."""
    lim = np.array([[s.s_min, s.s_max, s.kappa_max] for s in robot.sections])
    s = rng.uniform(lim[:, 0], lim[:, 1], (count, robot.n))
    k = rng.uniform(0.0, 1.0, (count, robot.n)) * lim[:, 2]
    phi = rng.uniform(-math.pi, math.pi, (count, robot.n))
    F = K.frames_from_sections(s, k, phi, robot.dead_lengths)
    return F[:, -1, :3, 3], F[:, -1, :3, 2]


def check(robot: K.Robot, sections, tip, direction) -> tuple[float, float, bool]:
    """Tip error [m], angle [rad] and within-limits of one posture, by scalar forward kinematics."""
    secs = [K.Section(*map(float, row)) for row in sections]
    fk = K.forward(secs, robot.dead_lengths, points_per_section=1)
    tz = fk.frames[-1][:3, 2]
    angle = math.atan2(float(np.linalg.norm(np.cross(tz, direction))), float(tz @ direction))
    within = all(lim.contains(sec) for lim, sec in zip(robot.limits, secs, strict=True))
    return float(np.linalg.norm(fk.tip - tip)), angle, within


# ---------------------------------------------------------------- numerical baseline
def _residual(q, robot, tip, direction):
    s, k, p = q[0::3], q[1::3], q[2::3]
    F = K.frames_from_sections(s, k, p, robot.dead_lengths)[-1]
    return np.concatenate([F[:3, 3] - tip, F[:3, 2] - direction])


def least_squares_solve(robot: K.Robot, tip, direction, rng):
    """The baseline: bounded least squares on (s, κ, φ) × n from random in-limit starts."""
    from scipy.optimize import least_squares

    lo = np.array([v for sec in robot.sections for v in (sec.s_min, 0.0, -2 * math.pi)])
    hi = np.array([v for sec in robot.sections for v in (sec.s_max, sec.kappa_max, 2 * math.pi)])
    hi = np.maximum(hi, lo + 1e-12)
    best = None
    for attempt in range(RESTARTS):
        q0 = rng.uniform(lo, hi)
        q0[2::3] = rng.uniform(-math.pi, math.pi, robot.n)
        res = least_squares(_residual, q0, bounds=(lo, hi), args=(robot, tip, direction), xtol=1e-12, ftol=1e-12)
        sections = res.x.reshape(robot.n, 3)
        err, ang, within = check(robot, sections, tip, direction)
        best = (sections, err, ang, within, attempt + 1)
        if err <= TIP_TOL and ang <= ANGLE_TOL and within:
            break
    return best


def _summary(times, ok, within, errs, angles, cpu) -> dict:
    t = np.asarray(times)
    return {
        "goals": len(t),
        "success_rate": float(np.mean(ok)),
        "median_ms": float(np.median(t) * 1e3),
        "median_cpu_ms": float(np.median(cpu) * 1e3),
        "p90_ms": float(np.percentile(t, 90) * 1e3),
        "within_limit_share": float(np.mean(within)) if len(within) else None,
        "max_tip_error_m": float(np.max(errs)) if len(errs) else None,
        "max_angle_rad": float(np.max(angles)) if len(angles) else None,
    }


def main(argv=None) -> int:
    args = parser("direction", __doc__.splitlines()[0]).parse_args(argv)
    rng = np.random.default_rng(args.seed)
    n_goals = 100 if args.quick else 1000
    n_base = 20 if args.quick else 1000
    n_rev = 10 if args.quick else 100
    robot = load_octarm()
    tips, dirs = random_pose_goals(robot, rng, n_goals)
    report = Report("direction", meta={"robot": robot.name, "seed": args.seed, "tip_tolerance_m": TIP_TOL,
                                       "angle_tolerance_rad": ANGLE_TOL})
    solve_direction(robot, tips[0], dirs[0], ANGLE_TOL, TIP_TOL, rng=rng)  # warm-up

    with make_progress() as prog:
        for count in (1, 8):
            task = prog.add_task(f"closed form, count={count}", total=n_goals)
            times, ok, within, errs, angles, returned, cpu = [], [], [], [], [], [], []
            for tip, d in zip(tips, dirs, strict=True):
                t0, c0 = time.perf_counter(), time.thread_time()
                try:
                    sol = solve_direction(robot, tip, d, ANGLE_TOL, TIP_TOL, count=count, rng=rng)
                except DirectionUnreachable:
                    sol = None
                times.append(time.perf_counter() - t0)
                cpu.append(time.thread_time() - c0)
                good = False
                if sol is not None:
                    returned.append(len(sol))
                    for row in sol.sections:  # every returned posture, checked by FK here
                        err, ang, w = check(robot, row, tip, d)
                        errs.append(err)
                        angles.append(ang)
                        within.append(w)
                        good |= err <= TIP_TOL and ang <= ANGLE_TOL and w
                ok.append(good)
                prog.advance(task)
            row = _summary(times, ok, within, errs, angles, cpu)
            row["mean_postures"] = float(np.mean(returned)) if returned else 0.0
            report.row(method=f"closed form, count={count}", **row)

        task = prog.add_task("baseline: least_squares", total=n_base)
        times, ok, within, errs, angles, starts, cpu = [], [], [], [], [], [], []
        for tip, d in zip(tips[:n_base], dirs[:n_base], strict=True):
            t0, c0 = time.perf_counter(), time.thread_time()
            _, err, ang, w, used = least_squares_solve(robot, tip, d, rng)
            times.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
            errs.append(err)
            angles.append(ang)
            within.append(w)
            starts.append(used)
            ok.append(err <= TIP_TOL and ang <= ANGLE_TOL and w)
            prog.advance(task)
        row = _summary(times, ok, within, errs, angles, cpu)
        row["mean_starts"] = float(np.mean(starts))
        report.row(method=f"baseline: least_squares, 9 params, <= {RESTARTS} starts", **row)

        task = prog.add_task("reversed directions", total=n_rev)
        times, refused, closest, found = [], [], [], []
        for tip, d in zip(tips[:n_rev], -dirs[:n_rev], strict=True):
            t0 = time.perf_counter()
            try:
                sol = solve_direction(robot, tip, d, ANGLE_TOL, TIP_TOL, count=1, rng=rng)
                err, ang, w = check(robot, sol.sections[0], tip, d)
                found.append(err <= TIP_TOL and ang <= ANGLE_TOL and w)
                refused.append(False)
            except DirectionUnreachable as exc:
                refused.append(True)
                closest.append(exc.closest_angle)
            times.append(time.perf_counter() - t0)
            prog.advance(task)
    report.row(method="reversed directions (mostly unreachable)", goals=n_rev,
               no_ik_share=float(np.mean(refused)), median_ms=float(np.median(times) * 1e3),
               p90_ms=float(np.percentile(times, 90) * 1e3),
               median_closest_angle_rad=float(np.nanmedian(closest)) if closest else None,
               found_postures_verified=bool(all(found)))

    one, base = report.rows[0], report.rows[2]
    speedup = base["median_ms"] / one["median_ms"]
    report.target("closed form success on reachable pose goals", ">= 99 %", 100 * one["success_rate"],
                  one["success_rate"] >= 0.99, baseline=100 * base["success_rate"])
    report.target("closed form median per goal (count=1)", "<= 1 ms", one["median_ms"], one["median_ms"] <= 1.0,
                  baseline=base["median_ms"])
    report.target("speed-up over least_squares (median) [x] (baseline: its median ms)", ">= 20x", speedup,
                  speedup >= 20, baseline=base["median_ms"])
    report.target("least_squares success on the same goals", "(baseline)", 100 * base["success_rate"],
                  base["success_rate"] >= 0.99)
    report.emit(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
