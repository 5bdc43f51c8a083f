"""Ray cluster benchmark: per-plan overhead against the local pool, plans/s on 1 and 2 nodes, a sweep model.

``trunkplan bench cluster [--quick] [--plans N] [--serve] [--json]``

Starts a loopback Ray cluster in a private network namespace (trunkplan.cluster.local: token
auth, 1 CPU a node, dashboard off; needs root), and measures, in one run:

* per-plan overhead: the same quick plan (a start in collision: the planner answers in ~1 ms)
  sequentially through a one-process local pool (what ``trunkplan serve`` uses) and through the
  Ray pool; the difference of the medians is what the Ray path adds (target ≤ 5 ms p50);
* plans/s of a real plan (RRTConnect, fig1-hold-tip) with one, then two worker nodes;
* the cost of one sweep task (no-op runs fanned out) and of one planning-benchmark run, from
  which the time of a 10 000-run sweep on 1, 10 and 100 nodes is modelled;
* with ``--serve``: a Ray Serve deployment's round trip against a plain actor's (the experiment
  behind using plain actors).
"""

from __future__ import annotations

import os
import statistics
import sys
import time

from . import common

QUICK = ("error-cases", "start-in-collision")
REAL = ("fig1-hold-tip", "hold-tip-bend-section-2")


def _args(scene: str, query: str, time_limit: float = 10.0, seed: int = 1):
    from trunkplan import locations

    scenes = locations.scenes_dir()
    ref = {"kind": "file", "path": str(scenes / f"{scene}.yaml"), "robots_dir": str(locations.robots_dir(scenes))}
    return (ref, None, query, {"planner": "RRTConnect", "time_limit": time_limit}, seed, 1, None)


def _pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def _noop(i: int) -> int:
    return i


def _throughput(pool, n: int) -> float:
    from trunkplan.cluster.pool import plan_job

    t0 = time.perf_counter()
    futs = [pool.submit(plan_job(*_args(*REAL, seed=1 + i))) for i in range(n)]
    statuses = [f.result(600)["status"] for f in futs]
    assert all(s == "SUCCESS" for s in statuses), statuses
    return n / (time.perf_counter() - t0)


