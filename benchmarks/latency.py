"""Warm plan latency on the shipped scenes, by mode, with a profile of where the time goes.

Every shipped scene's queries are planned once to warm up (checker, kernels, imports), then
``--runs`` times with different seeds; the table gives each mode's median over its queries'
medians and the stages' shares of the time (and ms a plan): start check, goal sampling, the OMPL
search, OMPL's simplification, densification and its validity re-check, the path's clearance, the
other metrics and the waypoints, time parameterization (TOPP-RA).
Each plan's CPU time (``time.process_time``) is given next to its wall time: on a machine
shared with other work the CPU time is the better figure of what a plan costs. Posture queries
also report when the first valid posture was found and how long the
refinement took against its budget; the baseline in the same run is the old fixed schedule
(a budget large enough for every round).
"""

from __future__ import annotations

import statistics
import sys
import time
from collections import defaultdict
from contextlib import contextmanager

from trunkplan.benchmarks.common import Report, parser

#: The issue's targets: warm median per mode [s].
GOALS = {"posture": None, "self_motion": 0.020, "goal": 0.050, "follow": 0.050}
#: The shipped scenes whose queries are planned (error-cases holds failing queries on purpose).
SKIP = ("error-cases",)


@contextmanager
def _profiled(times: dict[str, float]):
    """Time the pipeline's stages by wrapping them where the pipeline looks them up.

    Each stage gets its exclusive time (a stage called inside another is taken out of the outer
    one), so the shares add up and the rest is "other" (OMPL set-up, the start state, result
    objects). ``search`` is split by the :class:`~planner.problem.Solved` it returns into the
    search and OMPL's simplification; the re-check of the densified path is the IK and validity
    of its waypoints called from :func:`~planner.pipeline.finish.finish_path`.
    """
    import trunkplan.planner.pipeline as pipeline
    import trunkplan.planner.pipeline.finish as finish
    import trunkplan.planner.validity as validity

    stack: list[list] = []  # [label, time of the stages called inside]

    def wrap(owner, name, label, only_in=None):
        f = getattr(owner, name)

        def timed(*a, **k):
            if only_in is not None and (not stack or stack[-1][0] != only_in):
                return f(*a, **k)
            stack.append([label, 0.0])
            t = time.perf_counter()
            out = None
            try:
                out = f(*a, **k)
                return out
            finally:
                dt = time.perf_counter() - t
                _, inner = stack.pop()
                own = dt - inner
                if label == "search":
                    simp = getattr(out, "simplify_time", 0.0) or 0.0
                    times["OMPL simplification"] += simp
                    own -= simp
                times[label] += own
                if stack:
                    stack[-1][1] += dt

        setattr(owner, name, timed)
        return owner, name, f

    saved = [
        wrap(pipeline, "check_start", "start check"),
        wrap(pipeline, "sample_goals", "goal sampling"),
        wrap(pipeline, "search", "search"),
        wrap(pipeline, "refine_posture", "posture refinement"),
        wrap(pipeline, "finish_path", "densification"),  # its own part: densify, the end on the goal state
        wrap(validity.Validity, "kinematic", "densification re-check", only_in="densification"),
        wrap(validity.Validity, "states", "densification re-check", only_in="densification"),
        wrap(finish, "result_from_states", "metrics and waypoints"),
        wrap(pipeline, "result_from_states", "metrics and waypoints"),  # posture results
        wrap(finish, "_min_clearance", "path clearance"),
        wrap(finish, "time_parameterize", "time parameterization"),
    ]
    try:
        yield
    finally:
        for owner, name, f in reversed(saved):
            setattr(owner, name, f)


