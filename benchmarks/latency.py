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

import os
import statistics
import sys
import time
from collections import defaultdict
from contextlib import contextmanager

from trunkplan.benchmarks.common import Report, count, parser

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
    p.add_argument("--runs", type=count(1, 1000), default=None, help="timed plans a query (default 9, quick 3)")
    args = p.parse_args(argv)
    runs = args.runs if args.runs is not None else (3 if args.quick else 9)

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
                    first_valid.append(_number_after(res.detail, "first valid posture after "))
                    refine.append(_number_after(res.detail, "refinement rounds in "))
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
    _first_wins(report, names, args.quick)
    report.meta["runs"] = runs
    report.emit(args)
    return 0


#: First wins: a query counts as heavy-tailed when one attempt's CPU time over the selection seeds
#: has p90 / p50 at or above this [-] (CPU time: the tail of the plan itself, not of the machine's load).
TAIL_MIN = 1.8
#: Modes whose plan time can be heavy-tailed (a posture query runs to its refinement budget).
FIRST_WINS_MODES = ("goal", "self_motion", "follow")

#: A narrow-passage problem of this benchmark only (not a shipped scene: its plans take ~0.5 s,
#: over the planning benchmark's 1 s target in its tail): a wall 0.10 m thick in front of
#: octarm-vi with a 0.14 m x 0.14 m tunnel through it, the tip 0.14 m behind the wall. The
#: shipped queries' times are not heavy-tailed enough for 2 attempts to reach 0.7x (their
#: p90/p50 is about 2); a search through a tunnel is, as in OMPL's narrow-passage problems.
TUNNEL_SCENE = {
    "format": "trunkplan-scene/1",
    "name": "tunnel (benchmark problem)",
    "robot": "octarm-vi",
    "obstacles": [
        {"name": "wall-bottom", "shape": "box", "size": [0.10, 1.2, 0.68], "position": [0.45, 0.0, 0.34]},
        {"name": "wall-top", "shape": "box", "size": [0.10, 1.2, 0.58], "position": [0.45, 0.0, 1.11]},
        {"name": "wall-left", "shape": "box", "size": [0.10, 0.53, 0.14], "position": [0.45, -0.335, 0.75]},
        {"name": "wall-right", "shape": "box", "size": [0.10, 0.53, 0.14], "position": [0.45, 0.335, 0.75]},
    ],
    "queries": [{
        "name": "through-the-tunnel", "mode": "goal", "links": "free",
        "start": {"sections": [{"s": 0.38, "kappa": 0.0, "phi": 0.0}, {"s": 0.35, "kappa": 0.0, "phi": 0.0},
                               {"s": 0.33, "kappa": 0.0, "phi": 0.0}]},
        "goal": {"tip": [0.64, 0.0, 0.75], "tolerance": 0.002},
        "time_limit": 20.0,
    }],
}


