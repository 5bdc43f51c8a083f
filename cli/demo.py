"""``trunkplan demo DIR``: a demo robot and a self-motion plan made with kinematics alone, to try execute on."""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", help="output folder (made if missing)")
    parser.add_argument("--duration", type=float, default=2.0, help="trajectory duration [s] (default 2)")


def run(args: argparse.Namespace) -> int:
    from trunkplan.hardware.demo import write_demo

    if not 0 < args.duration <= 3600:  # (NaN and inf are refused too)
        print(f"trunkplan demo: --duration: expected 0 < seconds <= 3600, got {args.duration}",
              file=sys.stderr)
        return 2
    try:
        robot, plan = write_demo(args.dir, args.duration)
    except OSError as exc:
        print(f"trunkplan demo: {args.dir}: cannot write: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"wrote {robot} and {plan}")
    return 0
