"""Test bodies that run inside the loopback cluster's namespace (via LocalCluster.call).

Each returns plain JSON; the assertions live in tests/test_cluster_*.py, outside the namespace.
Start-ups are what these tests pay for on 2 cores, so the bodies share them: one driver process per
test module (:func:`many`), pools shared by several parts, CLI runs in the driver (:func:`_cli`).
"""

from __future__ import annotations

import asyncio
import os
import signal
import sys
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
# a posture goal answered by the best-clearance posture refined within a time budget (100 ms): its posture
# depends on how many refinement rounds fit, so it is compared by status, validity and goal, not bit for bit
TIME_BUDGETED = {("narrow-window", "window-posture")}
# through the HTTP topology: two successes and the two failures (the pool test above has all of CASES)
TOPOLOGY_CASES = [CASES[0], CASES[5], CASES[2], CASES[3]]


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


def plans_local_and_ray(pool) -> dict:
    """Each case planned in-process with the service's worker function and through the Ray pool (twice)."""
    from trunkplan.cluster.pool import plan_job
    from trunkplan.service.jobs import run_plan

    local = [run_plan(*job_args(s, q)) for s, q in CASES]
    before = pool.actor_info()
    t0 = time.perf_counter()
    futures = [pool.submit(plan_job(*job_args(s, q))) for s, q in CASES]
    first = [f.result(120) for f in futures]
    second = [pool.submit(plan_job(*job_args(s, q))).result(120) for s, q in CASES]  # one at a time
    wall = time.perf_counter() - t0
    return {"cases": CASES, "local": local, "ray": first, "ray_sequential": second, "actors_before": before,
            "actors": pool.actor_info(), "wall_s": wall}


def routing(pool) -> dict:
    """Sequential plans over two scenes on a fresh pool: a scene goes to its home actor, its checker is built once."""
    from trunkplan.cluster.pool import plan_job, rendezvous_order, scene_hash

    seq = [("error-cases", "start-in-collision"), ("fig1-hold-tip", "hold-tip-bend-section-2")] * 3
    for s, q in seq:
        pool.submit(plan_job(*job_args(s, q, time_limit=2.0))).result(120)
    homes = {s: rendezvous_order(scene_hash(ref_of(s)), 2)[0] for s, _ in seq}
    return {"actors": pool.actor_info(), "homes": homes, "n": len(seq)}


def _parts(out: dict, name: str, fn, *args) -> None:
    """``out[name] = fn(*args)``, or the traceback as :func:`many` records it (the next parts still run)."""
    import traceback

    t0 = time.perf_counter()
    try:
        out[name] = fn(*args)
    except Exception:
        out[name] = {"__error__": traceback.format_exc()}
    out.setdefault("__s__", {})[name] = time.perf_counter() - t0


def two_actor_pool() -> dict:
    """One pool of two actors (one per node) for routing, then the local/Ray comparison, then actor kills.

    Routing runs first, on the fresh pool (its counts are exact); the comparison reads the plan counts
    as a difference; the kills come last (they replace actors).
    """
    pool = _pool(actors=2, queue=8)
    out: dict = {}
    try:
        _parts(out, "routing", routing, pool)
        _parts(out, "plans_local_and_ray", plans_local_and_ray, pool)
        _parts(out, "killed_mid_plan", killed_mid_plan, pool)
    finally:
        pool.shutdown()
    return {"__parts__": out}


def one_actor_pool(tmp: str) -> dict:
    """One actor and a queue of one behind the service's adapter: admission, the re-parse fallback,
    then the time bound."""
    from trunkplan.service.ray_pool import RayPlanPool

    adapter = RayPlanPool(address=os.environ["RAY_ADDRESS"], queue=1, actors=1, retry_after_s=3)
    adapter.start()
    out: dict = {}
    try:
        _parts(out, "admission", admission, adapter)
        _parts(out, "reparse_fallback", reparse_fallback, adapter, tmp)
        adapter.backend.grace_s = 0.5  # read at submit: the time-bound plan's bound is its limit + 0.5 s
        _parts(out, "time_bound", time_bound, adapter.backend)
    finally:
        adapter.shutdown()
    return {"__parts__": out}


