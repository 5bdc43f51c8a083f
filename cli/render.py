"""``trunkplan render SCENE.yaml [--plan PLAN.json] [--posture JSON] --out FIG.png``: a static picture.

Draws obstacles, the trunk tube, section boundaries and the tip goal (matplotlib, headless);
``--plan`` overlays several waypoints and the tip path; ``--solution-space`` adds θ1 × θ2
slices of the (r1, θ1, θ2) space for the posture's tip (or ``--tip``), coloured by validity
and clearance. Exit 0 written, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from trunkplan import locations
from trunkplan.formats.common import MAX_COORD


def _pair(text: str, sep: str, kind, what: str):
    parts = text.lower().split(sep)
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    try:
        return tuple(kind(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None


#: bounds of the picture's counts (a map of --slices × --angles² postures, each checked)
MAX_FRAMES, MAX_SLICES, MAX_ANGLES = 200, 32, 400


def _size(text: str) -> tuple[int, int]:
    w, h = _pair(text, "x", int, "WxH in pixels, e.g. 1000x800")
    if not (200 <= w <= 4000 and 200 <= h <= 4000):
        raise argparse.ArgumentTypeError(f"width and height must be within 200..4000 px, got {text!r}")
    return w, h


def _view(text: str) -> tuple[float, float]:
    elev, azim = _pair(text, ",", float, "ELEV,AZIM in degrees, e.g. 22,-60")
    if not (-90 <= elev <= 90 and -360 <= azim <= 360):  # (NaN is in no range)
        raise argparse.ArgumentTypeError(f"expected ELEV in -90..90 and AZIM in -360..360 degrees, got {text!r}")
    return elev, azim


def _tip(text: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in m, got {text!r}") from None
    if len(vals) != 3 or not all(abs(v) <= MAX_COORD for v in vals):  # (NaN fails too)
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in m, each within ±{MAX_COORD:g}, got {text!r}")
    return vals


def _scales(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected positive factors S1,S2,…, got {text!r}") from None
    if not vals or any(not (v > 0 and v < 100) for v in vals):
        raise argparse.ArgumentTypeError(f"expected positive factors S1,S2,…, got {text!r}")
    return vals


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="scene file (trunkplan-scene/1) or the name of a shipped scene")
    parser.add_argument("--out", type=Path, required=True,
                        help="PNG file to write; with --solution-space a .npz file instead writes the map's "
                             "arrays (grid axes, feasibility class, clearance) and no picture")
    parser.add_argument("--plan", type=Path, help="plan document JSON: overlay waypoints and the tip path")
    parser.add_argument("--posture", help="posture JSON [{s, kappa, phi}, …] (text or a file)")
    parser.add_argument("--query", help="scene query whose goal (and start posture) to show; default the first")
    parser.add_argument("--frames", type=int, default=5, help="plan waypoints to overlay (default 5)")
    parser.add_argument("--solution-space", action="store_true", help="add θ1 × θ2 slices of the solution space")
    parser.add_argument("--tip", type=_tip, help="tip goal X,Y,Z [m] of the solution space (default: the posture's)")
    parser.add_argument("--slices", type=int, help="r1 slices of the solution space (default 4)")
    parser.add_argument("--angles", type=int, help="θ1 and θ2 samples a slice (default 48)")
    parser.add_argument("--link-scales", type=_scales, default=(1.0,), metavar="S1,S2,…",
                        help="solution-space map over link lengths: these multiples of the posture's links "
                             "(default 1; the picture shows the first)")
    parser.add_argument("--ray", metavar="ADDRESS", default=None,
                        help="compute the solution space's chunks (one r1 slice of one link set each) as Ray "
                             "tasks on this cluster (auto, HOST:PORT or ray://HOST:PORT)")
    parser.add_argument("--size", type=_size, default=(1000, 800), help="WxH in pixels (default 1000x800)")
    parser.add_argument("--view", type=_view, default=(22.0, -60.0), help="camera ELEV,AZIM [deg] (default 22,-60)")
    parser.add_argument("--title", help="figure title (default: the scene name)")
    parser.add_argument("--no-skeleton", action="store_true", help="hide the rigid-link skeleton p1 … pn")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")


def _fail(option: str, problem: str) -> int:
    """Bad input: one line, through the CLI's one error path (``trunkplan render: OPTION: PROBLEM``)."""
    from trunkplan.formats import InputError

    raise InputError(option, None, problem)


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from trunkplan.kinematics import KinematicsError
    from trunkplan.viewer.inputs import goal_marks, initial_posture, load_inputs

    for option, value, lo, hi in (("--frames", args.frames, 1, MAX_FRAMES), ("--slices", args.slices, 1, MAX_SLICES),
                                  ("--angles", args.angles, 2, MAX_ANGLES)):
        if value is not None and not lo <= value <= hi:
            return _fail(option, f"expected {lo}..{hi}, got {value}")
    given = {"--slices": args.slices is not None, "--angles": args.angles is not None}
    args.slices = 4 if args.slices is None else args.slices
    args.angles = 48 if args.angles is None else args.angles
    suffix = args.out.suffix.lower()
    if suffix == ".npz":
        if not args.solution_space:
            return _fail("--out", "a .npz file holds a solution-space map: add --solution-space")
        return _write_map(args)
    if suffix != ".png":
        return _fail("--out", f"expected a .png (or, with --solution-space, .npz) file, got {args.out}")
    if args.ray and not args.solution_space:
        return _fail("--ray", "only the solution space is computed on Ray: add --solution-space")
    if not args.solution_space:  # the solution space's own options, given without it, would do nothing
        for option, was_given in (("--link-scales", tuple(args.link_scales) != (1.0,)), ("--tip", args.tip is not None),
                                  *given.items()):
            if was_given:
                return _fail(option, "shapes the solution space: add --solution-space")
    from ._view_extra import require_view_extra

    missing = require_view_extra("render")
    if missing:
        return missing
    scene_path = locations.scene_file(args.scene)
    scene, query, plan, posture = load_inputs(scene_path, args.query, args.plan, args.posture)

    from trunkplan.planner.collision import TrunkChecker
    from trunkplan.viewer.render import Picture, render_figure, save_png

    checker = TrunkChecker(scene.robot, scene.obstacles)
    postures = [posture] if posture is not None else ([] if plan is not None else [initial_posture(scene, query)])
    picture = Picture(scene, postures=postures, plan=plan, frames=args.frames,
                      goals=goal_marks(query) if query is not None else None, checker=checker,
                      title=args.title, size=args.size, view=args.view, skeleton=not args.no_skeleton)
    summary: dict = {"out": str(args.out), "size": list(args.size)}
    if args.solution_space:
        try:
            summary["solution_space"] = _add_space(picture, scene, checker, plan, posture, query, args)
        except ConnectionError as exc:  # the cluster (--ray): one line naming it, no picture
            print(f"trunkplan render: {str(exc).strip().splitlines()[0]}", file=sys.stderr)
            return 2
        except (KinematicsError, ValueError) as exc:
            return _fail("--solution-space", str(exc))
    shown = picture.postures[-1] if picture.postures else plan.sections[-1]
    summary["posture"] = [dict(zip(("s", "kappa", "phi"), map(float, row), strict=True)) for row in shown]
    summary["check"] = checker.check(np.asarray(shown)).as_dict()
    try:
        save_png(render_figure(picture), args.out)
    except OSError as exc:
        return _fail("--out", f"cannot write {args.out}: {exc}")
    summary["bytes"] = args.out.stat().st_size
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"wrote {args.out} ({args.size[0]}x{args.size[1]} px, {summary['bytes'] // 1024} kB)")
    return 0


