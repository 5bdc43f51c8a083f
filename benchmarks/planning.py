"""Planner benchmark: shipped scenes × planners × runs, against the 3n-D section-space baseline.

``trunkplan bench planning [--runs N] [--planners A,B] [--time-limit S] [--out DIR] [--json]``

Writes one OMPL benchmark log a query (``DIR/<scene>.<query>.log``, OMPL's log format, so
``ompl_benchmark_statistics DIR/*.log -d planning.db`` builds the SQLite database Planner
Arena reads), a JSON summary (``DIR/planning.json``), and prints a table: success rate,
median and 95th-percentile time, path length and clearance, for the redundancy planner and,
side by side in the same process, the baseline with the same planner and checker.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from trunkplan import locations
from trunkplan.planner.result import STATUSES


@dataclass
class Settings:
    """Benchmark settings (results go to files)."""

    scenes: Path = field(default_factory=locations.scenes_dir)
    planners: tuple[str, ...] = ("RRTConnect", "RRT", "KPIECE1", "PRM")
    runs: int = 20
    baseline_runs: int | None = None  # default: runs
    time_limit: float = 1.0
    seed: int = 1
    baseline: bool = True
    out: Path = Path("bench-results/planning")
    only: tuple[str, ...] = ()


@dataclass
class Run:
    status: str
    time: float
    path_length: float | None
    min_clearance: float | None
    max_tip_error: float | None

    @property
    def solved(self) -> bool:
        return self.status == "SUCCESS"


@dataclass
class Cell:
    scene: str
    query: str
    mode: str
    robot: str
    planner: str
    method: str  # "redundancy" or "baseline-3nD"
    runs: list[Run] = field(default_factory=list)

    def summary(self) -> dict:
        t = np.array([r.time for r in self.runs])
        ok = [r for r in self.runs if r.solved]

        def med(key):
            vals = [getattr(r, key) for r in ok if getattr(r, key) is not None]
            return float(np.median(vals)) if vals else None

        return {
            "scene": self.scene,
            "query": self.query,
            "mode": self.mode,
            "robot": self.robot,
            "planner": self.planner,
            "method": self.method,
            "runs": len(self.runs),
            "success_rate": len(ok) / max(1, len(self.runs)),
            "success_within_1s": sum(r.time <= 1.0 for r in ok) / max(1, len(self.runs)),
            "median_time": float(np.median(t)) if len(t) else None,
            "p95_time": float(np.percentile(t, 95)) if len(t) else None,
            "median_path_length": med("path_length"),
            "median_min_clearance": med("min_clearance"),
            "median_max_tip_error": med("max_tip_error"),
            "statuses": sorted({r.status for r in self.runs}),
        }


def _ours(scene, query, planner, tl, seed) -> Run:
    from trunkplan.planner.plan import plan

    res = plan(scene, dataclasses.replace(query, planner=planner, time_limit=tl), seed=seed)
    m = res.metrics
    return Run(res.status, m["planning_time"], m["path_length"], m["min_clearance"], m["max_tip_error"])


def _baseline(scene, query, planner, tl, seed) -> Run:
    from trunkplan.planner.plan import checker_for

    from ._baseline9d import baseline_plan

    r = baseline_plan(scene, query, checker_for(scene), planner, tl, seed)
    return Run(r.status, r.time, r.path_length, r.min_clearance, r.max_tip_error)


STATUS_ENUM = STATUSES  # OMPL log enum order: the planner's statuses, SUCCESS first


def write_ompl_log(path: Path, experiment: str, cells: list[Cell], settings: Settings, total: float) -> None:
    """One experiment in OMPL's benchmark log format (what ompl::tools::Benchmark::saveResultsToFile writes)."""
    from importlib.metadata import version

    lines = [
        f"OMPL version {version('ompl')}",
        f"Experiment {experiment}",
        "1 experiment properties",
        f"mode VARCHAR(32) = {cells[0].mode if cells else 'none'}",
        f"Running on {socket.gethostname()}",
        f"Starting at {time.strftime('%Y-%m-%d %H:%M:%S')}",
        "<<<|",
        f"trunkplan planning benchmark: {experiment}; time limit {settings.time_limit} s; "
        f"redundancy planner (trunkplan) vs 3n-D section-space baseline",
        "|>>>",
        "<<<|",
        f"{platform.processor() or platform.machine()}",
        "|>>>",
        f"{settings.seed} is the random seed",
        f"{settings.time_limit} seconds per run",
        "8192 MB per run",
        f"{settings.runs} runs per planner",
        f"{total:.3f} seconds spent to collect the data",
        "1 enum types",
        "status|" + "|".join(STATUS_ENUM),
        f"{len(cells)} planners",
    ]
    for c in cells:
        lines += [
            f"{c.method}_{c.planner}",
            "0 common properties",
            "6 properties for each run",
            "time REAL",
            "solved BOOLEAN",
            "status ENUM",
            "path_length REAL",
            "min_clearance REAL",
            "max_tip_error REAL",
            f"{len(c.runs)} runs",
        ]
        for r in c.runs:
            vals = [f"{r.time:.6f}", "1" if r.solved else "0", str(STATUS_ENUM.index(r.status))]
            vals += ["nan" if v is None else f"{v:.6g}" for v in (r.path_length, r.min_clearance, r.max_tip_error)]
            lines.append("; ".join(vals) + "; ")
        lines.append(".")
    path.write_text("\n".join(lines) + "\n")


