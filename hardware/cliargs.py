"""Command-line options of the hardware commands, stdlib only so ``trunkplan --help`` stays fast."""

from __future__ import annotations

import argparse

from .tolerances import SIM_RATE_HZ, SIM_TAU, WATCHDOG


def add_sim_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=9750, help="TCP port (default 9750; 0 picks a free one)")
    parser.add_argument("--robot", default=None,
                        help="robot file, trunkplan-robot/1 (default: the shipped octarm-vi)")
    parser.add_argument("--rate-hz", type=float, default=SIM_RATE_HZ, help="control and feedback rate [Hz]")
    parser.add_argument("--watchdog-ms", type=float, default=WATCHDOG * 1e3, help="watchdog period [ms]")
    parser.add_argument("--tau", type=float, default=SIM_TAU, help="actuator time constant [s]")
    parser.add_argument("--realtime-priority", type=int, default=None, metavar="N",
                        help="run the control loop under SCHED_FIFO priority N where allowed (default: normal)")
    start = parser.add_mutually_exclusive_group()
    start.add_argument("--start", help="initial posture, JSON list of {s, kappa, phi} (default: straight, mid length)")
    start.add_argument("--start-plan", help="take the initial posture from a plan's first waypoint")


def add_execute_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("plan", help="planner result JSON (ARCHITECTURE.md §5) with a trajectory")
    parser.add_argument("--controller", help="controller URL, tcp://HOST:PORT (default: an embedded simulated "
                        "controller, started at the plan's first waypoint)")
    parser.add_argument("--rate-hz", type=float, default=100.0, help="setpoint rate [Hz] (default 100)")
    parser.add_argument("--robot", help="the controller's robot file (default: the robot the plan carries); "
                        "a plan for a robot with another robot hash is refused")
    parser.add_argument("--no-realtime", action="store_true",
                        help="stream at normal priority (default: SCHED_FIFO priority 10 where the OS allows it)")
    parser.add_argument("--json", action="store_true", help="print the execution record as JSON on stdout")