def main(argv: list[str] | None = None) -> int:
    p = parser("latency", __doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=None, help="timed plans a query (default 9, quick 3)")
    args = p.parse_args(argv)
    runs = args.runs or (3 if args.quick else 9)

    from trunkplan import locations
    from trunkplan.planner.plan import plan
    from trunkplan.planner.posture import MAX_BUDGET
    from trunkplan.planner.scene import load_scene

    report = Report("latency")
    by_mode: dict[str, list[float]] = defaultdict(list)
    cpu_by_mode: dict[str, list[float]] = defaultdict(list)  # CPU time: less sensitive to a busy machine
    stages: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    totals: dict[str, float] = defaultdict(float)
    plans_by_mode: dict[str, int] = defaultdict(int)
    first_valid, refine, fixed = [], [], []
    names = sorted(f.stem for f in locations.shipped_scenes_dir().glob("*.yaml") if f.stem not in SKIP)
    for name in names:
        scene = load_scene(locations.scene_file(name))
        for q in scene.queries:
            if q.mode == "live":  # runs against a controller (trunkplan live), not through plan()
                continue
            warm = plan(scene, q, seed=0)
            if not warm.success:
                report.row(case=f"{name}:{q.name}", mode=q.mode, status=warm.status)
                continue
            ts, cpu = [], []
            for i in range(runs):
                t, c = time.perf_counter(), time.process_time()
                with _profiled(stages[q.mode]):
                    res = plan(scene, q, seed=1 + i)
                ts.append(time.perf_counter() - t)
                cpu.append(time.process_time() - c)
                totals[q.mode] += ts[-1]
                plans_by_mode[q.mode] += 1
                if q.mode == "posture" and res.success:
                    first_valid.append(_ms_after(res.detail, "first valid posture after "))
                    refine.append(_ms_after(res.detail, "refinement rounds in "))
            if q.mode == "posture":  # the old fixed schedule: every round, however long
                for i in range(runs):
                    t = time.perf_counter()
                    plan(scene, q, seed=1 + i, budget=MAX_BUDGET)
                    fixed.append(time.perf_counter() - t)
            med = statistics.median(ts)
            by_mode[q.mode].append(med)
            cpu_by_mode[q.mode].append(statistics.median(cpu))
            report.row(case=f"{name}:{q.name}", mode=q.mode, status=res.status, median_ms=1e3 * med,
                       max_ms=1e3 * max(ts), cpu_median_ms=1e3 * statistics.median(cpu))
    for mode, meds in sorted(by_mode.items()):
        m = statistics.median(meds)
        shares = {k: v / totals[mode] for k, v in stages[mode].items() if totals[mode] > 0}
        rest = 1.0 - sum(shares.values())
        report.row(case=f"mode {mode}: median of its queries' medians", mode=mode, median_ms=1e3 * m,
                   cpu_median_ms=1e3 * statistics.median(cpu_by_mode[mode]))
        plans = max(1, plans_by_mode[mode])
        for stage, share in sorted(shares.items(), key=lambda kv: -kv[1]) + [("other", rest)]:
            report.row(case=f"  {mode} profile: {stage}", mode=mode, share_pct=100 * share,
                       mean_ms=1e3 * share * totals[mode] / plans)
        if GOALS.get(mode) is not None:
            report.target(f"warm median, {mode}", f"<= {1e3 * GOALS[mode]:.0f} ms", 1e3 * m, m <= GOALS[mode])
    if first_valid:
        fv = statistics.median(v for v in first_valid if v is not None)
        rf = statistics.median(v for v in refine if v is not None)
        report.row(case="posture: first valid posture (median)", mode="posture", median_ms=fv)
        report.row(case="posture: refinement (median, budget 100 ms)", mode="posture", median_ms=rf,
                   max_ms=max(v for v in refine if v is not None))
        report.row(case="posture: whole plan, fixed schedule (baseline)", mode="posture",
                   median_ms=1e3 * statistics.median(fixed), max_ms=1e3 * max(fixed))
        report.target("posture: first valid posture, median", "<= 20 ms", fv, fv <= 20)
        report.target("posture: refinement within its budget, median", "<= 100 ms", rf, rf <= 100)
    _first_wins(report, names, 5 if args.quick else 15)
    report.meta["runs"] = runs
    report.emit(args)
    return 0


#: The queries whose times are heavy-tailed (a seed's search time varies by 10x and more).
HEAVY = (("cluttered-shelf", "reach-into-shelf"), ("fig1-hold-tip", "reach-past-the-ball"),
         ("narrow-window", "through-the-window"), ("mesh-obstacles", "over-the-rock"))


def _first_wins(report: Report, names: list[str], seeds: int) -> None:
    """attempts: 2 with the first success winning against one attempt, the same seeds, in one run."""
    from trunkplan import locations
    from trunkplan.planner.attempts import AttemptPool
    from trunkplan.planner.plan import plan
    from trunkplan.planner.scene import load_scene

    ratios = []
    with AttemptPool(2) as pool:
        for scene_name, query_name in HEAVY:
            if scene_name not in names:
                continue
            scene = load_scene(locations.scene_file(scene_name))
            q = scene.query(query_name)
            plan(scene, q, seed=0)
            plan(scene, q, seed=0, attempts=2, first=True, pool=pool)
            one, two = [], []
            for i in range(seeds):  # alternating, so both see the same load
                t = time.perf_counter()
                plan(scene, q, seed=100 + 2 * i)
                one.append(time.perf_counter() - t)
                t = time.perf_counter()
                plan(scene, q, seed=100 + 2 * i, attempts=2, first=True, pool=pool)
                two.append(time.perf_counter() - t)
            m1, m2 = statistics.median(one), statistics.median(two)
            ratios.append(m2 / m1)
            report.row(case=f"{scene_name}:{query_name}, 1 attempt (baseline)", mode=q.mode, median_ms=1e3 * m1,
                       max_ms=1e3 * max(one))
            report.row(case=f"{scene_name}:{query_name}, 2 attempts first wins", mode=q.mode, median_ms=1e3 * m2,
                       max_ms=1e3 * max(two), ratio=m2 / m1)
    if ratios:
        r = statistics.median(ratios)
        report.target("2 attempts first-wins / 1 attempt, median on heavy-tailed queries", "<= 0.7", r, r <= 0.7)


def _ms_after(detail: str, marker: str) -> float | None:
    i = detail.find(marker)
    if i < 0:
        return None
    return float(detail[i + len(marker):].split(" ", 1)[0])


if __name__ == "__main__":
    sys.exit(main())
