"""``trunkplan view SCENE.yaml [--plan PLAN.json] [--port 8080]``: the interactive 3-D viewer in the browser.

Prints the URL on stdout and serves until interrupted (Ctrl+C or SIGTERM); exit 0 then, 2 on
bad input. Binds 127.0.0.1 unless ``--host`` says otherwise.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from trunkplan import locations


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="scene file (trunkplan-scene/1) or the name of a shipped scene")
    parser.add_argument("--plan", type=Path, help="plan result JSON (ARCHITECTURE.md §5) to play back")
    parser.add_argument("--posture", help="first posture, JSON [{s, kappa, phi}, …] (text or a file)")
    parser.add_argument("--query", help="scene query whose goal to mark first (default: the first)")
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8080, help="port (default 8080; 0 picks a free one)")


def _fail(msg: str) -> int:
    print(f"trunkplan view: error: {msg}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    from trunkplan.planner.files import SceneError
    from trunkplan.viewer.inputs import InputError, load_inputs

    if not 0 <= args.port <= 65535:
        return _fail(f"--port: expected 0..65535, got {args.port}")
    try:
        scene_path = locations.scene_file(args.scene)
        scene, query, plan, posture = load_inputs(scene_path, args.query, args.plan, args.posture)
    except (SceneError, InputError) as exc:
        return _fail(str(exc))

    from trunkplan.viewer.viewer import Viewer

    viewer = Viewer(scene, plan=plan, posture=posture, query=query.name if query else None,
                    host=args.host, port=args.port)

    def _terminate(_sig, _frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        try:
            url = viewer.start()
        except OSError as exc:
            return _fail(f"cannot listen on {args.host}:{args.port}: {exc}")
        print(f"trunkplan view: {scene.name} at {url}  (Ctrl+C to stop)", flush=True)
        viewer.wait()
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()
        signal.signal(signal.SIGTERM, previous)
    return 0
