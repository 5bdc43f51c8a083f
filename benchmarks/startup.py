"""Cold start: a one-shot ``trunkplan plan``, the first plan after ``trunkplan serve`` starts, memory.

Side by side in one run, so a busy machine shows as a slow baseline and not as a regression:

* one-shot: ``python -m trunkplan.cli plan SCENE --json`` against ``python -c pass`` (the
  interpreter's own start), alternating, wall time and CPU time (user + system) of the child;
  then one ``python -X importtime`` run of the same command, summed by top-level package, and
  the heavy packages the command must not import (fastapi, viser, matplotlib, sqlalchemy, ray, scipy, …);
* serve: a ``trunkplan serve`` subprocess (1 worker); time until ``GET /v1/health/ready`` says
  200, then the first ``POST /v1/plans`` of a shipped scene against the median of later ones;
* memory: resident set (``VmRSS`` from ``/proc``) of the service process and of its planning
  worker after the first plan (against a bare interpreter's), and what importing each heavy
  package adds to a fresh interpreter.

Every target row prints goal, measured value, its same-run baseline and met / NO; the load
average at the start and the end of the run is a row too (absolute figures mean little on a busy
machine), and the collision kernels' mode (``aot``: compiled ahead of time, no numba import;
``jit``: numba) is reported, since it decides whether numba is on the plan path.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

from trunkplan.benchmarks.common import Report, count, parser
from trunkplan.benchmarks.service import _free_port

SCENE = "quad-curl"
QUERY = "turn-the-chain"  # its first query (self-motion)
#: Packages a plan on the command line must not import (only the service, viewer and store need them).
NOT_ON_PLAN_PATH = ("fastapi", "uvicorn", "viser", "matplotlib", "sqlalchemy", "ray", "trimesh", "numba", "llvmlite",
                    "scipy")
#: Packages whose import cost (resident memory, time) the memory table lists, in import order.
PACKAGES = ("numpy", "pydantic", "yaml", "fcl", "ompl", "trunkplan.planner.kernels", "toppra", "scipy.interpolate",
            "trimesh", "fastapi", "sqlalchemy", "alembic", "uvicorn", "numba")


def _timed(cmd: list[str], env: dict) -> tuple[float, float, int]:
    """Wall and CPU (user + sys) seconds of a child process, and its exit code."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    return wall, usage.ru_utime + usage.ru_stime, proc.returncode


