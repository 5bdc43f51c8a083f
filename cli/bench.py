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
    import signal
    import sys
    import threading

    from trunkplan.benchmarks.common import ResultsNotWritten

    module = importlib.import_module(f"trunkplan.benchmarks.{args.name}")
    # SIGTERM unwinds as Ctrl-C does, so that the servers a bench started (serve, controller-sim,
    # a trivial app) are stopped by its own clean-up: they outlived a `kill PID` of the bench
    terminated = []

    def on_term(signum, _frame):
        terminated.append(signum)
        raise KeyboardInterrupt

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, on_term) if main_thread else None
    try:
        return module.main(args.rest)
    except ResultsNotWritten as exc:  # the results are on stdout; their file is not
        print(f"trunkplan bench {args.name}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if not terminated:
            raise
        print(f"trunkplan bench {args.name}: terminated (SIGTERM)", file=sys.stderr)
        return 128 + signal.SIGTERM
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