def _first_wins(report: Report, names: list[str], quick: bool) -> None:
    """attempts: 2 with the first success winning against one attempt, on the heavy-tailed queries.

    Selection: every goal, self_motion and follow query of the shipped scenes, and the
    benchmark's narrow-passage problem (:data:`TUNNEL_SCENE`), is planned with one attempt on
    ``sel`` seeds (1000, 1001, ...); it is heavy-tailed when the CPU times' p90 / p50 is at least
    :data:`TAIL_MIN`. Measurement on other seeds: pair i is seeds (a, a + 1), a = 200 + 2i;
    one attempt runs with a and with a + 1 (the baseline: its median over both, so it draws from
    the same seeds as the two attempts), ``attempts: 2, first: true`` with seed a runs them
    together; they alternate so that all see the same load, and no attempt of any pool is still
    ending when one is timed (:meth:`AttemptPool.settle`). The zero-overhead bound is the median
    over the pairs of min(t(a), t(a + 1)) over the baseline median: what first-wins would give
    with free forks and two idle cores. The search alone: the same bound of the OMPL search's own
    times (the detail's "found a path in"): what first-wins could give if every other stage (goal
    sampling, simplification, clearance, time parameterization) took no time. Before and after
    the measurement, :func:`_two_cores_speed` says how fast two processes run at once on this
    machine, against one alone: the share of its speed each attempt keeps when they run in parallel.

    Three pools: "default" is the pool as the service's planning worker and the CLI keep it (its
    child stays warm between plans, and it runs attempts in parallel only onto spare cores);
    "forked" runs them in parallel whatever the load; "new each plan" is a pool made and closed
    for every plan, as a one-shot ``trunkplan plan --attempts 2 --first`` runs (its fork and
    copy-on-write faults on the critical path). ``cpu_ratio`` of a pool's row: the CPU time of the
    winning attempt (in this process or in its child) over one attempt's median.
    """
    from trunkplan import locations
    from trunkplan.planner.attempts import AttemptPool
    from trunkplan.planner.plan import plan
    from trunkplan.planner.scene import load_scene, scene_from_mapping

    sel, pairs = (8, 5) if quick else (30, 30)
    report.meta["first_wins_rule"] = (
        f"heavy-tailed: one attempt's CPU time p90/p50 >= {TAIL_MIN} over {sel} seeds (1000..); modes "
        f"{', '.join(FIRST_WINS_MODES)}; then {pairs} seed pairs (a, a+1), a = 200 + 2i: baseline = one "
        "attempt with a and with a+1, against attempts 2 first wins with a (seeds a, a+1)")
    report.row(case=f"first wins, the rule: {report.meta['first_wins_rule']}", mode="")
    heavy = []
    candidates = [(name, load_scene(locations.scene_file(name))) for name in names]
    candidates.append(("tunnel", scene_from_mapping(TUNNEL_SCENE, locations.shipped_scenes_dir())))
    for scene_name, scene in candidates:
        for q in scene.queries:
            if q.mode not in FIRST_WINS_MODES or not plan(scene, q, seed=0).success:
                continue
            cpu = []
            for i in range(sel):
                c = time.process_time()
                plan(scene, q, seed=1000 + i)
                cpu.append(time.process_time() - c)
            cpu.sort()
            tail = cpu[round(0.9 * (len(cpu) - 1))] / statistics.median(cpu)  # p90 / p50
            p50 = statistics.median(cpu)
            report.row(case=f"first wins, selection: {scene_name}:{q.name} (ratio: CPU p90/p50)", mode=q.mode,
                       status="heavy-tailed" if tail >= TAIL_MIN else "-", cpu_median_ms=1e3 * p50, ratio=tail)
            if tail >= TAIL_MIN:
                heavy.append((scene_name, scene, q))
    speed_before = _two_cores_speed()
    kinds = ("default", "forked", "new each plan")
    ratio: dict[str, list[float]] = {k: [] for k in kinds}
    winner_cpu: dict[str, list[float]] = {k: [] for k in kinds}
    bounds, search_bounds, parallel_runs, runs = [], [], 0, 0
    ran = {"here": 0, "warm": 0, "new": 0}
    with AttemptPool(2) as default, AttemptPool(2, spare_cores_only=False) as forked:
        kept = {"default": default, "forked": forked}

        def quiet() -> None:  # no attempt of either pool still ending
            for p in kept.values():
                p.settle()

        def two(k: str, scene, q, a: int) -> tuple[float, float]:
            quiet()
            if k in kept:
                pool = kept[k]
                t = time.perf_counter()
                res = plan(scene, q, seed=a, attempts=2, first=True, pool=pool)
                t = time.perf_counter() - t
            else:
                t = time.perf_counter()
                with AttemptPool(2, spare_cores_only=False) as pool:
                    res = plan(scene, q, seed=a, attempts=2, first=True, pool=pool)
                t = time.perf_counter() - t
            parallel = "parallel attempts" in res.detail
            if k == "default":
                nonlocal parallel_runs, runs
                parallel_runs += parallel
                runs += 1
                for where in pool.ran_in:
                    if where:
                        ran[where] += 1
            return t, pool.cpu[pool.answered[-1]] if parallel and pool.answered else float("nan")

        for scene_name, scene, q in heavy:
            for pool in kept.values():  # each pool's child forked and warm for this query
                plan(scene, q, seed=0, attempts=2, first=True, pool=pool)
            one, best, cpu_one, search = [], [], [], []
            wall = {k: [] for k in kinds}
            cpu_w = {k: [] for k in kinds}
            for i in range(pairs):
                a = 200 + 2 * i
                quiet()
                t_a = _timed_plan(scene, q, a, cpu_one, search)
                for k in kinds if i % 2 == 0 else kinds[::-1]:
                    t, c = two(k, scene, q, a)
                    wall[k].append(t)
                    cpu_w[k].append(c)
                quiet()
                t_b = _timed_plan(scene, q, a + 1, cpu_one, search)
                one += [t_a, t_b]
                best.append(min(t_a, t_b))
            m1, c1 = statistics.median(one), statistics.median(cpu_one)
            bounds.append(statistics.median(best) / m1)
            s_pairs = [min(search[j], search[j + 1]) for j in range(0, len(search) - 1, 2)
                       if search[j] == search[j] and search[j + 1] == search[j + 1]]  # both found a path
            s1 = statistics.median([v for v in search if v == v]) if s_pairs else float("nan")
            search_bounds.append(statistics.median(s_pairs) / s1 if s_pairs and s1 > 0 else float("nan"))
            name = f"{scene_name}:{q.name}"
            report.row(case=f"{name}, 1 attempt (baseline, seeds a and a+1)", mode=q.mode, median_ms=1e3 * m1,
                       max_ms=1e3 * max(one), cpu_median_ms=1e3 * c1)
            report.row(case=f"{name}, zero-overhead bound: min of the pair's one-attempt times", mode=q.mode,
                       median_ms=1e3 * statistics.median(best), ratio=bounds[-1])
            report.row(case=f"{name}, the search alone: min of the pair's search times (if nothing else took time)",
                       mode=q.mode, median_ms=1e3 * s1, ratio=search_bounds[-1])
            for k in kinds:
                m2 = statistics.median(wall[k])
                ratio[k].append(m2 / m1)
                measured = [c for c in cpu_w[k] if c == c]
                cw = statistics.median(measured) if measured else float("nan")
                winner_cpu[k].append(cw / c1)
                report.row(case=f"{name}, 2 attempts first wins, {k} pool (cpu_ratio: the winner's CPU)", mode=q.mode,
                           median_ms=1e3 * m2, max_ms=1e3 * max(wall[k]), cpu_median_ms=1e3 * cw, ratio=m2 / m1,
                           cpu_ratio=cw / c1)
    speed = (speed_before, _two_cores_speed())
    report.meta["two_cores_speed"] = list(speed)
    report.row(case="first wins, this machine: two processes at once, each at this share of its speed alone "
               "(ratio: before the measurement; cpu_ratio: after; 1.0 = two independent cores)", mode="",
               ratio=speed[0], cpu_ratio=speed[1])
    if not heavy:
        report.row(case=f"first wins: no query with CPU p90/p50 >= {TAIL_MIN} in this run", mode="")
        report.target("2 attempts first-wins / 1 attempt, median on heavy-tailed queries", "<= 0.7",
                      float("nan"), False)
        return
    report.row(case=f"first wins over {len(heavy)} heavy-tailed queries, medians of the ratios:", mode="")
    report.row(case="  zero-overhead bound", mode="", ratio=statistics.median(bounds))
    report.row(case="  the search alone (the bound if every other stage took no time)", mode="",
               ratio=statistics.median(found) if (found := [b for b in search_bounds if b == b]) else float("nan"))
    for k in kinds:
        report.row(case=f"  {k} pool (ratio: wall; cpu_ratio: the winner's CPU)", mode="",
                   ratio=statistics.median(ratio[k]), cpu_ratio=statistics.median(winner_cpu[k]))
    where = f"{ran['here']} in this process, {ran['warm']} in a warm child, {ran['new']} in a new child"
    report.meta["first_wins_default_pool"] = (f"in parallel in {parallel_runs} of {runs} plans (the others: no spare "
                                              f"core); its attempts ran {where}")
    report.row(case=f"  default pool: in parallel in {parallel_runs} of {runs} plans (the others: no spare core); "
               f"attempts ran {where}", mode="")
    r = statistics.median(ratio["default"])
    report.target("2 attempts first-wins / 1 attempt, median on heavy-tailed queries", "<= 0.7", r, r <= 0.7,
                  baseline=statistics.median(bounds))


