"""Test bodies that run inside the loopback cluster's namespace (via LocalCluster.call).

Each returns plain JSON; the assertions live in tests/test_cluster_*.py, outside the namespace.
"""

from __future__ import annotations

import asyncio
import os
import signal
import time

from trunkplan import locations

# (scene file, query): successes of three robots' kinds of query, and failures the planner reports
CASES = [
    ("fig1-hold-tip", "reach-past-the-ball"),
    ("singular-configurations", "fig8a-fully-stretched"),
    ("error-cases", "start-in-collision"),
    ("error-cases", "unreachable-tip"),
    ("narrow-window", "window-posture"),
    ("fig1-hold-tip", "hold-tip-bend-section-2"),
]


def ref_of(scene: str) -> dict:
    scenes = locations.scenes_dir()
    return {"kind": "file", "path": str(scenes / f"{scene}.yaml"), "robots_dir": str(locations.robots_dir(scenes))}


def job_args(scene: str, query: str, time_limit: float = 5.0, seed: int | None = 3):
    """The arguments the service passes to run_plan for a named query."""
    return (ref_of(scene), None, query, {"planner": "RRTConnect", "time_limit": time_limit}, seed, 1, None)


def _pool(**kw):
    from trunkplan.cluster.pool import RayPlanPool

    pool = RayPlanPool(address=os.environ["RAY_ADDRESS"], **kw)
    pool.start()
    return pool


def plans_local_and_ray() -> dict:
    """Each case planned in-process with the service's worker function and through the Ray pool (twice)."""
    from trunkplan.cluster.pool import plan_job
    from trunkplan.service.jobs import run_plan

    local = [run_plan(*job_args(s, q)) for s, q in CASES]
    pool = _pool(actors=2, queue=16)
    try:
        t0 = time.perf_counter()
        futures = [pool.submit(plan_job(*job_args(s, q))) for s, q in CASES]
        first = [f.result(120) for f in futures]
        second = [pool.submit(plan_job(*job_args(s, q))).result(120) for s, q in CASES]  # one at a time
        wall = time.perf_counter() - t0
        info = pool.actor_info()
    finally:
        pool.shutdown()
    return {"cases": CASES, "local": local, "ray": first, "ray_sequential": second, "actors": info,
            "wall_s": wall}


def routing() -> dict:
    """Sequential plans over two scenes: a scene goes to its home actor, its checker is built once."""
    from trunkplan.cluster.pool import plan_job, rendezvous_order, scene_hash

    pool = _pool(actors=2, queue=4)
    try:
        seq = [("error-cases", "start-in-collision"), ("fig1-hold-tip", "hold-tip-bend-section-2")] * 3
        for s, q in seq:
            pool.submit(plan_job(*job_args(s, q, time_limit=2.0))).result(120)
        info = pool.actor_info()
        homes = {s: rendezvous_order(scene_hash(ref_of(s)), 2)[0] for s, _ in seq}
    finally:
        pool.shutdown()
    return {"actors": info, "homes": homes, "n": len(seq)}


def admission() -> dict:
    """Beyond actors + queue the pool refuses at once; through the service adapter that is a 503 problem."""
    from trunkplan.cluster.pool import ClusterBusy, plan_job
    from trunkplan.service.errors import Problem
    from trunkplan.service.jobs import run_plan
    from trunkplan.service.ray_pool import RayPlanPool

    adapter = RayPlanPool(address=os.environ["RAY_ADDRESS"], queue=1, actors=1, retry_after_s=3)
    adapter.start()
    pool = adapter.backend
    out: dict = {"capacity": adapter.capacity}
    try:
        slow = plan_job(*job_args("narrow-window", "window-posture", time_limit=2.0, seed=1))
        held = [pool.submit(slow) for _ in range(adapter.capacity)]
        try:
            pool.submit(slow)
            out["third"] = "accepted"
        except ClusterBusy as exc:
            out["third"] = {"busy": str(exc), "retry_after": exc.retry_after}

        async def via_service():
            try:
                await adapter.submit(run_plan, *job_args("error-cases", "unreachable-tip"), timeout=30)
                return "accepted"
            except Problem as p:
                return {"status": p.status, "code": p.code, "headers": p.headers, "detail": p.detail}

        out["service"] = asyncio.run(via_service())
        out["held"] = [f.result(120)["status"] for f in held]

        async def ok_via_service():
            r = await adapter.submit(run_plan, *job_args("error-cases", "unreachable-tip"), timeout=30)
            return r["status"]

        out["after"] = asyncio.run(ok_via_service())
        out["pending_after"] = adapter.pending
    finally:
        adapter.shutdown()
    return out


