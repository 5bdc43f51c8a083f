"""``trunkplan check SCENE.yaml --sections JSON | --sections-file FILE [--json]``.

Validity of postures in a scene: within limits, obstacle contact, self-contact, clearance,
one result a posture. The sections may be one posture (``[{"s":…,"kappa":…,"phi":…}, …]`` or
``[[s, kappa, phi], …]`` or ``{"sections": [...]}``), a list of postures, or a plan result
(every trajectory waypoint is checked). Exit 0 when every posture is valid, 1 when one is not,
2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from trunkplan import locations


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="scene file (trunkplan-scene/1) or the name of a shipped scene")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--sections", help="postures as JSON text")
    src.add_argument("--sections-file", help="file with postures as JSON (or a plan result)")
    parser.add_argument("--json", action="store_true", help="print a JSON list of results on stdout and nothing else")


def _is_section(x) -> bool:
    if isinstance(x, dict):
        return "s" in x and "kappa" in x
    return isinstance(x, list | tuple) and len(x) == 3 and all(isinstance(v, int | float) for v in x)


def postures_from_json(data) -> list[list]:
    """Normalize the accepted JSON shapes to a list of postures (each a list of sections)."""
    if isinstance(data, dict):
        if "trajectory" in data:
            return [wp["sections"] for wp in data["trajectory"]]
        if "sections" in data:
            return [data["sections"]]
        if "postures" in data:
            return postures_from_json(data["postures"])
        raise ValueError("expected a list of sections, a list of postures, {\"sections\": …} or a plan result")
    if isinstance(data, list) and data and all(_is_section(x) for x in data):
        return [data]
    if isinstance(data, list) and data and all(isinstance(p, list | dict) for p in data):
        out = []
        for i, p in enumerate(data):
            if isinstance(p, dict) and "sections" in p:
                p = p["sections"]
            if not (isinstance(p, list) and p and all(_is_section(x) for x in p)):
                raise ValueError(f"postures[{i}]: expected a list of sections {{s, kappa, phi}} or [s, kappa, phi]")
            out.append(p)
        return out
    raise ValueError("expected a list of sections, a list of postures, {\"sections\": …} or a plan result")


def run(args: argparse.Namespace) -> int:
    from trunkplan.planner.collision import TrunkChecker
    from trunkplan.planner.scene import SceneError, load_scene

    try:
        scene = load_scene(locations.scene_file(args.scene))
    except SceneError as exc:
        print(f"trunkplan check: {exc}", file=sys.stderr)
        return 2
    try:
        text = args.sections if args.sections is not None else Path(args.sections_file).read_text(encoding="utf-8")
        postures = postures_from_json(json.loads(text))
    except OSError as exc:
        print(f"trunkplan check: --sections-file: {exc}", file=sys.stderr)
        return 2
    except (json.JSONDecodeError, ValueError, KeyError, TypeError) as exc:
        where = "--sections" if args.sections is not None else args.sections_file
        print(f"trunkplan check: {where}: {exc}", file=sys.stderr)
        return 2
    checker = TrunkChecker(scene.robot, scene.obstacles)
    results = []
    for i, p in enumerate(postures):
        try:
            results.append(checker.check(p))
        except (ValueError, TypeError) as exc:
            print(f"trunkplan check: postures[{i}]: {exc}", file=sys.stderr)
            return 2
    if args.json:
        json.dump([r.as_dict() for r in results], sys.stdout)
        sys.stdout.write("\n")
    else:
        _print_table(scene.name, results)
    return 0 if all(r.valid for r in results) else 1


def _print_table(name: str, results) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{name}: {len(results)} posture{'s' if len(results) != 1 else ''}")
    for col in ("#", "valid", "within_limits", "in_collision", "self_collision", "min_clearance [m]",
                "nearest_obstacle", "section"):
        table.add_column(col)
    for i, r in enumerate(results):
        clear = "-" if r.min_clearance == float("inf") else f"{r.min_clearance:.4f}"
        table.add_row(str(i), "yes" if r.valid else "NO", str(r.within_limits), str(r.in_collision),
                      str(r.self_collision), clear, r.nearest_obstacle or "-", str(r.section or "-"))
    Console(width=120).print(table)
