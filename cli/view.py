"""``trunkplan view SCENE.yaml [--plan PLAN.json] [--live [QUERY]] [--port 8080]``: the interactive 3-D viewer.

With ``--live`` it runs a live query (README, "Live mode") against an embedded simulated
controller at the query's start posture (or ``--controller URL``) and shows the measured trunk and
the moving obstacles as the session runs; its "Live" folder runs it again.

Prints the URL on stdout and serves until interrupted (Ctrl+C or SIGTERM); exit 0 then, 2 on
bad input. Binds 127.0.0.1 unless ``--host`` says otherwise.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from trunkplan import locations


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="scene file (trunkplan-scene/1) or the name of a shipped scene")
    parser.add_argument("--plan", type=Path, help="plan result JSON (ARCHITECTURE.md §5) to play back")
    parser.add_argument("--posture", help="first posture, JSON [{s, kappa, phi}, …] (text or a file)")
    parser.add_argument("--query", help="scene query whose goal to mark first (default: the first)")
    parser.add_argument("--live", nargs="?", const="", metavar="QUERY",
                        help="run a live query (default: the scene's first) and show the session")
    parser.add_argument("--controller", help="with --live: controller URL, tcp://HOST:PORT (default: an embedded "
                        "simulated controller at the query's start posture, a new one each run)")
    parser.add_argument("--speed", type=float, help="with --live: override every scripted obstacle's speed [m/s]")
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


def _bindable(host: str) -> str | None:
    """Why ``host`` cannot be listened on (not resolvable, or not an address of this machine), or None."""
    import socket

    try:
        infos = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as exc:
        return f"cannot resolve {host[:60]!r}: {getattr(exc, 'strerror', None) or exc}"
    last = None
    for family, kind, proto, _, addr in infos:
        try:
            with socket.socket(family, kind, proto) as s:
                s.bind(addr)
                return None
        except OSError as exc:
            last = exc
    return f"cannot listen on {host[:60]}: {getattr(last, 'strerror', None) or last}"


def _serve(args: argparse.Namespace, stop) -> int:
    if not 0 <= args.port <= 65535:
        return _fail("--port", f"expected 0..65535, got {args.port}")
    problem = _bindable(args.host)
    if problem is not None:  # viser tries 1000 ports on an address it cannot bind, then waits forever
        return _fail("--host", problem)
    from .serve import is_loopback

    if not is_loopback(args.host):  # the page has no token: whoever reaches it may plan (and run live)
        print(f"trunkplan view: warning: listening on {args.host}, which is not a loopback address: anyone who "
              "reaches it sees the scene and may plan on it (and start live runs on the embedded simulator)",
              file=sys.stderr)
    from ._view_extra import require_view_extra

    missing = require_view_extra("view")
    if missing:
        return missing
    from trunkplan.viewer.inputs import load_inputs

    if args.live is not None and args.plan is not None:
        return _fail("--plan", "not with --live: a live session makes its own motion (show a plan without --live)")
    scene_path = locations.scene_file(args.scene)
    scene, query, plan, posture = load_inputs(scene_path, args.query, args.plan, args.posture)  # InputError: cli
    live = _live_query(scene, args) if args.live is not None else None
    if live is None and (args.controller is not None or args.speed is not None):
        return _fail("--controller" if args.controller is not None else "--speed", "needs --live")
    from trunkplan.viewer.viewer import Viewer

    if live is not None:
        query = live
        if posture is None and plan is None:
            posture = [tuple(s) for s in live.start]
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
        run = None
        if live is not None:
            run = _start_live(viewer, live, args)
        stop.wait()
        if run is not None:
            run.stop()
            run.wait(3.0)
    finally:
        viewer.stop()
    return 0


def _live_query(scene, args):
    """The live query ``--live`` names (or the scene's first); InputError otherwise."""
    from trunkplan.formats import InputError

    from ._controller import live_query_of

    query = live_query_of(scene, args.live, "--live", "--live shows a live query", args.speed)
    if scene.robot.actuators is None:
        raise InputError(args.scene, "robot.actuators", f"robot {scene.robot.name!r} has no actuators; it cannot "
                         "be driven")
    if args.controller is not None:
        from trunkplan.hardware.controller import controller_from_url

        try:
            controller_from_url(args.controller, scene.robot)
        except ValueError as exc:
            raise InputError("--controller", None, str(exc).removeprefix("controller: ")) from None
    return query


def _start_live(viewer, query, args):
    from trunkplan.hardware.tolerances import REALTIME_PRIORITY
    from trunkplan.viewer.live import LiveRun

    from ._controller import controller_for

    start = [[s.s, s.kappa, s.phi] for s in query.start]

    def connect():
        return controller_for(viewer.robot, args.controller, start, realtime_priority=REALTIME_PRIORITY)

    # a controller named on the command line may be hardware: the page only shows its runs
    run = LiveRun(viewer, query, connect, speed=args.speed, browser_starts=args.controller is None)
    run.start()
    return run
