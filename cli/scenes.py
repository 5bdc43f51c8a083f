"""``trunkplan scenes check [DIR] [--json] [--ray ADDRESS]``: validate every robot and scene file of a folder.

Also ``trunkplan scenes import FILE.scene --robot NAME --out SCENE.yaml`` and
``trunkplan scenes export SCENE.yaml [--out FILE.scene]`` convert from and to MoveIt's text format.

Each file is loaded and validated; each stored query's start posture is checked against its
expected status with the collision model. Once the planner exists (``planner.plan`` with a
``run_query(scene, query) -> result mapping``), every query is also planned and its result
compared with ``expect``; ``--no-plan`` skips that; ``--ray ADDRESS`` plans the queries as Ray
tasks (same results, the same report). Exit 0 when all pass, 1 when one fails,
2 when DIR is not a folder or holds no robot or scene file (nothing checked is not a pass).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import sys
from collections.abc import Callable
from pathlib import Path

from trunkplan import locations


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    p = sub.add_parser("check", help="validate robot and scene files and run their queries",
                       description="validate robot and scene files and run their queries")
    p.add_argument("dir", nargs="?", default=None, 
                   help="folder of scene files (default: the shipped scenes or $TRUNKPLAN_SCENES_DIR)")
    p.add_argument("--json", action="store_true", help="print one JSON report on stdout and nothing else")
    p.add_argument("--no-plan", action="store_true", help="validate only; do not run the queries")
    p.add_argument("--ray", metavar="ADDRESS", default=None,
                   help="plan the queries as Ray tasks on this cluster (auto, HOST:PORT or ray://HOST:PORT; "
                        "the folder must be readable at the same path on every node), with a progress bar")
    imp = sub.add_parser("import", help="convert a MoveIt .scene file to a scene file",
                         description="convert a MoveIt .scene file (old or new layout) to a trunkplan scene file")
    imp.add_argument("file", help="MoveIt .scene file")
    imp.add_argument("--robot", required=True, help="robot name or robot file")
    imp.add_argument("--out", required=True, help="scene file to write (meshes go to meshes/ beside it)")
    imp.add_argument("--cone", choices=("mesh", "cylinder"), default="mesh",
                     help="import cones as meshes (exact) or as their enclosing cylinders")
    exp = sub.add_parser("export", help="convert a scene file to MoveIt's .scene format",
                         description="convert a scene file's obstacles to MoveIt's .scene text (new layout)")
    exp.add_argument("scene", help="scene file")
    exp.add_argument("--out", help="file to write (default: stdout)")


def query_runner():
    """The planner's ``planner.plan.run_query(scene, query)``, or None while it does not exist."""
    if importlib.util.find_spec("trunkplan.planner.plan") is None:
        return None
    return getattr(importlib.import_module("trunkplan.planner.plan"), "run_query", None)


def run(args: argparse.Namespace) -> int:
    return {"check": _check, "import": _import, "export": _export}[args.action](args)


def _import(args: argparse.Namespace) -> int:
    from trunkplan.planner.moveit_scene import load_moveit_scene
    from trunkplan.planner.scene import save_scene

    scene = load_moveit_scene(args.file, args.robot, cone=args.cone)  # InputError: printed by trunkplan.cli
    if Path(args.out).expanduser().resolve() == Path(args.file).expanduser().resolve():
        from trunkplan.formats import InputError

        raise InputError("--out", None, f"{args.out} is the MoveIt file being imported; write the scene elsewhere")
    _valid_as_written(scene, args.file, Path(args.out).expanduser().parent)
    try:
        path = save_scene(scene, args.out)
    except OSError as exc:
        return _cannot_write(args.out, exc)
    print(f"wrote {path} ({len(scene.obstacles)} obstacles)", file=sys.stderr)
    return 0


def _valid_as_written(scene, source, folder: Path) -> None:
    """The scene file an import would write must read back (a radius of 1e300, 302 objects or a
    200-character name were written, exit 0, and only `check` of the file refused them): written
    to a scratch folder and read there first; InputError naming the MoveIt file and the field."""
    import shutil
    import tempfile

    from trunkplan.formats import InputError
    from trunkplan.planner.scene import load_scene, save_scene

    scratch = Path(tempfile.mkdtemp(prefix="trunkplan-import-"))
    local = folder / "robots"  # a robot named in the scene is looked up beside it first, as load_scene does
    robots = local if (local / f"{scene.robot.name}.yaml").is_file() else None
    try:
        load_scene(save_scene(scene, scratch / "scene.yaml"), robots_dir=robots)
    except InputError as exc:
        raise InputError(source, exc.field, f"the scene it becomes is not valid: {exc.problem}") from None
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _export(args: argparse.Namespace) -> int:
    from trunkplan.planner.moveit_scene import moveit_from_scene
    from trunkplan.planner.scene import load_scene

    scene = load_scene(locations.scene_file(args.scene))  # InputError: printed by trunkplan.cli
    text = moveit_from_scene(scene)
    if args.out:
        try:
            Path(args.out).write_text(text, encoding="utf-8")
        except OSError as exc:
            return _cannot_write(args.out, exc)
        print(f"wrote {args.out} ({len(scene.obstacles)} obstacles)", file=sys.stderr)  # as import says
    else:
        sys.stdout.write(text)
    return 0