def _add_space(picture, scene, checker, plan, posture, query, args) -> dict:
    """Sample the solution space into ``picture``; the 3-D panel shows the posture marked in it.

    The links are the posture's (posture, else the plan's first waypoint, else the query start).
    With ``--tip`` the 3-D panel shows the valid sample of largest clearance instead.
    """
    import numpy as np
    from trunkplan.viewer.inputs import initial_posture
    from trunkplan.viewer.operator import Operator
    from trunkplan.viewer.solution_space import VALID, sample_solution_space, slice_positions

    base = posture if posture is not None else initial_posture(scene, query, plan)
    op = Operator(scene.robot, base)
    own_tip = args.tip is None
    tip = op.tip if own_tip else np.asarray(args.tip, dtype=float)
    u = slice_positions(args.slices, float(op.u[0]) if own_tip and len(op.u) else None)
    if args.ray or len(args.link_scales) > 1:
        space = _map(scene, tip, op.links, u, args).space(0)
    else:
        space = sample_solution_space(scene.robot, checker, tip, op.links, u=u, angles=args.angles,
                                      show_progress=not args.quiet)
    picture.space = space
    if own_tip:
        picture.marker = (float(op.u[0]), float(op.dihedrals[0]), float(op.dihedrals[1]))
        if plan is None:
            picture.postures = [np.asarray(base)]
    elif np.any(space.status == VALID):
        score = np.where(space.status == VALID, np.nan_to_num(space.clearance, nan=0.0, posinf=1e9), -np.inf)
        best = np.unravel_index(int(np.argmax(score)), score.shape)
        picture.postures = [space.sections[best]]
        picture.plan = None
    names = ("no_ik", "outside_limits", "in_collision", "valid")
    return {
        "tip": tip.tolist(), "links": op.links.tolist(), "r1_bounds": list(space.r1_bounds),
        "r1": space.r1.tolist(), "samples": int(space.status.size),
        "fractions": {name: space.fraction(c) for c, name in enumerate(names)},
    }


