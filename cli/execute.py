"""``trunkplan execute PLAN.json``: stream a plan to a controller; exit 0 only on SUCCEEDED.

The plan document is self-contained: the adapter drives the robot it carries, so no robot file
is needed, and a controller whose robot has another robot hash refuses the handshake. Without
``--controller`` an embedded simulated controller is started (over a real loopback socket) at
the plan's first waypoint. ``--json`` prints the execution record on stdout only.

SIGINT or SIGTERM (Ctrl-C) cancels the execution as ``POST /v1/executions/{id}/cancel`` does:
the controller is told to hold within a control period, the record (``CANCELED``) is printed,
and the command exits 130 (SIGINT) or 143 (SIGTERM). A second signal stops waiting for that.
"""

from __future__ import annotations

import argparse
import json

from trunkplan import locations

from ._controller import controller_for


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("plan", help="planner result JSON (ARCHITECTURE.md §5) with a trajectory")
    parser.add_argument("--controller", help="controller URL, tcp://HOST:PORT (default: an embedded simulated "
                        "controller, started at the plan's first waypoint)")
    parser.add_argument("--rate-hz", type=float, default=100.0, help="setpoint rate [Hz] (default 100)")
    parser.add_argument("--robot", help="the controller's robot file (default: the robot the plan carries); "
                        "a plan for a robot with another robot hash is refused")
    parser.add_argument("--no-realtime", action="store_true",
                        help="stream at normal priority (default: SCHED_FIFO priority 10 where the OS allows it)")
    parser.add_argument("--json", action="store_true", help="print the execution record as JSON on stdout")


def run(args: argparse.Namespace) -> int:
    """Bad input raises :class:`trunkplan.formats.InputError`; ``trunkplan`` prints it and exits 2."""
    from trunkplan.formats import InputError, load_plan, load_robot, robot_label
    from trunkplan.hardware.errors import ConnectionLost, HandshakeError
    from trunkplan.hardware.executor import Code, ExecutionConfig, ExecutionRecord, Executor, Status
    from trunkplan.hardware.tolerances import REALTIME_PRIORITY
    from trunkplan.hardware.trajectory import trajectory_from_plan

    source = str(args.plan)
    plan = load_plan(locations.typed_path(args.plan))
    trajectory = trajectory_from_plan(plan, source)
    # The adapter drives the plan's own robot unless --robot names the controller's robot file.
    robot = load_robot(locations.typed_path(args.robot)) if args.robot else plan.robot
    if robot.actuators is None:
        raise InputError(args.robot or source, "actuators" if args.robot else "robot.actuators",
                         f"robot {robot.name!r} has no actuators; it cannot be driven")
    if not 1 <= args.rate_hz <= 2000:
        raise InputError("--rate-hz", None, f"expected 1..2000, got {args.rate_hz}")

    rt = None if args.no_realtime else REALTIME_PRIORITY
    with controller_for(robot, args.controller, trajectory.sections[0], realtime_priority=rt,
                        fallback_start=True) as controller:  # no valid first posture: the executor says why
        url = controller.url
        try:
            controller.open()
        except (ConnectionLost, HandshakeError) as exc:
            code = Code.HANDSHAKE_FAILED if isinstance(exc, HandshakeError) else Code.COMMUNICATION_FAILURE
            detail = str(exc)
            if isinstance(exc, HandshakeError):
                detail += f"; the plan is for {robot_label(plan.robot, plan.robot_hash)}"
            record = ExecutionRecord(status=Status.FAILED, code=code, detail=detail, rate_hz=args.rate_hz,
                                     controller=url)
            return _report(record, args.json)
        with controller:
            config = ExecutionConfig(realtime_priority=None) if args.no_realtime else ExecutionConfig()
            record, signum = _stream(Executor(controller, config=config), trajectory, args.rate_hz)
    code = _report(record, args.json)
    return 128 + signum if signum is not None else code


def _stream(executor, trajectory, rate_hz: float):
    """(the final record, the number of the signal that canceled it or None)."""
    import signal
    import threading

    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
    from trunkplan.hardware.executor import Code

    from ._stop import StopSignals

    columns = (TextColumn("executing"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
               TextColumn("err {task.fields[err]}"), TimeElapsedColumn())
    main = threading.current_thread() is threading.main_thread()
    with Progress(*columns, console=Console(stderr=True), transient=True) as bar, \
            StopSignals(() if not main else (signal.SIGINT, signal.SIGTERM)) as stop:
        task = bar.add_task("execute", total=1.0, err="-")

        def on_event(event) -> None:
            if event["type"] == "progress":
                err = event["tracking_error"]
                bar.update(task, completed=event["fraction"], err="-" if err is None else f"{err * 1e3:.1f} mm")

        # streamed from the executor's thread; this one waits, and a signal cancels the execution
        executor.start(trajectory, rate_hz, on_event=on_event)
        canceled = None
        while not executor.done:
            if stop.requested is not None and canceled is None:
                canceled = stop.requested
                executor.cancel()
            executor.wait(0.02)
        record = executor.record
        if canceled is not None and record.code == Code.CANCELED:
            record.detail += f" (by {signal.Signals(canceled).name})"
            return record, canceled
        return record, None


def _report(record, as_json: bool) -> int:
    from trunkplan.hardware.executor import Code, Status

    doc = record.to_dict()
    if as_json:
        print(json.dumps(doc, indent=2, ensure_ascii=False))
    else:
        t = doc["timing"]
        line = f"{doc['status']} {doc['code']}: {doc['detail']}\n"
        if doc["setpoints_planned"] or doc["setpoints_sent"]:
            missed = doc.get("missed_deadlines") or 0
            skipped = f" ({missed} skipped: whole periods late)" if missed else ""
            line += (f"  setpoints sent {doc['setpoints_sent']} of {doc['setpoints_planned']}{skipped} at "
                     f"{doc['rate_hz']:g} Hz, duration {doc['duration']:.3f} s "
                     f"(expected {doc['expected_duration']:.3f} s), "
                     f"max tracking error {doc['max_tracking_error'] * 1e3:.2f} mm")
        else:  # it ended before the trajectory was sampled (the link, the handshake, the robot)
            line += "  nothing was sent to the controller"
        if "jitter_p99_ms" in t:
            line += f"\n  send jitter p99 {t['jitter_p99_ms']:.3f} ms"
        if "latency_p50_ms" in t:
            line += f", setpoint->feedback latency p50 {t['latency_p50_ms']:.2f} ms"
        print(line)
    if record.status == Status.SUCCEEDED:
        return 0
    return 2 if record.code in (Code.INVALID_TRAJECTORY, Code.ROBOT_MISMATCH) else 1