def _within(path: Path, bases: list[Path]) -> Path:
    """``path`` relative to the first of ``bases`` that holds it, else as it is."""
    for base in bases:
        if path.resolve().is_relative_to(base.resolve()):
            return path.resolve().relative_to(base.resolve())
    return path


def _cannot_write(out: str, exc: OSError) -> int:
    print(f"trunkplan scenes: --out: cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
    return 2


def _check(args: argparse.Namespace) -> int:
    from trunkplan.planner.validate import check_folder

    folder = locations.user_path(args.dir) if args.dir else locations.scenes_dir()
    if not folder.is_dir():
        from trunkplan.formats import InputError

        raise InputError(args.dir or folder, None, "not a folder")
    runner = None if args.no_plan else query_runner()
    if runner is None and not args.no_plan:
        print("trunkplan scenes check: planner.plan.run_query not available: validating files only", file=sys.stderr)

    if runner is not None and args.ray:
        from trunkplan.cluster.sweep import ClusterUnreachable
        from trunkplan.progress import progress

        with progress(f"planning on Ray {args.ray}", total=None) as bar:
            def step(done: int, total: int) -> None:
                bar.describe(f"planning on Ray {args.ray}: query {done}/{total}")
                bar.advance(1)

            try:
                planned = plan_folder_on_ray(folder, args.ray, step)
            except ClusterUnreachable as exc:
                print(f"trunkplan scenes check: {exc}", file=sys.stderr)
                return 2
            except (ConnectionError, RuntimeError) as exc:
                print(f"trunkplan scenes check: --ray {args.ray}: {str(exc).strip().splitlines()[0]}",
                      file=sys.stderr)
                return 2

        def runner(scene, query):  # the results computed on the cluster, in check_folder's order
            return planned[(str(scene.path), query.name)]

    def show(rep) -> None:
        mark = "ok  " if rep.ok else "FAIL"
        shown = _within(rep.path, [Path.cwd()] + ([] if args.dir else [folder]))  # the shipped scenes: in theirs
        out = sys.stderr if args.json else sys.stdout
        print(f"{mark} {shown}  {rep.summary}", file=out)
        for p in rep.problems:  # the file named as on its own line (from the working folder when inside it)
            print(f"       {p.replace(str(rep.path), str(shown))}", file=out)
        for q in rep.queries:
            planned = f"{q.status}" if q.status else ""
            if q.problems:
                print(f"       query {q.name}: {planned + ': ' if planned else ''}" + "; ".join(q.problems), file=out)
            elif runner is not None:  # what planning gave, as expected
                said = f"{planned}, as expected" if planned else "not planned (a live query: trunkplan live)"
                print(f"       query {q.name}: {said}", file=out)

    reports = check_folder(folder, runner, show)
    if not reports:
        print(f"trunkplan scenes check: {args.dir or folder}: no robot or scene files (robots/*.yaml, *.yaml) to check",
              file=sys.stderr)
        return 2
    failed = [r for r in reports if not r.ok]
    if args.json:
        json.dump({"dir": str(folder), "ok": not failed, "planned": runner is not None,
                   "files": [r.as_dict() for r in reports]}, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"{len(reports) - len(failed)} of {len(reports)} files ok")
    return 1 if failed else 0


def plan_folder_on_ray(folder: str | Path, address: str, progress: Callable[[int, int], None] | None = None) -> dict:
    """Every stored query of the folder's loadable scene files, planned as Ray tasks: ``{(path, query): result}``."""
    from trunkplan.cluster.sweep import fan_out
    from trunkplan.formats import InputError
    from trunkplan.planner.scene import load_scene
    from trunkplan.planner.validate import plan_stored_query

    jobs = []
    for p in sorted(Path(folder).glob("*.yaml")):
        try:
            scene = load_scene(p)
        except InputError:
            continue  # reported by check_scene_file
        jobs += [(str(p), q.name) for q in scene.queries if q.mode != "live"]  # live runs with `trunkplan live`
    results = fan_out(plan_stored_query, jobs, address=address, progress=progress)
    return dict(zip(jobs, results, strict=True))
