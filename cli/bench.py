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
    module = importlib.import_module(f"trunkplan.benchmarks.{args.name}")
    return module.main(args.rest)