def admission(adapter) -> dict:
    """Beyond actors + queue the pool refuses at once; through the service adapter that is a 503 problem."""
    from trunkplan.cluster.pool import ClusterBusy, plan_job
    from trunkplan.service.errors import Problem
    from trunkplan.service.jobs import run_plan

    pool = adapter.backend
    out: dict = {"capacity": adapter.capacity}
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
    return out


# a scene whose only obstacle is a mesh file that exists (so the app's outline passes it) but is no mesh:
# only a full build of the scene, in the actor, finds that out
GARBAGE_MESH = b"solid x\nthis is not a mesh\n"
BALL = {"name": "ball", "shape": "sphere", "radius": 0.05, "position": [0.3, 0.0, 0.6]}
POSTURE = {"mode": "posture", "goal": {"tip": [0.1, 0.0, 0.9]}}


def _scene_doc(name: str, obstacle: dict) -> dict:
    return {"format": "trunkplan-scene/1", "name": name, "robot": "octarm-vi", "obstacles": [obstacle]}


def reparse_fallback(adapter, tmp: str) -> dict:
    """Through the service's adapter: plans whose scene or query fails to parse in the actor.

    The actor's InputError crosses Ray as PlanFailed text; for an inline or stored scene the adapter
    re-parses the scene here and raises the InputError with its field; the router's own conversion
    (:func:`trunkplan.service.catalog.scene_problem`, the ``except InputError`` of POST /v1/plans)
    makes its problem document. When the re-parse here does not raise (the actor's InputError was not
    about the scene, or a file ref, which is never re-parsed), the PlanFailed surfaces as its problem.
    """
    import hashlib
    import json
    from pathlib import Path

    import yaml
    from trunkplan.formats import InputError
    from trunkplan.service.catalog import scene_problem
    from trunkplan.service.errors import Problem, problem_response
    from trunkplan.service.jobs import run_plan

    base = Path(tmp)
    (base / "meshes").mkdir(parents=True, exist_ok=True)
    (base / "meshes" / "garbage.stl").write_bytes(GARBAGE_MESH)
    robots = str(locations.robots_dir(locations.scenes_dir()))
    broken = _scene_doc("broken", {"name": "m", "shape": "mesh", "file": "meshes/garbage.stl",
                                   "position": [5.0, 5.0, 5.0]})
    ball = _scene_doc("ball", BALL)

    def digest(doc: dict) -> str:
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()

    def inline(doc: dict) -> dict:
        return {"kind": "inline", "data": doc, "digest": digest(doc), "base_dir": str(base), "robots_dir": robots}

    refs = {
        "inline": inline(broken),
        # as POST /v1/plans sends a stored revision: its content whole
        "stored": {"kind": "stored", "name": "broken", "revision": 1, "hash": digest(broken), "data": broken,
                   "digest": digest(broken), "base_dir": str(base), "robots_dir": robots},
    }
    (base / "broken.yaml").write_text(yaml.safe_dump(broken))
    refs["file"] = {"kind": "file", "path": str(base / "broken.yaml"), "robots_dir": robots}
    # the scene builds (here and in the actor); the query does not: the actor's InputError is about the
    # query (the router parses queries before submitting, so only a defect gets here), the re-parse is clean
    bad_query = {**POSTURE, "goal": {"tip": [0.1, 0.0]}}
    cases = {name: (ref, POSTURE) for name, ref in refs.items()}
    cases["query"] = (inline(ball), bad_query)

    async def one(ref: dict, query: dict) -> dict:
        t0 = time.perf_counter()
        try:
            r = await adapter.submit(run_plan, ref, query, None, {"planner": "RRTConnect", "time_limit": 1.0}, 1, 1,
                                     None, timeout=30)
            got: dict = {"result": r.get("status")}
        except InputError as exc:  # what the router turns into its 422 (plans.py: ``except InputError``)
            p = scene_problem(exc, "scene" if ref["kind"] == "inline" else "")
            got = {"raised": "InputError", "field": exc.field, "source": exc.source,
                   "http": {"status": p.status, "body": json.loads(problem_response(p).body)}}
        except Problem as p:
            got = {"raised": "Problem", "http": {"status": p.status, "body": json.loads(problem_response(p).body)}}
        except Exception as exc:
            got = {"raised": type(exc).__name__, "text": str(exc)}
        got["s"] = time.perf_counter() - t0
        return got

    async def run_all() -> dict:
        return {name: await one(ref, query) for name, (ref, query) in cases.items()}

    out = asyncio.run(run_all())
    out["tmp"] = str(base)
    out["after"] = asyncio.run(one(inline(ball), POSTURE))  # the actor plans on
    out["pending_after"] = adapter.pending
    return out


