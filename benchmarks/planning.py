"""Planner benchmark: shipped scenes × planners × runs, against the 3n-D section-space baseline.

``trunkplan bench planning [--quick] [--runs N] [--planners A,B] [--time-limit S] [--scenes DIR]
[--only TEXT] [--out DIR] [--json]``

Writes one OMPL benchmark log a query (``DIR/<scene>.<query>.log``, OMPL's log format, so
``ompl_benchmark_statistics DIR/*.log -d planning.db`` builds the SQLite database Planner
Arena reads), a JSON summary (``DIR/planning.json``), and prints a table: success rate,
median and 95th-percentile time, path length and clearance, for the redundancy planner and,
side by side in the same process, the baseline with the same planner and checker.

``--quick`` is a smoke run of the whole benchmark (:data:`QUICK`: two planners, two runs
each, short time limits). Finding no work is bad input (exit 2): a scenes folder that does
not exist or holds no scene file, or no feasible query matching ``--only``.

What the logs hold, so Planner Arena shows every plot:

* a run counts as solved only when it finished within the time limit (the same rule for
  both methods: a baseline run whose IK, search and finishing took longer is ``TIMED_OUT``);
* ``min_clearance`` is left out of the log of a scene without obstacles (the clearance is
  infinite there: OMPL's reader stores ``inf`` as missing); an unsolved run has no path, so its
  ``path_length``, ``min_clearance`` and ``max_tip_error`` are empty (missing), as OMPL writes them;
* ``N runs per planner`` is the number of runs of every planner in the log; when the baseline
  makes a different number of runs (``--baseline-runs``) it gets a log of its own,
  ``DIR/<scene>.<query>.baseline-3nD.log``;
* each planner's settings are its common properties: the method, time limit and objective,
  and OMPL's parameters of the planner (their defaults, with which both methods run;
  ``range = 0`` means OMPL chooses the range from the state space).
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
from trunkplan.benchmarks import common
from trunkplan.formats import PlanStatus

#: ``--quick``: the settings of a smoke run (about a minute for the shipped scenes on two cores).
QUICK = {"planners": ("RRTConnect", "KPIECE1"), "runs": 2, "baseline_runs": 2, "time_limit": 0.5}


class NoWork(Exception):
    """The benchmark found nothing to run (bad input: exit 2)."""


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

    def within(self, time_limit: float) -> Run:
        """This run, unsolved (``TIMED_OUT``, no path) when it took longer than ``time_limit``."""
        if self.solved and self.time > time_limit:
            return Run("TIMED_OUT", self.time, None, None, None)
        return self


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

        def med(key):  # None when no solved run has a finite value (JSON has no infinity)
            vals = [v for r in ok if (v := getattr(r, key)) is not None and np.isfinite(v)]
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
    return Run(str(res.status), m["planning_time"], m["path_length"], m["min_clearance"],
               m["max_tip_error"]).within(tl)


def _baseline(scene, query, planner, tl, seed) -> Run:
    from trunkplan.planner.plan import checker_for

    from ._baseline9d import baseline_plan

    r = baseline_plan(scene, query, checker_for(scene), planner, tl, seed)
    return Run(r.status, r.time, r.path_length, r.min_clearance, r.max_tip_error).within(tl)


STATUS_ENUM = tuple(str(s) for s in PlanStatus)  # OMPL log enum order: the planner's statuses, SUCCESS first

#: OMPL planner parameters (OMPL's names) and the getters that read them; a planner logs those it has.
OMPL_PARAMS = {
    "range": "getRange",
    "goal_bias": "getGoalBias",
    "intermediate_states": "getIntermediateStates",
    "max_nearest_neighbors": "getMaxNearestNeighbors",
    "border_fraction": "getBorderFraction",
    "failed_expansion_score_factor": "getFailedExpansionCellScoreFactor",
    "min_valid_path_fraction": "getMinValidPathFraction",
    "rewire_factor": "getRewireFactor",
    "use_k_nearest": "getKNearest",
    "delay_collision_checking": "getDelayCC",
    "informed_sampling": "getInformedSampling",
    "samples_per_batch": "getSamplesPerBatch",
    "prune_threshold": "getPruneThreshold",
}

_PARAMS_CACHE: dict[str, dict[str, str]] = {}


def ompl_planner_params(name: str) -> dict[str, str]:
    """OMPL's parameters of planner ``name`` as the benchmark runs it (its defaults), values as text."""
    if name not in _PARAMS_CACHE:
        from ompl import base as ob
        from trunkplan.planner.problem import compound_space
        from trunkplan.planner.registry import planner_spec

        space = compound_space(np.array([[0.0, 1.0]]), 1)
        si = ob.SpaceInformation(space)
        si.setStateValidityChecker(lambda state: True)
        si.setup()
        planner = planner_spec(name).create(si, space)
        params = {}
        for param, getter in OMPL_PARAMS.items():
            if hasattr(planner, getter):
                value = getattr(planner, getter)()
                params[param] = str(int(value)) if isinstance(value, bool) else f"{value:g}"
        _PARAMS_CACHE[name] = params
    return _PARAMS_CACHE[name]