def body(plans: int = 40, throughput_plans: int = 8, sweep_tasks: int = 200, serve: bool = False) -> dict:
    """Runs inside the cluster's namespace (LocalCluster.call): every measurement of the benchmark."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    import ray
    from trunkplan.cluster import local
    from trunkplan.cluster.pool import RayPlanPool, plan_job
    from trunkplan.cluster.sweep import fan_out
    from trunkplan.service.jobs import _warm, run_plan

    out: dict = {}
    # ---- per-plan overhead, sequential, the same job
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=_warm) as ex:
        for _ in range(3):
            ex.submit(run_plan, *_args(*QUICK)).result()
        lat = []
        for _ in range(plans):
            t = time.perf_counter()
            ex.submit(run_plan, *_args(*QUICK)).result()
            lat.append(time.perf_counter() - t)
    out["local_ms"] = [x * 1e3 for x in lat]
    pool = RayPlanPool(address=os.environ["RAY_ADDRESS"], actors=1, queue=64)
    pool.start()
    try:
        job = plan_job(*_args(*QUICK))
        for _ in range(3):
            pool.submit(job).result()
        lat = []
        inside = []
        for _ in range(plans):
            t = time.perf_counter()
            r = pool.submit(job).result()
            lat.append(time.perf_counter() - t)
            inside.append(r["metrics"]["planning_time"])
        out["ray_ms"] = [x * 1e3 for x in lat]
        out["plan_ms"] = [x * 1e3 for x in inside]
        # ---- plans/s, one worker node
        _throughput(pool, 2)  # warm: the scene's checker
        out["pps_1"] = _throughput(pool, throughput_plans)
        real = [pool.submit(plan_job(*_args(*REAL, seed=1))).result()["metrics"]["planning_time"] for _ in range(3)]
        out["real_plan_s"] = statistics.median(real)
    finally:
        pool.shutdown()
    # ---- sweep task cost on one node
    fan_out(_noop, [(i,) for i in range(20)])
    stats: dict = {}
    fan_out(_noop, [(i,) for i in range(sweep_tasks)], stats=stats)
    out["sweep_task_ms"] = stats["wall_s"] / sweep_tasks * 1e3
    out["sweep_in_flight_1"] = stats["in_flight"]
    # ---- two worker nodes
    t = time.perf_counter()
    local.current().add_worker()
    while ray.cluster_resources().get("CPU", 0) < 2:
        time.sleep(0.05)
    out["add_node_s"] = time.perf_counter() - t
    pool = RayPlanPool(address=os.environ["RAY_ADDRESS"], queue=64)
    t = time.perf_counter()
    pool.start()
    out["actor_start_s"] = time.perf_counter() - t
    out["actors_2"] = pool.workers
    try:
        _throughput(pool, 2 * pool.workers)
        out["pps_2"] = _throughput(pool, throughput_plans)
    finally:
        pool.shutdown()
    fan_out(_noop, [(i,) for i in range(20)])
    stats = {}
    fan_out(_noop, [(i,) for i in range(sweep_tasks)], stats=stats)
    out["sweep_task_ms_2"] = stats["wall_s"] / sweep_tasks * 1e3
    if serve:
        try:
            out.update(_serve_experiment(plans))
        except ImportError as exc:
            out["serve_error"] = f"Ray Serve is not installed ({exc.name}): pip install 'ray[serve]'"
    return out


def _serve_experiment(n: int) -> dict:
    """Round trip of a trivial call: a plain actor against a Ray Serve deployment handle."""
    import ray
    from ray import serve

    @ray.remote(num_cpus=0)
    class Echo:
        def echo(self, x):
            return x

    a = Echo.remote()
    ray.get(a.echo.remote(0))
    lat = []
    for i in range(n):
        t = time.perf_counter()
        ray.get(a.echo.remote(i))
        lat.append(time.perf_counter() - t)
    out = {"actor_call_ms": [x * 1e3 for x in lat]}

    @serve.deployment(ray_actor_options={"num_cpus": 0}, max_ongoing_requests=1)
    class EchoDeployment:
        def __call__(self, x):
            return x

    t = time.perf_counter()
    handle = serve.run(EchoDeployment.bind(), name="echo", route_prefix=None)
    out["serve_start_s"] = time.perf_counter() - t
    handle.remote(0).result()
    lat = []
    for i in range(n):
        t = time.perf_counter()
        handle.remote(i).result()
        lat.append(time.perf_counter() - t)
    out["serve_call_ms"] = [x * 1e3 for x in lat]
    serve.shutdown()
    return out


def sweep_model(task_ms: float, run_s: float, cpus_per_node: int = 2, runs: int = 10_000,
                warm_s: float = 3.0) -> list[dict]:
    """Expected sweep time on 1, 10, 100 nodes: compute (runs × run time / CPUs) against the driver's
    serial cost per task (submit + collect, ``task_ms``) plus a worker's warm-up; the larger dominates."""
    rows = []
    for nodes in (1, 10, 100):
        cpus = nodes * cpus_per_node
        compute = runs * run_s / cpus
        driver = runs * task_ms / 1e3
        total = max(compute, driver) + warm_s
        rows.append({"case": f"model: 10k-run sweep, {nodes} node(s) × {cpus_per_node} CPU", "compute_s": compute,
                     "driver_s": driver, "warm_s": warm_s, "expected_s": total,
                     "dominated_by": "planning (compute)" if compute >= driver else "driver dispatch"})
    return rows


