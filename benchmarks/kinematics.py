"""Closed-form IK (paper §IV then §III) against two baselines, side by side in one process.

* ``solve`` one call at a time (with and without input checks) and ``solve_many`` on
  10^5 and 10^6 inputs;
* a plain per-call numpy implementation of the same maths (3×3 matrices, eq. (6) as
  printed but with the corrected γ2), written here without any tuning;
* damped-least-squares numerical IK on the 9 section parameters (s, κ, φ per section),
  what a user would otherwise reach for.

Goals are tips of random in-limit postures of an OctArm-VI-like trunk, so every goal is
reachable within limits; the closed form gets the posture's own redundancy and link
lengths, DLS starts from the mid-limit posture.
"""

from __future__ import annotations

import math
import time

import numpy as np
from trunkplan import kinematics as K
from trunkplan.benchmarks.common import Report, make_progress, parser

LIMITS = [K.SectionLimits(0.30, 0.45, 4.5), K.SectionLimits(0.26, 0.40, 6.0), K.SectionLimits(0.22, 0.35, 8.0)]
DEAD = np.array([0.03, 0.025, 0.02])


def random_goals(rng, count: int):
    """Tips, links and redundancy of random in-limit postures, shape (count, ...)."""
    s = np.column_stack([rng.uniform(lim.s_min, lim.s_max, count) for lim in LIMITS])
    kappa = np.column_stack([rng.uniform(0, 0.9 * lim.kappa_max, count) for lim in LIMITS])
    phi = rng.uniform(-math.pi, math.pi, (count, 3))
    ends = K.frames_from_sections(s, kappa, phi, DEAD)[..., :3, 3]
    links = np.linalg.norm(np.diff(np.concatenate([np.zeros((count, 1, 3)), ends], axis=1), axis=1), axis=-1)
    r1, t1, t2 = K.redundancies_from_endpoints(ends)
    return ends[:, 2], links, r1, t1, t2, np.stack([s, kappa, phi], axis=-1)


# ---------------------------------------------------------------- plain numpy baseline
def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _frame(k):
    k = k / np.linalg.norm(k)
    alpha = np.arctan2(k[1], k[0])
    beta = np.arccos(np.clip(k[2], -1, 1))
    return _rz(alpha) @ _ry(beta)


def plain_solve(tip, links, r1, theta1, theta2, dead):
    """The same maths written plainly with numpy, one call at a time."""
    tip = np.asarray(tip, float)
    l1, l2, l3 = links
    r2 = np.linalg.norm(tip)
    g1 = np.arccos(np.clip((r2**2 + r1**2 - l3**2) / (2 * r1 * r2), -1, 1))
    p2 = _frame(tip) @ _rz(-theta1) @ np.array([0.0, r1 * np.sin(g1), r1 * np.cos(g1)])
    g2 = np.arccos(np.clip((r1**2 + l1**2 - l2**2) / (2 * r1 * l1), -1, 1))
    p1 = _frame(p2) @ _rz(-theta2) @ np.array([0.0, l1 * np.sin(g2), l1 * np.cos(g2)])
    pts = [p1, p2, tip]
    out = []
    for i in range(3):
        p = pts[i]
        rho = np.hypot(p[0], p[1])
        phi = np.arctan2(p[1], p[0])
        theta = 2 * np.arctan2(rho, p[2] + dead[i])
        kappa = 2 * rho / (p @ p - dead[i] ** 2)
        out.append((theta / kappa, kappa, phi))
        R = _rz(phi) @ _ry(theta) @ _rz(-phi)
        for j in range(i + 1, 3):
            pts[j] = R.T @ (pts[j] - p)
    return out


# ---------------------------------------------------------------- DLS baseline
def _tip9(q, dead):
    s, k, p = q[0::3], q[1::3], q[2::3]
    return K.frames_from_sections(s, k, p, dead)[-1, :3, 3]