def _spin(n: int = 1_500_000) -> float:
    """A pure-Python CPU loop's wall time [s] (no memory traffic to speak of)."""
    t = time.perf_counter()
    x = 0
    for i in range(n):
        x += i * i % 7
    return time.perf_counter() - t


def _two_cores_speed(rounds: int = 7) -> float:
    """How fast two processes run at once on this machine, each against itself alone [-].

    Each round runs the same CPU loop alone, then in this process and a forked child at the same
    time: alone over the slower of the pair; the median over ``rounds``. 1.0: the two cores are
    independent; a virtual machine whose two cores share a physical one (or a busy host) gives
    less, and 2 attempts in parallel then cost each attempt as much.
    """
    shares = []
    for _ in range(rounds):
        alone = _spin()
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: its time to the pipe, then out without cleanup
            try:
                os.close(r)
                os.write(w, repr(_spin()).encode())
            finally:
                os._exit(0)
        os.close(w)
        mine = _spin()
        with os.fdopen(r) as f:
            theirs = float(f.read() or "inf")
        os.waitpid(pid, 0)
        shares.append(alone / max(mine, theirs))
    return statistics.median(shares)


def _timed_plan(scene, q, seed: int, cpu: list[float], search: list[float] | None = None) -> float:
    """Wall time of one attempt's plan [s]; its CPU time is appended to ``cpu``, and the OMPL
    search's time (the detail's "found a path in", the search's own clock) to ``search``."""
    from trunkplan.planner.plan import plan

    c, t = time.process_time(), time.perf_counter()
    res = plan(scene, q, seed=seed)
    t = time.perf_counter() - t
    cpu.append(time.process_time() - c)
    if search is not None:
        found = _number_after(res.detail, "found a path in ")
        search.append(found if found is not None else float("nan"))
    return t


def _number_after(detail: str, marker: str) -> float | None:
    i = detail.find(marker)
    if i < 0:
        return None
    return float(detail[i + len(marker):].split(" ", 1)[0])


if __name__ == "__main__":
    sys.exit(main())
