"""``trunkplan plan SCENE.yaml [--query NAME] [--seed N] [--json]``: plan one query of a scene.

Prints the result JSON (ARCHITECTURE.md §5, the same as ``POST /v1/plans``) with ``--json``, a short
summary otherwise. Exit 0 on SUCCESS, 1 when planning failed, 2 on bad input.
"""

from __future__ import annotations

import argparse
import os
import sys

from trunkplan import locations


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="scene file (trunkplan-scene/1) or the name of a shipped scene")
    parser.add_argument("--query", help="name of the query to plan (default: the scene's first)")
    parser.add_argument("--seed", type=int, help="random seed; the same seed gives the same plan")
    parser.add_argument("--planner", help="override the query's planner (e.g. RRTConnect, BITstar, PRM)")
    parser.add_argument("--time-limit", type=float, help="override the query's time limit [s]")
    parser.add_argument("--attempts", type=int, default=1, help="parallel attempts; the best one is returned")
    parser.add_argument("--objective", choices=("clearance", "bending", "length"), help="optimization objective")
    parser.add_argument("--first", action="store_true",
                        help="with --attempts N: return the first successful attempt (stop the others)")
    parser.add_argument("--budget", type=float, help="seconds the posture refinement may take (posture queries; "
                        "default 0.1); the best posture so far is returned")
    parser.add_argument("--json", action="store_true", help="print only the result JSON on stdout")


def run(args: argparse.Namespace) -> int:
    import contextlib
    import dataclasses

    from trunkplan.formats import InputError
    from trunkplan.planner.plan import MAX_ATTEMPTS, MAX_SEED, AttemptPool, plan
    from trunkplan.planner.problem import quiet_exit
    from trunkplan.planner.registry import planner_spec
    from trunkplan.planner.scene import load_scene, robot_errors_in

    scene = load_scene(locations.scene_file(args.scene))
    if not scene.queries:
        raise InputError(args.scene, "queries", "the scene has no queries to plan")
    try:
        query = scene.query(args.query) if args.query else scene.queries[0]
    except KeyError as exc:
        raise InputError("--query", None, exc.args[0]) from None
    changes = {}
    if args.planner:
        changes["planner"] = args.planner
    if args.time_limit is not None:
        from trunkplan.formats.scene import MAX_TIME_LIMIT

        if not 0 < args.time_limit <= MAX_TIME_LIMIT:  # (NaN and inf are refused too)
            raise InputError("--time-limit", None, f"expected 0 < seconds <= {MAX_TIME_LIMIT:g}, got {args.time_limit}")
        changes["time_limit"] = args.time_limit
    if args.seed is not None and not 0 <= args.seed <= MAX_SEED:
        raise InputError("--seed", None, f"expected 0..{MAX_SEED}, got {args.seed}")
    query = dataclasses.replace(query, **changes)
    try:
        planner_spec(query.planner)
    except ValueError as exc:
        raise InputError("--planner" if args.planner else args.scene, None if args.planner else "planner",
                         str(exc).removeprefix("planner: ")) from None
    if args.budget is not None:
        from trunkplan.planner.posture import budget_seconds

        try:
            budget_seconds(args.budget)
        except ValueError as exc:
            raise InputError("--budget", None, str(exc).removeprefix("budget: ")) from None
    if not 1 <= args.attempts <= MAX_ATTEMPTS:
        raise InputError("--attempts", None, f"expected 1..{MAX_ATTEMPTS}, got {args.attempts}")
    if args.first and args.attempts == 1:
        raise InputError("--first", None, "picks among parallel attempts: give --attempts N with N >= 2")

    status = contextlib.nullcontext()
    if sys.stderr.isatty():  # the spinner; rich is not imported when nobody would see it
        from rich.console import Console

        status = Console(stderr=True).status(f"planning {scene.name}:{query.name} ({query.mode}, {query.planner})")
    with status, AttemptPool() as pool, robot_errors_in(scene, args.scene):
        result = plan(scene, query, seed=args.seed, attempts=args.attempts, objective=args.objective, pool=pool,
                      budget=args.budget, first=args.first)
    code = 0 if result.success else 1
    if args.json:
        print(result.to_json())
    else:
        _summary(result, scene.name, query.name)
    if os.path.basename(sys.argv[0]) == "trunkplan":
        quiet_exit(code)  # the console script: leave without nanobind's leak report
    return code


def _summary(result, scene_name: str, query_name: str) -> None:
    m = result.metrics
    print(f"{scene_name}:{query_name}  {result.status}  ({result.mode}, {result.planner}, robot {result.robot.name})")
    print(f"  {result.detail}")
    if result.success:
        print(
            f"  waypoints {len(result.trajectory)}, duration {m['duration']:.3f} s, "
            f"planning time {m['planning_time']:.3f} s"
        )
        print(
            f"  min clearance {m['min_clearance']:.4f} m, path length {m['path_length']:.4f} m, "
            f"max tip error {m['max_tip_error']:.2e} m"
        )
        print(f"  links {[round(v, 4) for v in result.links]}")
