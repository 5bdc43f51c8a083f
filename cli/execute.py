"""``trunkplan execute PLAN.json``: stream a plan to a controller; exit 0 only on SUCCEEDED.

Without ``--controller`` an embedded simulated controller is started (over a real loopback
socket) at the plan's first waypoint. ``--json`` prints the execution record on stdout only.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from trunkplan import locations


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("plan", help="planner result JSON (ARCHITECTURE.md §5) with a trajectory")
    parser.add_argument("--controller", help="controller URL, tcp://HOST:PORT (default: an embedded simulated "
                        "controller, started at the plan's first waypoint)")
    parser.add_argument("--rate-hz", type=float, default=100.0, help="setpoint rate [Hz] (default 100)")
    parser.add_argument("--robot", help="robot file (default: the shipped robot of the plan's name)")
    parser.add_argument("--no-realtime", action="store_true",
                        help="stream at normal priority (default: SCHED_FIFO priority 10 where the OS allows it)")
    parser.add_argument("--json", action="store_true", help="print the execution record as JSON on stdout")


def _fail(message: str) -> int:
    print(f"execute: {message}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    from trunkplan.hardware.controller import controller_from_url
    from trunkplan.hardware.errors import ConnectionLost, HandshakeError, LimitViolation
    from trunkplan.hardware.executor import Code, ExecutionConfig, ExecutionRecord, Executor, Status
    from trunkplan.hardware.robotfile import RobotFileError, load_robot
    from trunkplan.hardware.sim import SimulatorThread
    from trunkplan.hardware.tolerances import REALTIME_PRIORITY
    from trunkplan.hardware.trajectory import trajectory_from_plan

    path = Path(args.plan)
    try:
        plan = json.loads(path.read_text(encoding="utf-8"))
        trajectory = trajectory_from_plan(plan, str(path))
    except OSError as exc:
        return _fail(f"{path}: cannot read plan: {exc.strerror or exc}")
    except ValueError as exc:
        return _fail(f"{path}: {exc}" if not str(exc).startswith(str(path)) else str(exc))
    robot_path = args.robot or locations.robots_dir() / f"{plan.get('robot', '')}.yaml"
    if not args.robot and not plan.get("robot"):
        return _fail(f"{path}: field 'robot' missing; give --robot FILE")
    try:
        robot = load_robot(robot_path)
    except RobotFileError as exc:
        return _fail(f"{exc} (give the robot file with --robot)" if not args.robot else str(exc))
    if robot.actuators is None:
        return _fail(f"{robot_path}: robot {robot.name!r} has no 'actuators'; it cannot be driven")
    if not 1 <= args.rate_hz <= 2000:
        return _fail(f"--rate-hz: expected 1..2000, got {args.rate_hz}")

    embedded = None
    try:
        if args.controller is None:
            rt = None if args.no_realtime else REALTIME_PRIORITY
            try:
                embedded = SimulatorThread(robot, trajectory.sections[0], realtime_priority=rt)
            except (LimitViolation, ValueError):  # no valid first posture: the executor will say why
                embedded = SimulatorThread(robot, realtime_priority=rt)
            embedded.start()
            url = embedded.url
        else:
            url = args.controller
        try:
            controller = controller_from_url(url, robot)
        except ValueError as exc:
            return _fail(f"--controller: {exc}")
        try:
            controller.open()
        except (ConnectionLost, HandshakeError) as exc:
            code = Code.HANDSHAKE_FAILED if isinstance(exc, HandshakeError) else Code.COMMUNICATION_FAILURE
            record = ExecutionRecord(status=Status.FAILED, code=code, detail=str(exc), rate_hz=args.rate_hz,
                                     controller=url)
            return _report(record, args.json)
        with controller:
            config = ExecutionConfig(realtime_priority=None) if args.no_realtime else ExecutionConfig()
            record = _stream(Executor(controller, config=config), trajectory, args.rate_hz)
    finally:
        if embedded is not None:
            embedded.stop()
    return _report(record, args.json)


def _stream(executor, trajectory, rate_hz: float):
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (TextColumn("executing"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
               TextColumn("err {task.fields[err]}"), TimeElapsedColumn())
    with Progress(*columns, console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task("execute", total=1.0, err="-")

        def on_event(event) -> None:
            if event["type"] == "progress":
                err = event["tracking_error"]
                bar.update(task, completed=event["fraction"], err="-" if err is None else f"{err * 1e3:.1f} mm")

        return executor.execute(trajectory, rate_hz, on_event=on_event)


def _report(record, as_json: bool) -> int:
    from trunkplan.hardware.executor import Code, Status

    doc = record.to_dict()
    if as_json:
        print(json.dumps(doc, indent=2, ensure_ascii=False))
    else:
        t = doc["timing"]
        line = (f"{doc['status']} {doc['code']}: {doc['detail']}\n"
                f"  setpoints sent {doc['setpoints_sent']} of {doc['setpoints_planned']} at {doc['rate_hz']:g} Hz, "
                f"duration {doc['duration']:.3f} s (expected {doc['expected_duration']:.3f} s), "
                f"max tracking error {doc['max_tracking_error'] * 1e3:.2f} mm")
        if "jitter_p99_ms" in t:
            line += f"\n  send jitter p99 {t['jitter_p99_ms']:.3f} ms"
        if "latency_p50_ms" in t:
            line += f", setpoint->feedback latency p50 {t['latency_p50_ms']:.2f} ms"
        print(line)
    if record.status == Status.SUCCEEDED:
        return 0
    return 2 if record.code == Code.INVALID_TRAJECTORY else 1