def planner_properties(cell: Cell, time_limit: float) -> dict[str, str]:
    """The common properties of a planner in the log: its settings."""
    from trunkplan.planner.objectives import objective

    own = {
        "method": cell.method,
        "planner": cell.planner,
        "time_limit": f"{time_limit:g}",
        "objective": objective(None, cell.mode).name if cell.method == "redundancy" else "length",
    }
    return own | ompl_planner_params(cell.planner)


def _value(v: float | None) -> str:
    """A run's value in the log: empty (missing) when there is none or it is not finite, never ``inf``."""
    return "" if v is None or not np.isfinite(v) else f"{v:.6g}"


def write_ompl_log(path: Path, experiment: str, cells: list[Cell], settings: Settings, total: float,
                   clearance: bool = True) -> None:
    """One experiment in OMPL's benchmark log format (what ompl::tools::Benchmark::saveResultsToFile writes).

    Every cell has the same number of runs (the log's ``runs per planner``); ``clearance``
    False leaves ``min_clearance`` out (a scene without obstacles).
    """
    from importlib.metadata import version

    counts = {len(c.runs) for c in cells}
    if len(counts) > 1:
        raise ValueError(f"one OMPL log holds planners of one run count, got {sorted(counts)}")
    runcount = counts.pop() if counts else 0
    values = ["path_length", "min_clearance", "max_tip_error"] if clearance else ["path_length", "max_tip_error"]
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
        f"{runcount} runs per planner",
        f"{total:.3f} seconds spent to collect the data",
        "1 enum types",
        "status|" + "|".join(STATUS_ENUM),
        f"{len(cells)} planners",
    ]
    for c in cells:
        common = planner_properties(c, settings.time_limit)
        lines += [f"{c.method}_{c.planner}", f"{len(common)} common properties"]
        lines += [f"{k} = {v}" for k, v in sorted(common.items())]
        lines += [f"{3 + len(values)} properties for each run", "time REAL", "solved BOOLEAN", "status ENUM"]
        lines += [f"{v} REAL" for v in values]
        lines.append(f"{len(c.runs)} runs")
        for r in c.runs:
            vals = [f"{r.time:.6f}", "1" if r.solved else "0", str(STATUS_ENUM.index(r.status))]
            vals += [_value(getattr(r, v)) for v in values]
            lines.append("; ".join(vals) + "; ")
        lines.append(".")
    path.write_text("\n".join(lines) + "\n")


def queries(settings: Settings) -> list:
    """The (scene, query) pairs to run: feasible queries of the scene files matching ``only``.

    Raises :class:`NoWork` when there are none, naming why; a bad scene file raises its
    InputError.
    """
    from trunkplan.planner.scene import load_scene

    folder = settings.scenes
    if not folder.is_dir():
        raise NoWork(f"--scenes: {folder}: no such folder")
    files = sorted(folder.glob("*.yaml"))
    if not files:
        raise NoWork(f"--scenes: {folder}: no scene files (*.yaml) in the folder")
    out = []
    for f in files:
        scene = load_scene(f)
        for q in scene.queries:
            feasible = q.mode != "live" and (q.expect is None or q.expect.status == "SUCCESS")
            name = f"{scene.name}.{q.name}"
            if feasible and (not settings.only or any(o in name for o in settings.only)):
                out.append((scene, q))
    if not out:
        what = f" matching --only {','.join(settings.only)}" if settings.only else ""
        raise NoWork(f"no feasible query{what} in the {len(files)} scene files of {folder}")
    return out