def _queries(settings: Settings):
    from trunkplan.planner.scene import load_scene

    for f in sorted(settings.scenes.glob("*.yaml")):
        scene = load_scene(f)
        for q in scene.queries:
            feasible = q.expect is None or q.expect.status == "SUCCESS"
            name = f"{scene.name}.{q.name}"
            if feasible and (not settings.only or any(o in name for o in settings.only)):
                yield scene, q


def run_benchmark(settings: Settings, progress=None) -> list[Cell]:
    settings.out.mkdir(parents=True, exist_ok=True)
    all_cells: list[Cell] = []
    for scene, q in _queries(settings):
        cells, t0 = [], time.perf_counter()
        _ours(scene, q, "RRTConnect", settings.time_limit, settings.seed)  # warm-up: imports, checker, caches
        for planner in settings.planners:
            methods = [("redundancy", _ours)]
            if settings.baseline and q.mode in (
                "goal",
                "self_motion",
            ):  # no motion in posture; follow needs constraints
                methods.append(("baseline-3nD", _baseline))
            for method, fn in methods:
                cell = Cell(scene.name, q.name, q.mode, scene.robot.name, planner, method)
                n_runs = settings.runs if method == "redundancy" else (settings.baseline_runs or settings.runs)
                for i in range(n_runs):
                    cell.runs.append(fn(scene, q, planner, settings.time_limit, settings.seed + i))
                    if progress:
                        progress(f"{scene.name}.{q.name} {planner} {method} run {i + 1}/{n_runs}")
                cells.append(cell)
        write_ompl_log(
            settings.out / f"{scene.name}.{q.name}.log",
            f"{scene.name}.{q.name}",
            cells,
            settings,
            time.perf_counter() - t0,
        )
        all_cells += cells
    return all_cells


_SCENES: dict[str, object] = {}


def _run_spec(scene_file: str, query: str, method: str, planner: str, tl: float, seed: int) -> Run:
    """One run named by file and query, in any process (a Ray task): each process loads a scene once."""
    from trunkplan.planner.scene import load_scene

    scene = _SCENES.get(scene_file)
    if scene is None:
        scene = _SCENES[scene_file] = load_scene(Path(scene_file))
    fn = _ours if method == "redundancy" else _baseline
    return fn(scene, scene.query(query), planner, tl, seed)


def run_benchmark_ray(settings: Settings, address: str | None, progress=None) -> list[Cell]:
    """:func:`run_benchmark` with every run a Ray task (``trunkplan.cluster.sweep``): the same cells,
    runs and OMPL logs for the same seeds; only the times differ."""
    from trunkplan.cluster.sweep import fan_out

    settings.out.mkdir(parents=True, exist_ok=True)
    groups, specs, owners = [], [], []
    for scene, q in _queries(settings):
        cells = []
        for planner in settings.planners:
            methods = ["redundancy"]
            if settings.baseline and q.mode in ("goal", "self_motion"):
                methods.append("baseline-3nD")
            for method in methods:
                cell = Cell(scene.name, q.name, q.mode, scene.robot.name, planner, method)
                n_runs = settings.runs if method == "redundancy" else (settings.baseline_runs or settings.runs)
                for i in range(n_runs):
                    specs.append((str(scene.path), q.name, method, planner, settings.time_limit, settings.seed + i))
                    owners.append(cell)
                cells.append(cell)
        groups.append((scene, q, cells))
    t0 = time.perf_counter()
    runs = fan_out(_run_spec, specs, address=address,
                   progress=(lambda done, total: progress(f"ray: run {done}/{total}")) if progress else None)
    for cell, run in zip(owners, runs, strict=True):
        cell.runs.append(run)
    total = time.perf_counter() - t0
    for scene, q, cells in groups:
        write_ompl_log(settings.out / f"{scene.name}.{q.name}.log", f"{scene.name}.{q.name}", cells, settings, total)
    return [c for _, _, cells in groups for c in cells]


