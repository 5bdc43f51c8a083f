"""``trunkplan controller-sim``: the simulated OctArm controller on its own (asyncio TCP server).

Prints one line, ``controller-sim: robot NAME listening on tcp://HOST:PORT``, on stdout (scripts
and tests learn the port from it when they asked for 0), and serves until Ctrl+C or SIGTERM:
exit 0 then, 2 on bad input, 1 when it cannot listen.
"""

from __future__ import annotations

import argparse
import sys

from trunkplan import locations
from trunkplan.hardware.tolerances import CONTROLLER_RATE_HZ, CONTROLLER_WATCHDOG_S, SIM_RATE_HZ, SIM_TAU, WATCHDOG


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=9750, help="TCP port (default 9750; 0 picks a free one)")
    parser.add_argument("--robot", default=None,
                        help="robot file (trunkplan-robot/1) or a robot's name in the robots folder "
                        "(default: octarm-vi)")
    parser.add_argument("--rate-hz", type=float, default=SIM_RATE_HZ, help="control and feedback rate [Hz]")
    parser.add_argument("--watchdog-ms", type=float, default=WATCHDOG * 1e3, help="watchdog period [ms]")
    parser.add_argument("--tau", type=float, default=SIM_TAU, help="actuator time constant [s]")
    parser.add_argument("--realtime-priority", type=int, default=None, metavar="N",
                        help="run the control loop under SCHED_FIFO priority N where allowed (default: normal)")
    start = parser.add_mutually_exclusive_group()
    start.add_argument("--start", help="initial posture, JSON list of {s, kappa, phi} (default: straight, mid length)")
    start.add_argument("--start-plan", help="take the initial posture from a plan's first waypoint")


def start_posture(args: argparse.Namespace):
    """The initial posture the options ask for, or None; InputError names the option or file."""
    if args.start is not None:  # '' (an unset shell variable) is bad input, not "no start"
        from trunkplan.formats import parse_json, posture_from_json

        return posture_from_json(parse_json(args.start, "--start"), "--start")
    if args.start_plan:
        from trunkplan.formats import load_plan
        from trunkplan.hardware.trajectory import trajectory_from_plan

        path = locations.typed_path(args.start_plan)
        return trajectory_from_plan(load_plan(path), str(args.start_plan)).sections[0]
    return None


def _robot_file(arg: str):
    """``--robot``: a robot file, or the name of one in the robots folder (``octarm-vi``)."""
    from trunkplan.formats import InputError

    path = locations.typed_path(arg)
    if path.exists() or "/" in arg or arg.endswith((".yaml", ".yml")):
        return path
    named = locations.robots_dir() / f"{arg}.yaml"
    if named.is_file():
        return named
    raise InputError("--robot", None, f"no robot file {arg!r} here, and no robot of that name in the robots folder")


def run(args: argparse.Namespace) -> int:
    from ._stop import StopSignals

    with StopSignals() as stop:  # before the imports: see cli/_stop.py
        return _serve(args, stop)


def _serve(args: argparse.Namespace, stop) -> int:
    """Bad input raises :class:`trunkplan.formats.InputError` (the CLI prints it, exit 2)."""
    from trunkplan.formats import InputError, load_robot
    from trunkplan.hardware.sim import SimulatorThread

    if not 0 <= args.port <= 65535:
        raise InputError("--port", None, f"expected 0..65535 (0: a free one), got {args.port}")
    if args.realtime_priority is not None and not 1 <= args.realtime_priority <= 99:
        raise InputError("--realtime-priority", None, f"expected a SCHED_FIFO priority 1..99, got "
                         f"{args.realtime_priority}")
    (rate_lo, rate_hi), (wd_lo, wd_hi) = CONTROLLER_RATE_HZ, CONTROLLER_WATCHDOG_S
    for option, value, lo, hi, unit in (("--rate-hz", args.rate_hz, rate_lo, rate_hi, "Hz"),
                                        ("--watchdog-ms", args.watchdog_ms, wd_lo * 1e3, wd_hi * 1e3, "ms"),
                                        ("--tau", args.tau, 1e-4, 100.0, "s")):
        if not lo <= value <= hi:  # (NaN is in no range)
            raise InputError(option, None, f"expected {lo:g}..{hi:g} {unit}, got {value}")
    robot = load_robot(_robot_file(args.robot) if args.robot else locations.robots_dir() / "octarm-vi.yaml")
    start = start_posture(args)
    if start is not None and start.shape[0] != robot.n:
        raise InputError("--start-plan" if args.start_plan else "--start", None,
                         f"expected {robot.n} sections (robot {robot.name!r} has {robot.n}), got {start.shape[0]}")
    try:
        sim = SimulatorThread(robot, start, host=args.host, port=args.port,
                              realtime_priority=args.realtime_priority, rate_hz=args.rate_hz,
                              watchdog_s=args.watchdog_ms / 1e3, tau=args.tau)
    except ValueError as exc:  # LimitViolation of the start posture, or a robot without actuators
        raise InputError("--start" if start is not None else "--robot", None, str(exc)) from None
    try:
        try:
            sim.start()
        except OSError as exc:
            print(f"trunkplan controller-sim: cannot listen on {args.host}:{args.port}: {exc}", file=sys.stderr)
            return 1
        if args.realtime_priority is not None and not sim.realtime:
            print("controller-sim: SCHED_FIFO not allowed here; running at normal priority", file=sys.stderr)
        from .serve import is_loopback

        if not is_loopback(args.host):
            print(f"controller-sim: listening on {args.host}, not loopback: whoever reaches it can command "
                  "this simulated trunk (its protocol has no token)", file=sys.stderr)
        print(f"controller-sim: robot {robot.name} listening on {sim.url}", flush=True)
        stop.wait()
    finally:
        sim.stop()
    return 0
