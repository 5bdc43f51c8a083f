"""The ``trunkplan`` command line (ARCHITECTURE.md §7).

Each subcommand lives in its own module under :mod:`trunkplan.cli` (or, for
benchmarks, :mod:`benchmarks`) exposing ``add_arguments(parser)`` and ``run(args) -> int``.
Modules are imported only when their command runs, so ``trunkplan --help`` stays fast.
Exit codes: 0 success, 1 the task failed, 2 bad input.

One error path: a command raises :class:`trunkplan.formats.InputError` for bad input (a file,
a field, an option) and :func:`main` prints it as ``trunkplan COMMAND: SOURCE: FIELD: PROBLEM``
and exits 2; commands print no error lines of their own.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

# name -> (module, help). A command appears only once its module exists.
COMMANDS: dict[str, tuple[str, str]] = {
    "serve": ("trunkplan.cli.serve", "run the planning service (embedded simulated controller by default)"),
    "controller-sim": ("trunkplan.cli.controller_sim", "run the simulated OctArm controller on its own"),
    "check": ("trunkplan.cli.check", "validity of postures in a scene: limits, collision, clearance"),
    "plan": ("trunkplan.cli.plan", "plan a scene query; prints the result JSON"),
    "execute": ("trunkplan.cli.execute", "stream a plan to a controller"),
    "live": ("trunkplan.cli.live", "hold the tip (or work towards a goal) while obstacles move, in real time"),
    "demo": ("trunkplan.cli.demo", "write a demo robot and self-motion plan (to try execute on)"),
    "scenes": ("trunkplan.cli.scenes", "validate robot and scene files and run their queries"),
    "bench": ("trunkplan.cli.bench", "run a benchmark against its baseline"),
    "view": ("trunkplan.cli.view", "interactive 3D viewer in the browser"),
    "render": ("trunkplan.cli.render", "static picture of a scene, posture or plan"),
    "db": ("trunkplan.cli.db", "the store's database: schema upgrade and status"),
    "executions": ("trunkplan.cli.executions", "stored executions and their logs (setpoints and feedback)"),
}


def _available() -> dict[str, tuple[str, str]]:
    return {name: spec for name, spec in COMMANDS.items() if importlib.util.find_spec(spec[0]) is not None}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # bad input: exit 2 with one line, as argparse does
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The command line; with ``only``, just that command's module is imported and its options
    added (the others are listed by name and help), so a command starts without the others' imports."""
    from trunkplan import __version__

    parser = _Parser(prog="trunkplan", description="Obstacle-aware redundancy planning for continuum trunks.")
    parser.add_argument("--version", action="version", version=f"trunkplan {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    for name, (module, help_) in _available().items():
        p = sub.add_parser(name, help=help_, description=help_)
        if only is not None and name != only:
            continue
        mod = importlib.import_module(module)
        mod.add_arguments(p)
        p.set_defaults(_module=mod)
    return parser


#: One-shot commands whose linear algebra is a few small matrices at a time (where more cores help,
#: they run processes: ``--attempts``): OpenBLAS starting its thread pool costs them more than it
#: ever gives back, and they have no use for pydantic plugins (observability hooks; looking them up
#: reads every installed package's metadata).
SMALL_MATRIX_COMMANDS = ("plan", "check", "scenes")
#: What :func:`one_shot_environment` sets for them, where the user has not set it.
ONE_SHOT_ENVIRONMENT = {"OPENBLAS_NUM_THREADS": "1", "PYDANTIC_DISABLE_PLUGINS": "__all__"}


def one_shot_environment(command: str | None) -> None:
    """:data:`ONE_SHOT_ENVIRONMENT` for :data:`SMALL_MATRIX_COMMANDS`, unless the user chose a value
    (``PYDANTIC_DISABLE_PLUGINS=`` keeps pydantic plugins): starting OpenBLAS's threads is ~40 % of
    numpy's import (60 ms of CPU on 2 cores). Only before numpy is imported (both are read then), so
    a caller that already runs numpy is left alone."""
    import os

    if command in SMALL_MATRIX_COMMANDS and "numpy" not in sys.modules:
        for key, value in ONE_SHOT_ENVIRONMENT.items():
            os.environ.setdefault(key, value)


#: Commands that serve until Ctrl-C or SIGTERM (cli/_stop.py): stopped, they exit 0, also when the
#: signal came while their modules were still being imported.
SERVE_UNTIL_STOPPED = ("view", "controller-sim")


def main(argv: list[str] | None = None) -> int:
    import signal
    import threading

    from ._stop import StopSignals

    # While the command's modules are imported, a Ctrl-C is a stop request honoured right after:
    # a KeyboardInterrupt raised inside an import can be swallowed or wrapped (pydantic-core turns
    # one during schema building into a SchemaError traceback; trimesh swallows it: cli/_stop.py).
    # Also where SIGINT was inherited as ignored (a background job of a non-interactive shell):
    # the previous disposition comes back after the imports. Not off the main thread (no handler there).
    main_thread = threading.current_thread() is threading.main_thread()
    with StopSignals((signal.SIGINT,) if main_thread else ()) as early:
        argv = sys.argv[1:] if argv is None else list(argv)
        first = next((a for a in argv if not a.startswith("-")), None)  # the command (no global options)
        one_shot_environment(first)
        from trunkplan.formats import InputError

        parser = build_parser(first if first in COMMANDS else None)
        args, extra = parser.parse_known_args(argv)
        if extra:  # the command's own usage and name, not the top level's (`trunkplan plan --qurey x`)
            _innermost(parser, args).error(f"unrecognized arguments: {' '.join(extra)}")
        name = " ".join(str(part) for part in (args.command, getattr(args, "action", None)) if part)
    if early.requested is not None:
        if args.command in SERVE_UNTIL_STOPPED:  # their stop, as a stop during their own start-up (exit 0)
            return 0
        print(f"trunkplan {name}: interrupted", file=sys.stderr)
        return 130
    try:
        code = int(args._module.run(args) or 0)
        sys.stdout.flush()  # here, not at exit: a reader that left is seen below
        return code
    except InputError as exc:
        print(f"trunkplan {name}: {_as_typed(exc, argv)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"trunkplan {name}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader of stdout has gone (``| head -1``): stop quietly, with the status of a command
        # that SIGPIPE ended. Commands print their results after their work (an execution has ended
        # by then); SIGPIPE itself stays ignored, so no write can kill a command mid-stream.
        _quiet_stdout()
        return 141


def _as_typed(exc, argv: list[str]) -> str:
    """The error's text, a file of the scenes folder that the user named by its name
    (``trunkplan scenes export shelf-scan``) shown within that folder (``shelf-scan.yaml``), not at
    its install path; a path the user typed stays as typed."""
    from pathlib import Path

    from trunkplan.formats import InputError
    from trunkplan.locations import scenes_dir

    if exc.source in argv:
        return str(exc)
    try:
        base = scenes_dir().resolve()
        rel = Path(exc.source).resolve().relative_to(base)
    except (ValueError, OSError):
        return str(exc)
    return str(InputError(rel, exc.field, exc.problem.replace(f"{base}/", "")))


def _innermost(parser: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.ArgumentParser:
    """The parser of the command (and sub-command, as ``scenes check``) that ``args`` ran."""
    while True:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        chosen = getattr(args, subs[0].dest, None) if subs else None
        if chosen not in (subs[0].choices if subs else {}):
            return parser
        parser = subs[0].choices[chosen]


def _quiet_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush has nowhere to fail."""
    import contextlib
    import os

    with contextlib.suppress(OSError, ValueError):  # (no stdout to point anywhere: nothing to flush either)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


if __name__ == "__main__":
    sys.exit(main())