def run_benchmark(settings: Settings, progress=None) -> list[Cell]:
    """Run every query (raises :class:`NoWork` when there is none); write one OMPL log a query."""
    work = queries(settings)
    settings.out.mkdir(parents=True, exist_ok=True)
    all_cells: list[Cell] = []
    for scene, q in work:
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
        _write_logs(settings, scene, q, cells, time.perf_counter() - t0)
        all_cells += cells
    return all_cells


def _write_logs(settings: Settings, scene, q, cells: list[Cell], total: float) -> None:
    """One OMPL log a query, or one a method when their run counts differ (the baseline apart)."""
    experiment = f"{scene.name}.{q.name}"
    clearance = bool(scene.obstacles)
    if len({len(c.runs) for c in cells}) == 1:
        write_ompl_log(settings.out / f"{experiment}.log", experiment, cells, settings, total, clearance)
        return
    for method in dict.fromkeys(c.method for c in cells):
        name = experiment if method == "redundancy" else f"{experiment}.{method}"
        write_ompl_log(settings.out / f"{name}.log", name, [c for c in cells if c.method == method],
                       settings, total, clearance)


_SCENES: dict[str, object] = {}
_WARMED: set[tuple[str, str]] = set()


def _run_spec(scene_file: str, query: str, method: str, planner: str, tl: float, seed: int) -> Run:
    """One run named by file and query, in any process (a Ray task): each process loads a scene once,
    and warms up on a query once before its first measured run, as :func:`run_benchmark` does (else a
    fresh worker's imports, checker and kernels count in that run's time, and can push it past the limit)."""
    from trunkplan.planner.scene import load_scene

    scene = _SCENES.get(scene_file)
    if scene is None:
        scene = _SCENES[scene_file] = load_scene(Path(scene_file))
    q = scene.query(query)
    if (scene_file, query) not in _WARMED:
        _ours(scene, q, "RRTConnect", tl, seed)  # the local run's warm-up: imports, checker, caches
        _WARMED.add((scene_file, query))
    fn = _ours if method == "redundancy" else _baseline
    return fn(scene, q, planner, tl, seed)


def run_benchmark_ray(settings: Settings, address: str | None, progress=None) -> list[Cell]:
    """:func:`run_benchmark` with every run a Ray task (``trunkplan.cluster.sweep``): the same cells,
    runs and OMPL logs for the same seeds; only the times differ."""
    from trunkplan.cluster.sweep import fan_out

    work = queries(settings)  # NoWork when there is none, as locally
    settings.out.mkdir(parents=True, exist_ok=True)
    groups, specs, owners = [], [], []
    for scene, q in work:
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
        _write_logs(settings, scene, q, cells, total)
    return [c for _, _, cells in groups for c in cells]


def _table(summaries: list[dict]) -> str:
    w = max([34] + [len(s["scene"]) + 1 + len(s["query"]) for s in summaries])  # whole names: two differ at the end
    head = (
        f"{'query':{w}s} {'mode':11s} {'planner':10s} {'method':12s} {'succ':>5s} {'<=1s':>5s} "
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
            f"{s['scene'] + '.' + s['query']:{w}s} {s['mode']:11s} {s['planner']:10s} {s['method']:12s} "
            f"{s['success_rate']:5.0%} {s['success_within_1s']:5.0%} {f(s['median_time'], 1e3, '{:.1f}'):>9s} "
            f"{f(s['p95_time'], 1e3, '{:.1f}'):>8s} {f(s['median_path_length']):>7s} "
            f"{f(s['median_min_clearance'], 1, '{:.4f}'):>8s} {f(s['median_max_tip_error'], 1, '{:.1e}'):>8s} "
            f"{ratio:>6s}"
        )
    return "\n".join(rows)


