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
    # A Ctrl-C is recorded as well as raised: a KeyboardInterrupt raised inside a garbage-collector
    # callback is swallowed ("Exception ignored in ..."), and the bench then ran on to exit 0
    signalled = []

    def on_signal(signum, _frame):
        signalled.append(signum)
        raise KeyboardInterrupt

    main_thread = threading.current_thread() is threading.main_thread()
    previous = {}
    if main_thread:
        for sig in (signal.SIGTERM, signal.SIGINT):
            previous[sig] = signal.signal(sig, on_signal)
    try:
        code = module.main(args.rest)
    except ResultsNotWritten as exc:  # the results are on stdout; their file is not
        print(f"trunkplan bench {args.name}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if signal.SIGTERM not in signalled:
            raise
        print(f"trunkplan bench {args.name}: terminated (SIGTERM)", file=sys.stderr)
        return 128 + signal.SIGTERM
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if signal.SIGTERM in signalled:  # a signal swallowed on the way (the run is not a complete one)
        print(f"trunkplan bench {args.name}: terminated (SIGTERM)", file=sys.stderr)
        return 128 + signal.SIGTERM
    if signalled:
        raise KeyboardInterrupt
    return code