def killed_mid_plan() -> dict:
    """SIGKILL the actor running a plan: retried on the other actor; killed again there → PlanLost, never a hang."""
    from trunkplan.cluster.pool import PlanLost, plan_job

    pool = _pool(actors=2, queue=4)
    out: dict = {}
    try:
        # RRTstar optimizes for its whole time limit: the plan is surely running when it is killed
        job = plan_job(*job_args("fig1-hold-tip", "hold-tip-bend-section-2", time_limit=2.0, seed=1))
        job["overrides"]["planner"] = "RRTstar"
        t0 = time.monotonic()
        fut = pool.submit(job)
        first = _kill_running(pool)
        res = fut.result(60)
        out["retried"] = {"status": res["status"], "trajectory": res["trajectory"], "elapsed": time.monotonic() - t0,
                          "killed": first, "stats": dict(pool.stats)}
        t0 = time.monotonic()
        fut = pool.submit(job)
        killed = [_kill_running(pool), _kill_running(pool, exclude=None)]
        try:
            fut.result(60)
            out["twice"] = "no error"
        except PlanLost as exc:
            out["twice"] = {"error": str(exc), "elapsed": time.monotonic() - t0, "killed": killed}
        # the pool recovers: the replacements plan again
        out["after"] = pool.submit(plan_job(*job_args("error-cases", "unreachable-tip"))).result(60)["status"]
        out["stats"] = dict(pool.stats)
        out["actors"] = pool.actor_info()
    finally:
        pool.shutdown()
    return out


_KILLED: set[int] = set()


def _kill_running(pool, exclude=None, timeout: float = 30.0) -> dict:
    """Wait until a plan runs on an actor not killed before, let it run 0.3 s, SIGKILL that actor's process."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for slot in pool._slots:
            if slot.job is not None and slot.pid is not None and slot.pid not in _KILLED:
                pid = slot.pid
                time.sleep(0.3)
                os.kill(pid, signal.SIGKILL)
                _KILLED.add(pid)
                return {"slot": slot.index, "pid": pid}
        time.sleep(0.005)
    raise TimeoutError("no plan started on a live actor")


def time_bound() -> dict:
    """A plan past its declared time limit + grace is abandoned and its actor replaced.

    The job declares a 1 s limit to the pool while its planner (RRTstar, which optimizes for its
    whole limit) is given 5 s: a worker that overruns its bound, by construction.
    """
    from trunkplan.cluster.pool import PlanTimedOut, plan_job

    pool = _pool(actors=1, queue=2, grace_s=0.5)
    out: dict = {}
    try:
        pid0 = pool.actor_info()[0]["pid"]
        job = plan_job(*job_args("fig1-hold-tip", "hold-tip-bend-section-2", time_limit=5.0, seed=1))
        job["overrides"]["planner"] = "RRTstar"
        job["time_limit"] = 1.0
        t0 = time.monotonic()
        try:
            pool.submit(job).result(60)
            out["result"] = "finished"
        except PlanTimedOut as exc:
            out["result"] = {"error": str(exc), "elapsed": time.monotonic() - t0}
        out["after"] = pool.submit(plan_job(*job_args("error-cases", "unreachable-tip"))).result(60)["status"]
        out["pids"] = [pid0, pool.actor_info()[0]["pid"]]
        out["stats"] = dict(pool.stats)
    finally:
        pool.shutdown()
    return out


def sweep_local_and_ray(out: str) -> dict:
    """The planning benchmark's runs locally and as Ray tasks, same settings and seeds."""
    import dataclasses
    from pathlib import Path

    from trunkplan.benchmarks.planning import Settings, run_benchmark, run_benchmark_ray

    # a generous limit: these planners stop at their first solution, so the limit only guards a loaded machine
    base = Settings(planners=("RRTConnect", "KPIECE1"), runs=3, baseline_runs=1, time_limit=10.0, seed=1,
                    only=("fig1-hold-tip.reach-past-the-ball",))
    t0 = time.perf_counter()
    local = run_benchmark(dataclasses.replace(base, out=Path(out) / "local"))
    t1 = time.perf_counter()
    seen: list = []
    remote = run_benchmark_ray(dataclasses.replace(base, out=Path(out) / "ray"), os.environ["RAY_ADDRESS"],
                               progress=seen.append)
    t2 = time.perf_counter()

    def cells(cs):
        return [{**{k: v for k, v in dataclasses.asdict(c).items() if k != "runs"},
                 "runs": [dataclasses.asdict(r) for r in c.runs]} for c in cs]

    return {"local": cells(local), "ray": cells(remote), "progress": seen, "local_s": t1 - t0, "ray_s": t2 - t1}