#: The planning targets (README, "Benchmark"): share of the default planner's runs within 1 s …
TARGET_WITHIN_1S = 0.99
#: … the worst query median of self_motion on octarm-vi [s] …
TARGET_SELF_MOTION_S = 0.100
#: … of goal and follow on octarm-vi [s] …
TARGET_GOAL_FOLLOW_S = 0.500
#: … and the baseline's median over ours on each comparable query (or a success rate higher by
#: at least TARGET_SUCCESS_GAIN) [-].
TARGET_RATIO = 5.0
TARGET_SUCCESS_GAIN = 0.05
#: The planner the targets are about (a query's default).
DEFAULT_PLANNER = "RRTConnect"


def targets(summaries: list[dict]) -> list[dict]:
    """The targets as rows of goal, measured value, the baseline's figure and met (common.Report's
    form); a target whose queries were not run (``--only``, ``--planners``) is left out."""
    out = []
    ours = [s for s in summaries if s["method"] == "redundancy" and s["planner"] == DEFAULT_PLANNER]
    base = {(s["scene"], s["query"]): s for s in summaries
            if s["method"] == "baseline-3nD" and s["planner"] == DEFAULT_PLANNER}

    def row(what, goal, measured, met, baseline=None):
        out.append({"target": what, "goal": goal, "measured": measured, "met": bool(met), "baseline": baseline})

    def within(cells):
        runs = sum(c["runs"] for c in cells)
        return sum(c["success_within_1s"] * c["runs"] for c in cells) / runs if runs else None

    if ours:
        w = within(ours)
        row(f"{DEFAULT_PLANNER} runs solved within 1 s (all queries; a fraction of the runs)",
            f">= {TARGET_WITHIN_1S:g}", w,
            w >= TARGET_WITHIN_1S, within([base[k] for k in base]) if base else None)
    for modes, goal in ((("self_motion",), TARGET_SELF_MOTION_S), (("goal", "follow"), TARGET_GOAL_FOLLOW_S)):
        cells = [s for s in ours if s["mode"] in modes and s["robot"] == "octarm-vi" and s["median_time"] is not None]
        if cells:
            worst = max(cells, key=lambda c: c["median_time"])
            b = [base[k] for c in cells if (k := (c["scene"], c["query"])) in base
                 and base[k]["median_time"] is not None]
            b_worst = max(b, key=lambda c: c["median_time"]) if b else None
            theirs = f"; the baseline's worst: {b_worst['scene']}.{b_worst['query']}" if b_worst else ""
            row(f"worst median time, {' and '.join(modes)} on octarm-vi ({worst['scene']}.{worst['query']}"
                f"{theirs}) [s]", f"<= {goal:g} s", worst["median_time"], worst["median_time"] <= goal,
                b_worst["median_time"] if b_worst else None)
    pairs = [(o, base[(o["scene"], o["query"])]) for o in ours if (o["scene"], o["query"]) in base]
    pairs = [(o, b) for o, b in pairs if o["median_time"] and b["median_time"]]
    if pairs:
        ratios = [b["median_time"] / o["median_time"] for o, b in pairs]
        ok = [r >= TARGET_RATIO or o["success_rate"] >= b["success_rate"] + TARGET_SUCCESS_GAIN
              for r, (o, b) in zip(ratios, pairs, strict=True)]
        row(f"baseline median / ours, smallest of {len(pairs)} (each >= {TARGET_RATIO:g}x or "
            f"+{TARGET_SUCCESS_GAIN:.0%} success: {sum(ok)} of {len(pairs)})", f">= {TARGET_RATIO:g}x",
            min(ratios), all(ok))
    return out


