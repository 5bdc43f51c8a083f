"""``trunkplan live SCENE.yaml --query NAME [--controller URL] [--json]``: run a live query in real time.

The trunk holds its tip (``hold: tip``) or works towards a tip goal while the query's scripted
obstacles move; the engine replans from the controller's measured posture and streams setpoints
without stopping (README, "Live mode"). Without ``--controller`` an embedded simulated controller
(over a loopback socket) starts at the query's start posture. ``--json`` prints the result
document (with the log) on stdout only. Exit 0 when the run SUCCEEDED, 1 otherwise, 2 on bad input.
"""

from __future__ import annotations

import argparse
import json

from trunkplan import locations

from ._controller import controller_for, live_query_of


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="scene file (trunkplan-scene/1) or the name of a shipped scene")
    parser.add_argument("--query", help="name of the live query (default: the scene's first live query)")
    parser.add_argument("--controller", help="controller URL, tcp://HOST:PORT or sim:// (default: an embedded "
                        "simulated controller at the query's start posture)")
    parser.add_argument("--speed", type=float, help="override every scripted obstacle's speed [m/s]")
    parser.add_argument("--time-limit", type=float, help="override the query's time limit [s]")
    parser.add_argument("--rate-hz", type=float, default=100.0, help="setpoint rate [Hz] (default 100)")
    parser.add_argument("--json", action="store_true", help="print the result document as JSON on stdout")


def run(args: argparse.Namespace) -> int:
    from trunkplan.formats import InputError
    from trunkplan.hardware.errors import ConnectionLost, HandshakeError
    from trunkplan.hardware.executor import rate_problem
    from trunkplan.hardware.tolerances import REALTIME_PRIORITY
    from trunkplan.planner.scene import load_scene
    from trunkplan.service.live import MAX_LIVE_S, LiveSession

    scene = load_scene(locations.scene_file(args.scene))
    query = live_query_of(scene, args.query, "--query", "`trunkplan live` runs mode live", args.speed,
                          missing=(args.scene, "queries"))
    if args.time_limit is not None and not 0 < args.time_limit <= MAX_LIVE_S:  # (NaN is refused too)
        raise InputError("--time-limit", None, f"expected 0 < seconds <= {MAX_LIVE_S:g}, got {args.time_limit}")
    if not 1 <= args.rate_hz <= 1000:
        raise InputError("--rate-hz", None, f"expected 1..1000, got {args.rate_hz}")
    robot = scene.robot
    if robot.actuators is None:
        raise InputError(args.scene, "robot.actuators", f"robot {robot.name!r} has no actuators; it cannot be driven")

    start = [[s.s, s.kappa, s.phi] for s in query.start]
    with controller_for(robot, args.controller, start, realtime_priority=REALTIME_PRIORITY) as controller:
        # the engine is built (its escape library sampled, its code compiled) before the controller
        # link opens: a link opened and left without setpoints would trip the controller's watchdog
        session = LiveSession(scene, query, controller, rate_hz=args.rate_hz, speed=args.speed,
                              time_limit=args.time_limit)
        try:
            controller.open()
        except (ConnectionLost, HandshakeError) as exc:
            doc = {"status": "FAILED", "detail": str(exc), "scene": scene.name, "query": query.name, "log": []}
            return _report(doc, args.json)
        with controller:
            why = rate_problem(args.rate_hz, controller.controller_hello)  # its watchdog, now that it is known
            if why is not None:
                raise InputError("--rate-hz", None, why.split(": ", 1)[1])
            doc, signum = _run_until_signal(session)
    code = _report(doc, args.json)
    return 128 + signum if signum is not None else code


def _run_until_signal(session) -> tuple[dict, int | None]:
    """The session in a thread of its own; this one waits, and Ctrl-C or SIGTERM stops it as a
    client's stop does (the trunk holds, the document says so and is printed): (document, signal)."""
    import signal
    import threading

    from ._stop import StopSignals

    out: dict = {}
    main = threading.current_thread() is threading.main_thread()
    with StopSignals((signal.SIGINT, signal.SIGTERM) if main else ()) as stop:
        def work() -> None:
            try:
                out["doc"] = session.run()
            except BaseException as exc:  # raised again here, in the command's own thread
                out["error"] = exc

        worker = threading.Thread(target=work, name="trunkplan-live", daemon=True)
        worker.start()
        while worker.is_alive():
            if stop.requested is not None and not session._stop.is_set():
                session.stop(f"stopped by {signal.Signals(stop.requested).name}")
            worker.join(0.05)
    if "error" in out:
        raise out["error"]
    return out["doc"], stop.requested if out["doc"].get("status") == "STOPPED" else None


def _report(doc: dict, as_json: bool) -> int:
    if as_json:
        print(json.dumps(doc, ensure_ascii=False))
    else:
        def ms(v):
            return "-" if v is None else f"{v * 1e3:.1f} ms"

        def mm(v):
            return "-" if v is None else f"{v * 1e3:.1f} mm"

        print(f"{doc['status']}: {doc['detail']}")
        if "replans" in doc:
            print(f"  {doc['replans']} replans in {doc['duration']:.2f} s ({doc['replan_rate_hz']:.1f} Hz), reaction "
                  f"latency p50 {ms(doc['reaction_latency_p50'])} p99 {ms(doc['reaction_latency_p99'])}\n"
                  f"  min clearance {mm(doc['min_clearance'])}, max tip error {mm(doc['max_tip_error'])} "
                  f"(tolerance {mm(doc['tolerance'])}), {len(doc['log'])} log rows at {doc['log_rate_hz']:.1f} Hz")
    return 0 if doc["status"] == "SUCCEEDED" else 1