def dls_solve(tip, dead, q0, lo, hi, tol=1e-6, max_iter=200, damping=1e-3):
    """Damped least squares on q = (s, κ, φ) × 3, finite-difference Jacobian, box limits."""
    q = q0.copy()
    for it in range(1, max_iter + 1):
        f = _tip9(q, dead)
        err = tip - f
        if np.linalg.norm(err) < tol:
            return q, it, float(np.linalg.norm(err))
        J = np.empty((3, 9))
        h = 1e-7
        for c in range(9):
            dq = q.copy()
            dq[c] += h
            J[:, c] = (_tip9(dq, dead) - f) / h
        step = J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(3), err)
        q = np.clip(q + step, lo, hi)
    return q, max_iter, float(np.linalg.norm(tip - _tip9(q, dead)))


def _per_call(fn, args_list, block: int = 50) -> np.ndarray:
    """Seconds per call, one value per block of ``block`` consecutive calls (timer overhead
    amortized; the median over blocks resists noise from other processes)."""
    clock = time.perf_counter_ns
    out = []
    for start in range(0, len(args_list) - block + 1, block):
        chunk = args_list[start : start + block]
        t0 = clock()
        for a in chunk:
            fn(*a)
        out.append((clock() - t0) / block)
    return np.array(out) * 1e-9


def _unchecked(tip, links, r1, theta1, theta2, dead, limits):
    return K.solve(tip, links, r1, theta1, theta2, dead, limits, check=False)


def _plain(tip, links, r1, theta1, theta2, dead, limits):
    return plain_solve(tip, links, r1, theta1, theta2, dead)


def _vectorized(fastik) -> bool:
    """Whether LLVM vectorized planner.fastik's 3-section loop: packed double multiplies in a fresh,
    uncached compilation of it (cached code cannot be inspected)."""
    from numba import njit

    fresh = njit(error_model="numpy")(fastik._solve3.py_func)
    z3, b1 = np.zeros(3), np.zeros(1, dtype=np.bool_)
    fresh(z3, z3, np.zeros(1), np.zeros(1), np.zeros(1), z3, z3, z3, z3, z3, z3, z3, z3, np.zeros(9), b1, z3 > 0, b1)
    return "vmulpd" in fresh.inspect_asm(fresh.signatures[0])