def _table(summaries: list[dict]) -> str:
    head = (
        f"{'query':34s} {'mode':11s} {'planner':10s} {'method':12s} {'succ':>5s} {'<=1s':>5s} "
        f"{'med t[ms]':>9s} {'p95[ms]':>8s} {'len[m]':>7s} {'clear[m]':>8s} {'tipErr':>8s} {'ratio':>6s}"
    )
    rows = [head, "-" * len(head)]
    ours = {(s["scene"], s["query"], s["planner"]): s for s in summaries if s["method"] == "redundancy"}
    for s in summaries:
        ratio = ""
        if s["method"] == "baseline-3nD":
            o = ours.get((s["scene"], s["query"], s["planner"]))
            if o and o["median_time"]:
                ratio = f"{s['median_time'] / o['median_time']:.1f}x"

        def f(v, scale=1.0, fmt="{:.3f}"):
            return "-" if v is None else fmt.format(v * scale)

        rows.append(
            f"{s['scene'] + '.' + s['query']:34.34s} {s['mode']:11s} {s['planner']:10s} {s['method']:12s} "
            f"{s['success_rate']:5.0%} {s['success_within_1s']:5.0%} {f(s['median_time'], 1e3, '{:.1f}'):>9s} "
            f"{f(s['p95_time'], 1e3, '{:.1f}'):>8s} {f(s['median_path_length']):>7s} "
            f"{f(s['median_min_clearance'], 1, '{:.4f}'):>8s} {f(s['median_max_tip_error'], 1, '{:.1e}'):>8s} "
            f"{ratio:>6s}"
        )
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="trunkplan bench planning", description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=Settings.runs)
    p.add_argument("--baseline-runs", type=int, help="runs of the baseline (default: --runs)")
    p.add_argument("--planners", default=",".join(Settings.planners), help="comma-separated planner names")
    p.add_argument("--time-limit", type=float, default=Settings.time_limit)
    p.add_argument("--seed", type=int, default=Settings.seed)
    p.add_argument("--scenes", type=Path, default=None)
    p.add_argument("--out", type=Path, default=Settings.out)
    p.add_argument("--only", default="", help="comma-separated substrings of scene.query names to run")
    p.add_argument("--no-baseline", action="store_true")
    p.add_argument("--json", action="store_true", help="print only the JSON summary on stdout")
    p.add_argument("--ray", metavar="ADDRESS", help="run every run as a Ray task on this cluster (auto, HOST:PORT, "
                   "ray://HOST:PORT); needs the [ray] extra")
    args = p.parse_args(argv)
    from trunkplan.planner.registry import planner_spec

    planners = tuple(x for x in args.planners.split(",") if x)
    try:
        for name in planners:
            planner_spec(name)
    except ValueError as exc:
        print(f"trunkplan bench planning: error: {exc}", file=sys.stderr)
        return 2
    settings = Settings(
        locations.user_path(args.scenes) if args.scenes else locations.scenes_dir(),
        planners,
        args.runs,
        args.baseline_runs,
        args.time_limit,
        args.seed,
        not args.no_baseline,
        args.out,
        tuple(x for x in args.only.split(",") if x),
    )
    from rich.console import Console

    err = Console(stderr=True)
    with err.status("benchmarking") as status:
        if args.ray:
            cells = run_benchmark_ray(settings, args.ray, progress=lambda msg: status.update(msg))
        else:
            cells = run_benchmark(settings, progress=lambda msg: status.update(msg))
    summaries = [c.summary() for c in cells]
    doc = {
        "settings": {k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(settings).items()},
        "results": summaries,
    }
    (settings.out / "planning.json").write_text(json.dumps(doc, indent=1))
    if args.json:
        print(json.dumps(doc))
    else:
        print(_table(summaries))
        print(
            f"\nOMPL logs and planning.json in {settings.out}; "
            f"build the Planner Arena database with: ompl_benchmark_statistics {settings.out}/*.log -d planning.db"
        )
    sys.stdout.flush()
    return 0
