"""``trunkplan bench NAME``: run a benchmark script from :mod:`benchmarks`."""

from __future__ import annotations

import argparse
import importlib
import importlib.util

NAMES = ("kinematics", "collision", "planning", "streaming", "service", "store", "cluster", "direction", "pointcloud",
         "live", "startup", "latency")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    available = [n for n in NAMES if importlib.util.find_spec(f"trunkplan.benchmarks.{n}") is not None]
    parser.add_argument("name", choices=available, help="which benchmark")
    parser.add_argument("rest", nargs=argparse.REMAINDER, help="options passed to the benchmark (see NAME --help)")


def run(args: argparse.Namespace) -> int:
    import sys

    from trunkplan.benchmarks.common import ResultsNotWritten

    module = importlib.import_module(f"trunkplan.benchmarks.{args.name}")
    try:
        return module.main(args.rest)
    except ResultsNotWritten as exc:  # the results are on stdout; their file is not
        print(f"trunkplan bench {args.name}: {exc}", file=sys.stderr)
        return 1
