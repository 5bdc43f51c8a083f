"""``trunkplan check SCENE.yaml --sections JSON | --sections-file FILE [--json]``.

Validity of postures in a scene: within limits, obstacle contact, self-contact, clearance,
one result a posture. The sections are a posture list (:mod:`trunkplan.formats.posture`): one
posture (``[{"s":…,"kappa":…,"phi":…}, …]`` or ``[[s, kappa, phi], …]`` or ``{"sections": [...]}``),
a list of postures, or a plan document (every trajectory waypoint is checked). Exit 0 when every
posture is valid, 1 when one is not, 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import sys

from trunkplan import locations


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="scene file (trunkplan-scene/1) or the name of a shipped scene")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--sections", help="postures as JSON text")
    src.add_argument("--sections-file", help="file with postures as JSON (or a plan result)")
    parser.add_argument("--json", action="store_true", help="print a JSON list of results on stdout and nothing else")


def run(args: argparse.Namespace) -> int:
    from trunkplan.formats import parse_json, postures_from_json, read_text
    from trunkplan.planner.collision import TrunkChecker
    from trunkplan.planner.scene import load_scene, robot_errors_in

    scene = load_scene(locations.scene_file(args.scene))
    if args.sections is not None:
        source, text = "--sections", args.sections
    else:
        source = args.sections_file
        text = read_text(locations.typed_path(args.sections_file), "postures file")
    postures = postures_from_json(parse_json(text, source), source, scene.robot.n, robot=scene.robot)
    with robot_errors_in(scene, args.scene):
        checker = TrunkChecker(scene.robot, scene.obstacles)
    results = [checker.check(p) for p in postures]  # validated by formats: finite, s, kappa >= 0, n sections
    if args.json:
        json.dump([r.as_dict() for r in results], sys.stdout)
        sys.stdout.write("\n")
    else:
        _print_table(scene.name, results)
    return 0 if all(r.valid for r in results) else 1


def _print_table(name: str, results) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=f"{escape(name)}: {len(results)} posture{'s' if len(results) != 1 else ''}")
    for col in ("#", "valid", "within_limits", "in_collision", "self_collision", "min_clearance [m]",
                "nearest_obstacle", "section"):
        table.add_column(escape(col))  # "[m]" is text, not rich markup
    for i, r in enumerate(results):
        clear = "-" if r.min_clearance == float("inf") else f"{r.min_clearance:.4f}"
        table.add_row(str(i), "yes" if r.valid else "NO", str(r.within_limits), str(r.in_collision),
                      str(r.self_collision), clear, escape(r.nearest_obstacle or "-"), str(r.section or "-"))
    Console(width=120).print(table)