def _targets_table(rows: list[dict]) -> str:
    if not rows:
        return "targets: none of this run's queries are the targets' (see README, Benchmark)"

    def f(v):
        return "-" if v is None else f"{v:.3g}"

    lines = [f"{'target':90s} {'goal':>8s} {'measured':>9s} {'baseline':>9s} {'met':>4s}"]
    lines.append("-" * len(lines[0]))
    for r in rows:
        lines.append(f"{r['target']:90s} {r['goal']:>8s} {f(r['measured']):>9s} {f(r['baseline']):>9s} "
                     f"{'yes' if r['met'] else 'NO':>4s}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="trunkplan bench planning", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true",
                   help=f"a smoke run: planners {','.join(QUICK['planners'])}, {QUICK['runs']} runs, "
                        f"{QUICK['time_limit']} s limits (options given beside it still apply)")
    p.add_argument("--runs", type=common.count(1, 10_000),
                   help=f"runs of each planner a query (default {Settings.runs})")
    p.add_argument("--baseline-runs", type=common.count(1, 10_000), help="runs of the baseline (default: --runs)")
    p.add_argument("--planners", help=f"comma-separated planner names (default {','.join(Settings.planners)})")
    p.add_argument("--time-limit", type=common.seconds(300.0),
                   help=f"time limit of a run [s] (default {Settings.time_limit})")
    p.add_argument("--seed", type=common.seed, default=Settings.seed, help="random seed, 0..2^32-1")
    p.add_argument("--scenes", type=Path, default=None,
                   help="folder of scene files (default: the shipped scenes or $TRUNKPLAN_SCENES_DIR)")
    p.add_argument("--out", type=common.out_path(folder=True), default=str(Settings.out),
                   help=f"folder of the results (default {Settings.out})")
    p.add_argument("--only", default="", help="comma-separated substrings of scene.query names to run")
    p.add_argument("--no-baseline", action="store_true")
    p.add_argument("--json", action="store_true", help="print only the JSON summary on stdout")
    p.add_argument("--ray", metavar="ADDRESS", help="run every run as a Ray task on this cluster (auto, HOST:PORT, "
                   "ray://HOST:PORT); needs the [ray] extra")
    args = p.parse_args(argv)
    from trunkplan.formats import InputError
    from trunkplan.planner.registry import planner_spec

    def bad(message: str) -> int:
        print(f"trunkplan bench planning: error: {message}", file=sys.stderr)
        return 2

    base = QUICK if args.quick else {}

    def pick(name):
        given = getattr(args, name)
        return given if given is not None else base.get(name, getattr(Settings, name, None))

    planners = tuple(x for x in args.planners.split(",") if x) if args.planners is not None else pick("planners")
    if not planners:
        return bad("--planners: expected at least one planner name")
    try:
        for name in planners:
            planner_spec(name)
    except ValueError as exc:
        return bad(str(exc))
    runs, baseline_runs, time_limit = pick("runs"), pick("baseline_runs"), pick("time_limit")
    if runs < 1 or (baseline_runs is not None and baseline_runs < 1):
        return bad("--runs, --baseline-runs: expected at least 1 run")
    if not time_limit > 0:
        return bad(f"--time-limit: expected a positive number of seconds, got {time_limit}")
    if args.scenes is not None and not locations.typed_path(args.scenes).is_dir():  # named as typed
        return bad(f"--scenes: {args.scenes}: no such folder")
    settings = Settings(
        locations.user_path(args.scenes) if args.scenes else locations.scenes_dir(),
        planners,
        runs,
        baseline_runs,
        time_limit,
        args.seed,
        not args.no_baseline,
        args.out,
        tuple(x for x in args.only.split(",") if x),
    )
    from rich.console import Console
    from trunkplan.cluster.sweep import ClusterUnreachable

    err = Console(stderr=True)
    try:
        with err.status("benchmarking") as status:
            if args.ray:
                cells = run_benchmark_ray(settings, args.ray, progress=lambda msg: status.update(msg))
            else:
                cells = run_benchmark(settings, progress=lambda msg: status.update(msg))
    except (NoWork, InputError, ClusterUnreachable) as exc:
        return bad(str(exc))
    summaries = [c.summary() for c in cells]
    doc = {
        "settings": {k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(settings).items()},
        "results": summaries,
        "targets": targets(summaries),
    }
    text = json.dumps(doc, indent=1)
    if args.json:
        print(json.dumps(doc))
    else:
        print(_table(summaries))
        print()
        print(_targets_table(doc["targets"]))
        print(
            f"\nOMPL logs and planning.json in {settings.out}; "
            f"build the Planner Arena database with: ompl_benchmark_statistics {settings.out}/*.log -d planning.db"
        )
    sys.stdout.flush()
    common.write_results(settings.out / "planning.json", text, quiet=True)
    return 0