def main(argv: list[str] | None = None) -> int:
    p = common.parser("cluster", __doc__.splitlines()[0])
    p.add_argument("--plans", type=common.count(1, 10_000), default=None,
                   help="sequential plans per path for the overhead")
    p.add_argument("--serve", action="store_true", help="also time a Ray Serve deployment against a plain actor")
    args = p.parse_args(argv)
    try:
        import ray  # noqa: F401
    except ImportError:
        print("trunkplan bench cluster: error: Ray is not installed: pip install 'trunkplan[ray]'", file=sys.stderr)
        return 2
    from trunkplan.cluster.local import ClusterStartError, LocalCluster

    plans = args.plans if args.plans is not None else (15 if args.quick else 60)
    t0 = time.perf_counter()
    try:
        cluster = LocalCluster(workers=1, num_cpus=1, head_cpus=0).start()
    except ClusterStartError as exc:
        print(f"trunkplan bench cluster: error: {exc}", file=sys.stderr)
        return 2
    try:
        startup = cluster.startup_s
        m = cluster.call("trunkplan.benchmarks.cluster:body",
                         {"plans": plans, "throughput_plans": 4 if args.quick else 8,
                          "sweep_tasks": 60 if args.quick else 300, "serve": args.serve}, timeout=1800)
    finally:
        cluster.stop()
    rep = common.Report("cluster", meta={"cluster_startup_s": startup, "cores": os.cpu_count(),
                                         "total_s": time.perf_counter() - t0})
    local50, ray50 = statistics.median(m["local_ms"]), statistics.median(m["ray_ms"])
    rep.row(case="quick plan, local pool (1 process)", p50_ms=local50, p99_ms=_pct(m["local_ms"], 0.99))
    rep.row(case="quick plan, Ray pool (1 actor)", p50_ms=ray50, p99_ms=_pct(m["ray_ms"], 0.99),
            note=f"planner itself {statistics.median(m['plan_ms']):.2f} ms")
    rep.row(case="real plans, 1 node × 1 CPU", plans_per_s=m["pps_1"])
    ratio = m["pps_2"] / m["pps_1"]
    # two 1-CPU nodes can at most double one node's rate: more is the noise of too few plans
    rep.row(case=f"real plans, 2 nodes × 1 CPU ({m['actors_2']} actors)", plans_per_s=m["pps_2"],
            note=f"{ratio:.2f}x one node" + (" (above 2x, which two 1-CPU nodes cannot give: too few plans to "
                                             "tell; more with --plans)" if ratio > 2.0 else ""))
    rep.row(case="sweep task (no-op), 1 node", p50_ms=m["sweep_task_ms"], note="wall per task, mean")
    rep.row(case="sweep task (no-op), 2 nodes", p50_ms=m["sweep_task_ms_2"], note="wall per task, mean")
    rep.row(case="start-up: cluster (head + 1 node)", seconds=startup)
    rep.row(case="start-up: one more node", seconds=m["add_node_s"])
    rep.row(case="start-up: warm planner actors", seconds=m["actor_start_s"])
    if "serve_error" in m:
        rep.meta["serve_error"] = m["serve_error"]
    if "serve_call_ms" in m:
        rep.row(case="trivial call: plain actor", p50_ms=statistics.median(m["actor_call_ms"]),
                p99_ms=_pct(m["actor_call_ms"], 0.99))
        rep.row(case="trivial call: Ray Serve handle", p50_ms=statistics.median(m["serve_call_ms"]),
                p99_ms=_pct(m["serve_call_ms"], 0.99), seconds=m["serve_start_s"], note="seconds: serve.run")
    run_s = 1.0 / m["pps_1"]  # one CPU's service time per real plan, queueing included
    model = sweep_model(min(m["sweep_task_ms"], m["sweep_task_ms_2"]), run_s, warm_s=m["actor_start_s"])
    rep.meta["sweep_model"] = model
    for row in model:
        rep.row(case=row["case"], seconds=row["expected_s"],
                note=f"compute {row['compute_s']:.0f} s, driver {row['driver_s']:.0f} s, warm-up "
                     f"{row['warm_s']:.0f} s: {row['dominated_by']}")
    rep.target("Ray per-plan overhead p50 [ms] (baseline: the local pool's p50, same plans)", "<= 5 ms",
               ray50 - local50, ray50 - local50 <= 5.0, baseline=local50)
    rep.target("2 nodes vs 1 node plans/s [x] (2 cores, shared; baseline: 1 node's plans/s)"
               + (" - above 2x: noise, see the row" if ratio > 2.0 else ""), "> 1.0x (informative)",
               ratio, m["pps_2"] > m["pps_1"], baseline=m["pps_1"])
    rep.emit(args)
    return 0