def main(argv=None) -> int:
    args = parser("kinematics", __doc__.splitlines()[0]).parse_args(argv)
    rng = np.random.default_rng(args.seed)
    n_single = 2000 if args.quick else 20000
    n_dls = 20 if args.quick else 200
    batch_sizes = [10**4] if args.quick else [10**5, 10**6]
    report = Report("kinematics", meta={"robot": "octarm-vi-like (ARCHITECTURE.md §4 limits)", "seed": args.seed})

    tips, links, r1, t1, t2, postures = random_goals(rng, max(n_single, n_dls))
    dead = DEAD.tolist()
    calls = [
        (tips[i].tolist(), links[i].tolist(), float(r1[i]), float(t1[i]), float(t2[i]), dead, LIMITS)
        for i in range(n_single)
    ]

    with make_progress() as prog:
        task = prog.add_task("single solves", total=4 + len(batch_sizes) + 1)
        # correctness of what is timed: every goal is reached within limits
        errs, solved = [], 0
        for c in calls[:500]:
            sol = K.solve(*c)
            err = float(np.linalg.norm(K.forward(sol.sections, DEAD).tip - np.asarray(c[0])))
            solved += bool(sol.valid) and err <= 1e-9
            errs.append(err)
        n_checked = len(errs)
        for label, check in (("solve (checked)", True), ("solve (check=False)", False)):
            K.solve(*calls[0], check=check)
            solve = K.solve if check else _unchecked
            t = _per_call(solve, calls)
            report.row(case=label, calls=len(calls), median_us=float(np.median(t) * 1e6),
                       p90_us=float(np.percentile(t, 90) * 1e6), per_second=float(1 / np.median(t)),
                       max_tip_error_m=float(max(errs)))
            prog.advance(task)
        t = _per_call(_plain, calls[: n_single // 4])
        plain_median = float(np.median(t))
        report.row(case="baseline: plain numpy per call", calls=n_single // 4, median_us=plain_median * 1e6,
                   p90_us=float(np.percentile(t, 90) * 1e6), per_second=1 / plain_median)
        prog.advance(task)

        # a fresh compilation of the loop to read its machine code: ~15 s, once (not in --quick: None)
        from trunkplan.planner import fastik

        simd = None if args.quick else _vectorized(fastik)
        for size in batch_sizes:
            reps = max(1, size // len(tips) + 1)
            T = np.tile(tips, (reps, 1))[:size]
            L = np.tile(links, (reps, 1))[:size]
            R1, T1, T2 = (np.tile(v, reps)[:size] for v in (r1, t1, t2))
            K.solve_many(T[:1000], L[:1000], R1[:1000], T1[:1000], T2[:1000], DEAD, LIMITS)
            best = math.inf
            for _ in range(3):  # best of three: the first touch of fresh output memory is slow
                t0 = time.perf_counter()
                out = K.solve_many(T, L, R1, T1, T2, DEAD, LIMITS)
                best = min(best, time.perf_counter() - t0)
            numpy_best = best
            report.row(case=f"solve_many ({size:.0e})", calls=size, median_us=best / size * 1e6,
                       per_second=size / best, valid_fraction=float(out.valid.mean()))
            prog.advance(task)
        # the compiled form (planner.fastik, what the planner's state space uses) on the same inputs
        from trunkplan.planner import fastik

        fastik.solve_many(T[:1000], L[:1000], R1[:1000], T1[:1000], T2[:1000], DEAD, LIMITS)  # compile / load
        # first touch: every call's result in memory new to the process (the kept blocks dropped first)
        best_cold = math.inf
        for _ in range(3):
            fastik.release_memory()
            t0 = time.perf_counter()
            fast = fastik.solve_many(T, L, R1, T1, T2, DEAD, LIMITS)
            best_cold = min(best_cold, time.perf_counter() - t0)
        cold_rate = size / best_cold
        report.row(case=f"solve_many compiled, planner.fastik, first touch of new memory ({size:.0e})", calls=size,
                   median_us=best_cold / size * 1e6, per_second=cold_rate,
                   ratio_to_numpy=cold_rate / (size / numpy_best))
        # a loop of calls, each result dropped after the next call (new result arrays every call; the memory
        # of results nobody references re-used)
        best = math.inf
        for _ in range(5):
            t0 = time.perf_counter()
            fast = fastik.solve_many(T, L, R1, T1, T2, DEAD, LIMITS)
            best = min(best, time.perf_counter() - t0)
        diff = max(float(np.nanmax(np.abs(getattr(fast, f) - getattr(out, f)), initial=0.0))
                   for f in ("s", "kappa", "endpoints"))
        # phi of a nearly straight section is ill-conditioned (a 1-ulp change of its end point turns it by
        # ~1e-16 / rho): it is compared weighted by the bend it turns, theta = kappa s (capped at 1 rad)
        bend = np.minimum(np.nan_to_num(out.kappa * out.s), 1.0)
        phi_raw = float(np.nanmax(np.abs(fast.phi - out.phi), initial=0.0))
        diff = max(diff, float(np.nanmax(np.abs(fast.phi - out.phi) * bend, initial=0.0)))
        same_masks = bool(np.array_equal(fast.valid, out.valid) and np.array_equal(fast.exists, out.exists)
                          and np.array_equal(np.isnan(fast.s), np.isnan(out.s)))
        fast_rate = size / best
        report.row(case=f"solve_many compiled, planner.fastik, new arrays in a loop ({size:.0e})", calls=size,
                   median_us=best / size * 1e6,
                   per_second=fast_rate, valid_fraction=float(fast.valid.mean()), max_diff_to_numpy=diff,
                   max_raw_phi_diff=phi_raw, ratio_to_numpy=fast_rate / (size / numpy_best),
                   simd=simd)

        # the same into the previous result's arrays (out=): no fresh memory to fault in
        best_out = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            again = fastik.solve_many(T, L, R1, T1, T2, DEAD, LIMITS, out=fast)
            best_out = min(best_out, time.perf_counter() - t0)
        assert np.array_equal(again.valid, out.valid)
        out_rate = size / best_out
        report.row(case=f"solve_many compiled, planner.fastik, out= ({size:.0e})", calls=size,
                   median_us=best_out / size * 1e6, per_second=out_rate, ratio_to_numpy=out_rate / (size / numpy_best))

        lo = np.array([v for lim in LIMITS for v in (lim.s_min, 0.0, -4 * math.pi)])
        hi = np.array([v for lim in LIMITS for v in (lim.s_max, lim.kappa_max, 4 * math.pi)])
        q0 = np.array([v for lim in LIMITS for v in ((lim.s_min + lim.s_max) / 2, 0.2 * lim.kappa_max, 0.0)])
        dls_t, iters, ok, tip_err = [], [], 0, []
        for i in range(n_dls):
            t0 = time.perf_counter()
            q, it, err = dls_solve(tips[i], DEAD, q0, lo, hi)
            dls_t.append(time.perf_counter() - t0)
            iters.append(it)
            tip_err.append(err)
            ok += err < 1e-6
        prog.advance(task)

    dls_median = float(np.median(dls_t))
    report.row(case="baseline: DLS on 9 parameters", calls=n_dls, median_us=dls_median * 1e6,
               p90_us=float(np.percentile(dls_t, 90) * 1e6), per_second=1 / dls_median,
               success_rate=ok / n_dls, median_iterations=float(np.median(iters)),
               max_tip_error_m=float(max(tip_err)))
    checked = report.rows[0]["median_us"]
    unchecked = report.rows[1]["median_us"]
    batch = report.rows[3 + len(batch_sizes) - 1]["per_second"]
    numpy_rate = size / numpy_best  # the numpy solve_many on the same inputs: every compiled target's baseline
    report.target("solve_many compiled (planner.fastik), new arrays each call in a loop, one core", ">= 2e7 /s",
                  fast_rate, fast_rate >= 2e7, baseline=numpy_rate)
    report.target("solve_many compiled, first touch of new memory (no re-use), one core", ">= 2e7 /s", cold_rate,
                  cold_rate >= 2e7, baseline=numpy_rate)
    report.target("solve_many compiled into out= arrays, one core", ">= 2e7 /s", out_rate, out_rate >= 2e7,
                  baseline=numpy_rate)
    report.target("compiled equals numpy on the same inputs (phi weighted by the bend)", "<= 1e-12, same masks", diff,
                  diff <= 1e-12 and same_masks)
    report.row(case="ratio plain numpy / solve (checked)", ratio=plain_median * 1e6 / checked)
    report.row(case="ratio DLS / solve (checked)", ratio=dls_median * 1e6 / checked)
    report.target("one full solve, median", "<= 10 us", unchecked, unchecked <= 10, baseline=plain_median * 1e6)
    report.target("one full solve with input checks, median", "<= 10 us", checked, checked <= 10,
                  baseline=plain_median * 1e6)
    report.target("solve_many throughput, one core", ">= 2e6 /s", batch, batch >= 2e6, baseline=1 / dls_median)
    report.target("speed-up over DLS [x] (baseline: DLS µs a solve)", ">= 1000x", dls_median * 1e6 / checked,
                  dls_median * 1e6 / checked >= 1000,
                  baseline=dls_median * 1e6)
    # measured on the checked goals (valid, tip within 1e-9 m); the baseline is DLS's on the first n_dls of them
    report.target("closed form success on reachable in-limit goals [%]", "100", 100 * solved / n_checked,
                  solved == n_checked, baseline=100 * ok / n_dls)
    report.emit(args)
    return 0