def one_shot(report: Report, rounds: int, env: dict, against: str | None = None) -> None:
    """The one-shot plan against ``python -c pass``, alternating; with ``against`` (another tree's
    PYTHONPATH, e.g. main's) that tree's one-shot plan too, in the same rounds (an A/B)."""
    plan_cmd = [sys.executable, "-m", "trunkplan.cli", "plan", SCENE, "--json"]
    base_cmd = [sys.executable, "-c", "pass"]
    other_env = None if against is None else {**env, "PYTHONPATH": against}
    # the OS file cache and trunkplan's bytecode (written even where PYTHONDONTWRITEBYTECODE is set, as an
    # install compiles it): the second run of an install is the figure
    for e in (env, other_env):
        if e is not None:
            _timed(plan_cmd, {k: v for k, v in e.items() if k != "PYTHONDONTWRITEBYTECODE"})
    # the cache of built scenes (planner/scene_cache.py) holds the scene after the first run; "off" is a
    # miss every time (the document validated with pydantic, as on a first run or a changed scene)
    miss_env = {**env, "TRUNKPLAN_SCENE_CACHE": "off"}
    base, plan, other, miss = [], [], [], []
    for _ in range(rounds):
        base.append(_timed(base_cmd, env))
        plan.append(_timed(plan_cmd, env))
        miss.append(_timed(plan_cmd, miss_env))
        if other_env is not None:
            other.append(_timed(plan_cmd, other_env))
    if any(code != 0 for *_, code in plan + other + miss):
        raise RuntimeError(f"trunkplan plan {SCENE} failed")
    bw, bc = statistics.median(w for w, _, _ in base), statistics.median(c for _, c, _ in base)
    pw, pc = statistics.median(w for w, _, _ in plan), statistics.median(c for _, c, _ in plan)
    report.row(case="python -c pass (baseline)", runs=rounds, wall_s=bw, cpu_s=bc, ratio=1.0)
    mw, mc = statistics.median(w for w, _, _ in miss), statistics.median(c for _, c, _ in miss)
    report.row(case=f"trunkplan plan {SCENE} --json (scene cached)", runs=rounds, wall_s=pw, cpu_s=pc, ratio=pw / bw)
    report.row(case="plan minus baseline", wall_s=pw - bw, cpu_s=pc - bc)
    report.row(case=f"trunkplan plan {SCENE} --json, scene cache off (a miss)", runs=rounds, wall_s=mw, cpu_s=mc,
               ratio=mw / bw)
    report.meta["one_shot"] = {"baseline_wall_s": bw, "baseline_cpu_s": bc, "plan_wall_s": pw, "plan_cpu_s": pc,
                               "plan_minus_baseline_s": pw - bw, "miss_wall_s": mw, "miss_cpu_s": mc}
    if other:
        ow, oc = statistics.median(w for w, _, _ in other), statistics.median(c for _, c, _ in other)
        report.row(case=f"trunkplan plan {SCENE} --json, PYTHONPATH={against}", runs=rounds, wall_s=ow, cpu_s=oc,
                   ratio=ow / bw, this_vs_that_wall=pw / ow, this_vs_that_cpu=pc / oc)
        report.meta["one_shot"].update(against=against, against_wall_s=ow, against_cpu_s=oc)
    report.target(f"one-shot plan {SCENE} --json, wall [s] (scene cached)", "<= 0.4", pw, pw <= 0.4, baseline=bw)
    report.target(f"one-shot plan {SCENE} --json, wall [s] (cache miss)", "<= 0.4", mw, mw <= 0.4, baseline=bw)


def import_breakdown(report: Report, env: dict, top: int = 12) -> None:
    """``python -X importtime`` of the one-shot command, self time summed by top-level package."""
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "trunkplan.cli", "plan", SCENE, "--json"],
                         env=env, capture_output=True, text=True, timeout=300).stderr
    by_root: dict[str, float] = {}
    names = set()
    for line in out.splitlines():
        if not line.startswith("import time:") or "|" not in line:
            continue
        self_us, _cumulative, name = line.split(":", 1)[1].split("|")
        if not self_us.strip().isdigit():
            continue
        mod = name.strip()
        names.add(mod)
        root = mod.split(".")[0]
        by_root[root] = by_root.get(root, 0.0) + int(self_us) / 1e6
    total = sum(by_root.values())
    rows = sorted(by_root.items(), key=lambda kv: -kv[1])[:top]
    for root, secs in rows:
        report.row(case=f"import {root}", import_s=secs, share=secs / total if total else 0.0)
    report.row(case="import (all modules)", import_s=total, share=1.0)
    heavy = sorted({n.split(".")[0] for n in names} & set(NOT_ON_PLAN_PATH))
    report.meta["importtime"] = {"total_s": total, "by_package_s": dict(rows), "heavy_imported": heavy}
    report.target("heavy packages on the plan path", "none of " + ", ".join(NOT_ON_PLAN_PATH),
                  ", ".join(heavy) or "none", not heavy)


def _rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, IndexError, ValueError):
                continue
    return out


