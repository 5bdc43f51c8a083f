"""``trunkplan demo DIR``: a demo robot and a self-motion plan made with kinematics alone, to try execute on."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", help="output folder (made if missing)")
    parser.add_argument("--duration", type=float, default=2.0, help="trajectory duration [s] (default 2)")


def run(args: argparse.Namespace) -> int:
    from trunkplan.hardware.demo import write_demo

    if not 0 < args.duration <= 3600:  # (NaN and inf are refused too)
        print(f"trunkplan demo: --duration: expected 0 < seconds <= 3600, got {args.duration}",
              file=sys.stderr)
        return 2
    folder = Path(args.dir)
    try:
        there = set(folder.iterdir()) if folder.is_dir() else set()
    except OSError:  # unreadable: writing says why
        there = set()
    try:
        robot, plan = write_demo(args.dir, args.duration)
    except OSError as exc:
        print(f"trunkplan demo: {args.dir}: cannot write: {exc.strerror or exc}", file=sys.stderr)
        return 2
    replaced = [p.name for p in (robot, plan) if p in there]
    print(f"wrote {robot} and {plan}" + (f" (replacing the {' and '.join(replaced)} there)" if replaced else ""))
    return 0