def _map(scene, tip, links, u, args):
    """The solution-space map over ``--link-scales`` × r1 slices, in chunks: here, or as Ray tasks (``--ray``)."""
    import numpy as np
    from trunkplan.viewer.solution_space import sample_solution_map

    mapper = None
    if args.ray:
        from trunkplan.cluster.sweep import fan_out

        def mapper(fn, items, step):
            return fan_out(fn, items, address=args.ray, progress=step)

    link_sets = [np.asarray(links, dtype=float) * f for f in args.link_scales]
    return sample_solution_map(scene.path, tip, link_sets, u, angles=args.angles, mapper=mapper,
                               show_progress=not args.quiet)


def _write_map(args) -> int:
    """``--solution-space --out map.npz``: the map's arrays, no picture (no [view] extra needed)."""
    import numpy as np
    from trunkplan.kinematics import KinematicsError
    from trunkplan.viewer.inputs import initial_posture, load_inputs
    from trunkplan.viewer.operator import Operator
    from trunkplan.viewer.solution_space import CLASS_NAMES, slice_positions

    scene, query, plan, posture = load_inputs(locations.scene_file(args.scene), args.query, args.plan, args.posture)
    op = Operator(scene.robot, posture if posture is not None else initial_posture(scene, query, plan))
    own_tip = args.tip is None
    tip = op.tip if own_tip else np.asarray(args.tip, dtype=float)
    u = slice_positions(args.slices, float(op.u[0]) if own_tip and len(op.u) else None)
    try:
        smap = _map(scene, tip, op.links, u, args)
    except (KinematicsError, ValueError) as exc:
        return _fail("--solution-space", str(exc))
    except ConnectionError as exc:  # the cluster (--ray): one line naming it
        print(f"trunkplan render: {str(exc).strip().splitlines()[0]}", file=sys.stderr)
        return 2
    try:
        smap.save_npz(args.out)
    except OSError as exc:
        return _fail("--out", f"cannot write {args.out}: {exc.strerror}")
    summary = {"out": str(args.out), "shape": list(smap.status.shape), "links": smap.links.tolist(),
               # the same keys as a picture's summary (the class names, as identifiers)
               "fractions": {name.replace(" ", "_").replace("IK", "ik"): float(np.mean(smap.status == c))
                             for c, name in enumerate(CLASS_NAMES)},
               "on": f"ray {args.ray}" if args.ray else "local", "bytes": args.out.stat().st_size}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"wrote {args.out} ({' x '.join(map(str, smap.status.shape))} samples: link sets x r1 x θ1 x θ2)")
    return 0
