"""``trunkplan view SCENE.yaml [--plan PLAN.json] [--port 8080]``: the interactive 3-D viewer in the browser.

Prints the URL on stdout and serves until interrupted (Ctrl+C or SIGTERM); exit 0 then, 2 on
bad input. Binds 127.0.0.1 unless ``--host`` says otherwise.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from trunkplan import locations


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="scene file (trunkplan-scene/1) or the name of a shipped scene")
    parser.add_argument("--plan", type=Path, help="plan result JSON (ARCHITECTURE.md §5) to play back")
    parser.add_argument("--posture", help="first posture, JSON [{s, kappa, phi}, …] (text or a file)")
    parser.add_argument("--query", help="scene query whose goal to mark first (default: the first)")
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8080, help="port (default 8080; 0 picks a free one)")


def _fail(option: str, problem: str) -> int:
    from trunkplan.formats import InputError

    raise InputError(option, None, problem)  # printed by trunkplan.cli as "trunkplan view: OPTION: PROBLEM"


def run(args: argparse.Namespace) -> int:
    from ._stop import StopSignals

    # First, before the heavy imports: a Ctrl-C from now on is a stop request that nothing can
    # swallow, honoured as soon as start-up allows (see cli/_stop.py for why not KeyboardInterrupt).
    with StopSignals() as stop:
        return _serve(args, stop)


def _serve(args: argparse.Namespace, stop) -> int:
    if not 0 <= args.port <= 65535:
        return _fail("--port", f"expected 0..65535, got {args.port}")
    from ._view_extra import require_view_extra

    missing = require_view_extra("view")
    if missing:
        return missing
    from trunkplan.viewer.inputs import load_inputs

    scene_path = locations.scene_file(args.scene)
    scene, query, plan, posture = load_inputs(scene_path, args.query, args.plan, args.posture)  # InputError: cli
    from trunkplan.viewer.viewer import Viewer

    viewer = Viewer(scene, plan=plan, posture=posture, query=query.name if query else None,
                    host=args.host, port=args.port)
    if stop.requested is not None:  # stopped while loading: do not start serving at all
        return 0
    try:
        try:
            url = viewer.start()
        except OSError as exc:
            return _fail("--port", f"cannot listen on {args.host}:{args.port}: {exc}")
        print(f"trunkplan view: {scene.name} at {url}  (Ctrl+C to stop)", flush=True)
        stop.wait()
    finally:
        viewer.stop()
    return 0