def _request(url: str, body: dict | None = None, timeout: float = 120) -> tuple[int, dict]:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data, {"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"{}")


def _start(env: dict, data_dir: str, scenes_dir: str | None = None) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    cmd = [sys.executable, "-m", "trunkplan.cli", "serve", "--port", str(port), "--workers", "1",
           "--data-dir", data_dir, *(("--scenes-dir", scenes_dir) if scenes_dir else ())]
    proc = subprocess.Popen(cmd, env={**env, "TRUNKPLAN_WARM_UP": "1"}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    return proc, f"http://127.0.0.1:{port}"


def _wait_ready(proc: subprocess.Popen, url: str, t0: float) -> tuple[float | None, int]:
    """Poll ``/v1/health/ready`` until 200: (seconds until it first answered, 503 answers seen)."""
    not_ready, up = 0, None
    while True:
        if proc.poll() is not None:
            raise RuntimeError("trunkplan serve exited during start-up")
        if time.perf_counter() - t0 > 300:
            raise RuntimeError("trunkplan serve was not ready within 300 s")
        try:
            code, _ = _request(url + "/v1/health/ready", timeout=2)
        except OSError:
            time.sleep(0.05)
            continue
        up = up or time.perf_counter() - t0
        if code == 200:
            return up, not_ready
        not_ready += 1
        time.sleep(0.05)


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()


def serve_without_geometry(report: Report, env: dict) -> None:
    """The service process when no scene of its folder has a mesh or a point cloud (its catalog
    then never imports trimesh): what the app itself costs, the first plan against later ones."""
    import shutil
    import tempfile

    from trunkplan import locations

    shipped = locations.shipped_scenes_dir()
    with tempfile.TemporaryDirectory(prefix="trunkplan-bench-") as tmp:
        scenes = Path(tmp) / "scenes"
        scenes.mkdir()
        shutil.copy(shipped / f"{SCENE}.yaml", scenes)
        shutil.copytree(locations.robots_dir(shipped), scenes / "robots")
        proc, url = _start(env, str(Path(tmp) / "data"), str(scenes))
        try:
            _wait_ready(proc, url, time.perf_counter())
            body = {"scene": SCENE, "query": QUERY, "seed": 1}
            for _ in range(4):
                code, doc = _request(url + "/v1/plans", body)
                if code != 200:
                    raise RuntimeError(f"POST /v1/plans answered {code}: {doc}")
            server = _rss_mib(proc.pid)
            workers = [_rss_mib(p) for p in _children(proc.pid)]
        finally:
            _stop(proc)
    report.row(case=f"memory: service process, folder of {SCENE} only (no meshes)", rss_mib=server)
    report.row(case=f"memory: planning worker, folder of {SCENE} only", rss_mib=max(workers) if workers else None)
    report.meta["serve_without_geometry"] = {"service_rss_mib": server, "worker_rss_mib": workers}


def serve(report: Report, later: int, env: dict) -> None:
    import tempfile

    tmp = tempfile.TemporaryDirectory(prefix="trunkplan-bench-")
    t0 = time.perf_counter()
    proc, url = _start(env, tmp.name)
    try:
        up, not_ready = _wait_ready(proc, url, t0)
        ready_s = time.perf_counter() - t0
        body = {"scene": SCENE, "query": QUERY, "seed": 1}
        times = []
        for _ in range(1 + later):
            t = time.perf_counter()
            code, doc = _request(url + "/v1/plans", body)
            times.append(time.perf_counter() - t)
            if code != 200:
                raise RuntimeError(f"POST /v1/plans answered {code}: {doc}")
        first, warm = times[0], statistics.median(times[1:])
        report.row(case="serve: listening", wall_s=up)
        report.row(case="serve: ready (/v1/health/ready 200)", wall_s=ready_s, not_ready_answers=not_ready)
        report.row(case=f"serve: later plans of {SCENE} (baseline)", runs=later, wall_s=warm, ratio=1.0)
        report.row(case=f"serve: first plan of {SCENE}", runs=1, wall_s=first, ratio=first / warm)
        report.target("first plan after serve is ready [s]", "<= 0.150", first, first <= 0.150, baseline=warm)
        server = _rss_mib(proc.pid)
        workers = [_rss_mib(p) for p in _children(proc.pid)]
        worker = max(workers) if workers else float("nan")
        report.row(case="memory: service process", rss_mib=server)
        report.row(case="memory: planning worker after its first plans", rss_mib=worker)
        bare = _bare_rss(env)
        report.target("service process resident [MiB]", "<= 100", server, server <= 100, baseline=bare)
        report.target("planning worker resident [MiB]", "<= 150", worker, worker <= 150, baseline=bare)
        report.meta["serve"] = {"ready_s": ready_s, "first_plan_s": first, "later_plan_median_s": warm,
                                "service_rss_mib": server, "worker_rss_mib": workers}
    finally:
        _stop(proc)
        tmp.cleanup()


def _bare_rss(env: dict) -> float:
    """Resident MiB of a bare interpreter (the memory targets' baseline)."""
    out = subprocess.run([sys.executable, "-c", _MEASURE], env=env, capture_output=True, text=True, timeout=60,
                         check=True).stdout
    return json.loads(out)[0][1]


def kernel_mode(env: dict) -> str:
    """``aot`` or ``jit``: how the collision kernels are served (planner/kernels.py)."""
    out = subprocess.run([sys.executable, "-c", "from trunkplan.planner import kernels; print(kernels.MODE)"],
                         env=env, capture_output=True, text=True, timeout=600)
    return out.stdout.strip() or "unknown"


def _load() -> str:
    return " / ".join(f"{x:.2f}" for x in os.getloadavg())


_MEASURE = r"""
import importlib, json, sys, time
def rss():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
out = [("python", rss(), 0.0)]
for name in sys.argv[1:]:
    t = time.perf_counter()
    if name == "toppra":  # as a plan imports it, without matplotlib and scipy (planner/timing.py)
        from trunkplan.planner.timing import _import_toppra
        _import_toppra()
    else:
        importlib.import_module(name)
    out.append((name, rss(), time.perf_counter() - t))
print(json.dumps(out))
"""


def module_costs(report: Report, env: dict) -> None:
    """Resident memory each heavy package adds, imported one after another into one fresh interpreter."""
    out = subprocess.run([sys.executable, "-c", _MEASURE, *PACKAGES], env=env, capture_output=True, text=True,
                         timeout=300, check=True).stdout
    steps = json.loads(out)
    prev = steps[0][1]
    report.row(case="memory: python -c pass", rss_mib=prev)
    for name, rss, secs in steps[1:]:
        report.row(case=f"memory: + import {name}", rss_mib=rss, added_mib=rss - prev, import_s=secs)
        prev = rss


def _tree(text: str) -> str:
    """``--against``: a trunkplan tree (a PYTHONPATH entry holding a ``trunkplan`` package)."""
    import argparse

    if not (Path(text) / "trunkplan").is_dir():
        raise argparse.ArgumentTypeError(f"{text}: expected a folder that holds a trunkplan package "
                                         "(a PYTHONPATH entry)")
    return text


def main(argv: list[str] | None = None) -> int:
    p = parser("startup", __doc__.splitlines()[0])
    p.add_argument("--rounds", type=count(1, 100), default=None,
                   help="one-shot runs of each command (default 7, quick 3)")
    p.add_argument("--no-serve", action="store_true", help="skip the service part")
    p.add_argument("--against", metavar="PYTHONPATH", type=_tree,
                   help="also time the one-shot plan of another trunkplan tree (its PYTHONPATH), alternating")
    args = p.parse_args(argv)
    rounds = args.rounds if args.rounds is not None else (3 if args.quick else 7)
    env = dict(os.environ)
    report = Report("startup")
    start_load = _load()
    mode = kernel_mode(env)  # builds the ahead-of-time kernels first if they are missing
    report.row(case="collision kernels", mode=mode)
    report.meta["kernels"] = mode
    one_shot(report, rounds, env, args.against)
    import_breakdown(report, env)
    if not args.no_serve:
        serve(report, 3 if args.quick else 7, env)
        serve_without_geometry(report, env)
        module_costs(report, env)
    end_load = _load()
    report.row(case="load average 1/5/15 min, at start", load=start_load)
    report.row(case="load average 1/5/15 min, at end", load=end_load)
    report.meta["loadavg"] = {"start": start_load, "end": end_load, "cores": os.cpu_count()}
    report.emit(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