def killed_mid_plan(pool) -> dict:
    """SIGKILL the actor running a plan: retried on the other actor; killed again there → PlanLost, never a hang."""
    from trunkplan.cluster.pool import PlanLost, plan_job

    out: dict = {}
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


def time_bound(pool) -> dict:
    """A plan past its declared time limit + grace is abandoned and its actor replaced.

    The job declares a 1 s limit to the pool (grace 0.5 s) while its planner (RRTstar, which
    optimizes for its whole limit) is given 5 s: a worker that overruns its bound, by construction.
    """
    from trunkplan.cluster.pool import PlanTimedOut, plan_job

    out: dict = {}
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
    return out


def sweep_local_and_ray(out: str) -> dict:
    """The planning benchmark's runs locally and as Ray tasks, same settings and seeds."""
    import dataclasses
    from pathlib import Path

    from trunkplan.benchmarks.planning import Settings, run_benchmark, run_benchmark_ray

    # a generous limit: these planners stop at their first solution, so the limit only guards a loaded machine
    base = Settings(planners=("RRTConnect", "KPIECE1"), runs=2, baseline_runs=1, time_limit=10.0, seed=1,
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


# ---------------------------------------------------------------- the service on Ray, and the deployment's topology
def _serve(port: int, planner: str, log, env: dict | None = None, *extra: str):
    import subprocess
    import sys

    argv = [sys.executable, "-m", "trunkplan.cli", "serve", "--port", str(port), "--planner", planner, *extra]
    if planner == "ray":
        argv += ["--ray-address", os.environ["RAY_ADDRESS"], "--ray-actors", "1"]
    else:
        argv += ["--workers", "1"]
    return subprocess.Popen(argv, env={**os.environ, **(env or {})}, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


def _wait_health(client, urls: list[str], procs: list, logs: list, timeout: float = 180.0) -> None:
    from pathlib import Path

    import httpx

    deadline = time.monotonic() + timeout
    for url, proc, log in zip(urls, procs, logs, strict=True):
        while True:
            if proc is not None and proc.poll() is not None:
                raise RuntimeError(f"{url}: the process exited with {proc.returncode}: {Path(log).read_text()[-3000:]}")
            try:
                if client.get(f"{url}/v1/health").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise TimeoutError(f"{url} did not answer within {timeout:.0f} s")
            time.sleep(0.2)


def _plan_actor_pids() -> list[int]:
    """Processes of planner actors running a plan (Ray titles them ``ray::PlannerReplica.plan``)."""
    pids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/cmdline", "rb") as f:
                    if f.read().startswith(b"ray::PlannerReplica.plan"):
                        pids.append(int(d))
            except OSError:
                pass
    return pids


def service_topology(tmp: str) -> dict:
    """The deployment's topology on loopback, and the service on Ray against the local service.

    A throwaway PostgreSQL; two API replicas ``serve --planner ray`` (one planner actor each, on the
    two-node cluster) sharing it; nginx with deploy/nginx.conf (only its addresses replaced:
    ``_deploy_conf.render_nginx_conf``) in front of them; and one
    ``serve --planner local`` for comparison. The same named queries and seeds through the balancer
    and through the local service; each plan read back through both replicas and the balancer; a
    replica's planner actor SIGKILLed mid-plan.
    """
    import subprocess
    import threading
    from concurrent.futures import ThreadPoolExecutor
    from pathlib import Path

    import httpx
    from _deploy_conf import render_nginx_conf
    from trunkplan.store.testing import ThrowawayPostgres

    tmpd = Path(tmp)
    out: dict = {}
    procs: list = []
    t0 = time.monotonic()
    phases: dict = {}
    out["phases"] = phases

    def mark(name: str) -> None:
        phases[name] = round(time.monotonic() - t0, 2)

    pg = ThrowawayPostgres()
    pg.start()
    try:
        mark("postgres")
        url = pg.create_database()
        up = subprocess.run([sys.executable, "-m", "trunkplan.cli", "db", "upgrade", "--database-url", url],
                            capture_output=True, text=True)
        out["db_upgrade"] = up.returncode
        mark("db_upgrade")
        db_env = {"TRUNKPLAN_DATABASE_URL": url}
        ports = {"a": 8101, "b": 8102, "local": 8103, "lb": 8100}
        logs = {k: open(tmpd / f"{k}.log", "w", buffering=1) for k in ports}  # noqa: SIM115 (the servers' stdout)
        procs.append(_serve(ports["a"], "ray", logs["a"], db_env))
        procs.append(_serve(ports["b"], "ray", logs["b"], db_env))
        procs.append(_serve(ports["local"], "local", logs["local"]))
        conf = render_nginx_conf(f"127.0.0.1:{ports['a']}", f"127.0.0.1:{ports['b']}", f"127.0.0.1:{ports['lb']}")
        (tmpd / "nginx").mkdir()
        (tmpd / "nginx" / "nginx.conf").write_text(conf)
        out["nginx_conf"] = conf
        procs.append(subprocess.Popen(
            ["nginx", "-p", str(tmpd / "nginx"), "-c", str(tmpd / "nginx" / "nginx.conf"), "-g",
             f"daemon off; pid {tmpd / 'nginx' / 'nginx.pid'};"], stdout=logs["lb"], stderr=subprocess.STDOUT,
            start_new_session=True))
        base = {k: f"http://127.0.0.1:{p}" for k, p in ports.items()}
        with httpx.Client(timeout=120) as client:
            _wait_health(client, [base["a"], base["b"], base["local"], base["lb"]], procs,
                         [tmpd / f"{k}.log" for k in ("a", "b", "local", "lb")])
            mark("healthy")
            out["health"] = {k: client.get(f"{base[k]}/v1/health").json() for k in ("a", "local")}
            body = {"planner": "RRTConnect", "time_limit": 5.0, "seed": 3}

            def post_all(where: str) -> list:
                """The cases one after another through one front (the local service or the balancer)."""
                answers = []
                for scene, query in TOPOLOGY_CASES:
                    r = client.post(f"{base[where]}/v1/plans", json={"scene": scene, "query": query, **body})
                    answers.append({"code": r.status_code, "body": r.json(),
                                    "upstream": r.headers.get("x-trunkplan-upstream")})
                return answers

            with ThreadPoolExecutor(2) as ex:  # the local service and the balancer side by side
                local_f, lb_f = ex.submit(post_all, "local"), ex.submit(post_all, "lb")
                out["cases"], out["local"], out["ray"] = TOPOLOGY_CASES, local_f.result(), lb_f.result()
            out["upstreams"] = [r.pop("upstream") for r in out["ray"]]
            mark("planned")
            # an inline scene whose mesh file exists (the outline passes it) but is no mesh: only the build in
            # the planner actor finds out, and the replica's re-parse names the field (the local worker's 422)
            unloadable = {"format": "trunkplan-scene/1", "name": "inline", "robot": "octarm-vi",
                          "obstacles": [{"name": "m", "shape": "mesh", "file": "fig1-hold-tip.yaml",
                                         "position": [5.0, 5.0, 5.0]}]}
            bad = {"scene": unloadable, **POSTURE, **body}
            out["unloadable"] = {}
            for where in ("lb", "local"):
                r = client.post(f"{base[where]}/v1/plans", json=bad)
                out["unloadable"][where] = {"code": r.status_code, "type": r.headers.get("content-type"),
                                            "body": r.json()}
            out["scenes_dir"] = str(locations.scenes_dir())
            mark("unloadable")
            # every plan made through the balancer, read through each replica and the balancer
            ids = [r["body"].get("id") or r["body"].get("plan_id") for r in out["ray"]]
            out["reads"] = {k: [client.get(f"{base[k]}/v1/plans/{i}").status_code for i in ids]
                            for k in ("a", "b", "lb")}
            mark("read")
            # plan() arguments among a request's fields (first, budget): a TypeError (500) on Ray before
            extras = [{"scene": "fig1-hold-tip", "query": "hold-tip-bend-section-2", "seed": 1, "attempts": 2,
                       "first": True},
                      {"scene": "narrow-window", "query": "window-posture", "seed": 1, "budget": 0.05}]
            out["extras"] = {where: [(lambda r: {"code": r.status_code, "status": r.json().get("status"),
                                                 "detail": r.json().get("detail")})(
                                          client.post(f"{base[where]}/v1/plans", json=e)) for e in extras]
                             for where in ("a", "local")}
            # three plans at once on replica a's one actor: two wait in its queue (they were refused after 1 s)
            queued = {"scene": "fig1-hold-tip", "query": "hold-tip-bend-section-2", "planner": "RRTstar",
                      "time_limit": 1.5}
            with ThreadPoolExecutor(3) as ex:
                futures = [ex.submit(client.post, f"{base['a']}/v1/plans", json={**queued, "seed": i})
                           for i in range(3)]
                out["queued"] = [(f.result().status_code, f.result().json().get("status"),
                                  f.result().json().get("detail")) for f in futures]
            mark("queued")
            # a sweep while the two replicas' actors hold both CPUs: it waited with no word, forever
            t = time.monotonic()
            sweep = subprocess.run([sys.executable, "-m", "trunkplan.cli", "scenes", "check",
                                    str(locations.shipped_scenes_dir()), "--ray", os.environ["RAY_ADDRESS"]],
                                   capture_output=True, text=True, timeout=120)
            out["sweep_no_cpu"] = {"code": sweep.returncode, "stderr": sweep.stderr[-2000:],
                                   "elapsed": time.monotonic() - t}
            mark("sweep_no_cpu")
            # a planner actor killed mid-plan, through replica a (b is idle: the only plan running is a's)
            slow = {"scene": "fig1-hold-tip", "query": "hold-tip-bend-section-2", "planner": "RRTstar",
                    "time_limit": 2.0, "seed": 1}
            box: dict = {}

            def post():
                t = time.monotonic()
                r = client.post(f"{base['a']}/v1/plans", json=slow)
                box.update(code=r.status_code, body=r.json(), elapsed=time.monotonic() - t)

            th = threading.Thread(target=post)
            th.start()
            deadline = time.monotonic() + 30
            pids: list[int] = []
            while not pids and time.monotonic() < deadline:
                pids = _plan_actor_pids()
                time.sleep(0.01)
            time.sleep(0.3)
            for pid in pids:
                os.kill(pid, signal.SIGKILL)
            th.join(90)
            out["killed"] = {"pids": pids, "code": box.get("code"), "status": box.get("body", {}).get("status"),
                             "code_field": box.get("body", {}).get("code"), "elapsed": box.get("elapsed"),
                             "trajectory": box.get("body", {}).get("trajectory"),
                             "hung": th.is_alive()}
            mark("killed")
            _end(*procs[1:])  # replica b, the local service and nginx are done: they stop while a recovers
            out["ended"] = {"ray": procs[1].returncode, "local": procs[2].returncode}  # SIGTERM to each group
            # the killed actor's replacement warms up (imports, kernels) before the pool is running again
            settle = time.monotonic() + 90
            while True:
                out["health_after"] = client.get(f"{base['a']}/v1/health").json()
                if out["health_after"]["planner"]["state"] != "recovering" or time.monotonic() > settle:
                    break
                time.sleep(0.1)
            mark("recovered")
    finally:
        _end(*procs)
        pg.stop()
        mark("stopped")
    out["logs"] = {k: (tmpd / f"{k}.log").read_text()[-2000:] for k in ("a", "b", "local", "lb")}
    return out


def _end(*procs) -> None:
    """End processes started here, side by side: SIGTERM to each group (uvicorn shuts its pool down),
    SIGKILL to those still running 10 s later."""
    import contextlib
    import subprocess

    running = [p for p in procs if p.poll() is None]
    for proc in running:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
    deadline = time.monotonic() + 10
    for proc in running:
        try:
            proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _cli(*argv: str) -> dict:
    """``trunkplan ARGV`` in this driver process: exit code, stdout, stderr.

    In-process, not a subprocess: the Ray runs then reuse this driver's connection and its warm
    task workers (a new driver would start new workers, each importing the planner again).
    """
    import contextlib
    import io

    from trunkplan.cli import main

    out, err = io.StringIO(), io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(argv))
    return {"code": code, "stdout": out.getvalue(), "stderr": err.getvalue()[-2000:], "s": time.perf_counter() - t0}


def scenes_check_local_and_ray(folder: str) -> dict:
    """``trunkplan scenes check DIR --json`` locally and with ``--ray``: the two reports."""
    import json

    def check(*extra: str) -> dict:
        r = _cli("scenes", "check", folder, "--json", *extra)
        r["report"] = json.loads(r.pop("stdout")) if r["stdout"].strip() else None
        return r

    return {"local": check(), "ray": check("--ray", os.environ["RAY_ADDRESS"])}


def solution_map_local_and_ray(out: str) -> dict:
    """``render --solution-space --out map.npz`` locally and with ``--ray``: are the arrays the same?"""
    import numpy as np

    def render(name: str, *extra: str) -> dict:
        path = f"{out}/{name}.npz"
        r = _cli("render", "fig1-hold-tip", "--solution-space", "--out", path, "--angles", "12", "--slices", "3",
                 "--link-scales", "1,1.05", "--quiet", *extra)
        return {**r, "path": path}

    local, remote = render("local"), render("ray", "--ray", os.environ["RAY_ADDRESS"])
    same = {}
    if local["code"] == remote["code"] == 0:
        a, b = np.load(local["path"]), np.load(remote["path"])
        same = {k: bool(np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f")) for k in a.files}
    # links the tip cannot be reached with (0.9 of fig1's): one line naming why, as locally, not the
    # tasks' remote tracebacks with the workers' file paths
    bad = [_cli("render", "fig1-hold-tip", "--solution-space", "--out", f"{out}/bad-{k}.npz", "--angles", "12",
                "--slices", "3", "--link-scales", "0.9,1", "--quiet", *extra)
           for k, extra in (("local", ()), ("ray", ("--ray", os.environ["RAY_ADDRESS"])))]
    return {"local": local, "ray": remote, "same": same, "bad": bad}


def many(bodies: list) -> dict:
    """Several bodies in one driver process (one Ray connection, one start-up): ``{name: result}``.

    A body that raises gives ``{"__error__": traceback}`` for its name; the others still run. A body
    that runs several parts on one pool (:func:`two_actor_pool`, :func:`one_actor_pool`) returns
    ``{"__parts__": {part: result}}``: each part is then filed under its own name.
    """
    import traceback

    out = {}
    for name, kwargs in bodies:
        t0 = time.perf_counter()
        try:
            out[name] = globals()[name](**kwargs)
        except Exception:
            out[name] = {"__error__": traceback.format_exc()}
        out.setdefault("__s__", {})[name] = time.perf_counter() - t0
        parts = out[name].pop("__parts__", None) if isinstance(out[name], dict) else None
        if parts is not None:  # a body that ran several parts on one pool: each part by its own name
            out["__s__"].update(parts.pop("__s__", {}))
            out.update(parts)
    return out


def part(results: dict, name: str):
    """One body's result from :func:`many` (raises with the body's traceback when it failed)."""
    if name not in results:  # the body that runs it failed before it
        failed = {k: v["__error__"] for k, v in results.items() if isinstance(v, dict) and "__error__" in v}
        raise AssertionError(f"{name} did not run in the cluster namespace: {failed}")
    r = results[name]
    if isinstance(r, dict) and "__error__" in r:
        raise AssertionError(f"{name} failed in the cluster namespace:\n{r['__error__']}")
    return r


def serve_with_more_actors_than_cpus() -> dict:
    """``serve --planner ray --ray-actors 3`` on the two-CPU cluster: it printed "serving on", waited
    120 s for actors that could not be placed, then a 50-line traceback, exit 3."""
    import subprocess
    import sys

    t = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "trunkplan.cli", "serve", "--port", "8190", "--planner", "ray",
                        "--ray-address", os.environ["RAY_ADDRESS"], "--ray-actors", "3"],
                       capture_output=True, text=True, timeout=120)
    return {"code": p.returncode, "stderr": p.stderr, "stdout": p.stdout, "elapsed": time.monotonic() - t}
