"""Shared plumbing for benchmark scripts: arguments, a results table, JSON output."""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


def count(lo: int, hi: int):
    """An argparse type: a whole number in ``lo … hi`` (``--runs 0`` is an error, not the default)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number {lo}..{hi}, got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected a whole number {lo}..{hi}, got {v}")
        return v
    return parse


def seconds(hi: float):
    """An argparse type: a finite time in (0, ``hi``] s."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected seconds in (0, {hi:g}], got {text!r}") from None
        if not 0 < v <= hi:  # NaN fails this too
            raise argparse.ArgumentTypeError(f"expected seconds in (0, {hi:g}], got {text}")
        return v
    return parse


#: ``--seed``: what a plan's seed takes (attempt seeds add to it)
seed = count(0, 2**32 - 1)


def out_path(folder: bool = False):
    """An argparse type: where results go, checked before the run (a run of minutes is not lost to a
    path it cannot write at the end): not a folder (or, with ``folder``, not a file), under a writable
    folder with no file in the way. Nothing is created until the results are written."""
    import os

    def parse(text: str) -> Path:
        path = Path(text)
        if not text:
            raise argparse.ArgumentTypeError("expected a path, got ''")
        if folder and path.exists() and not path.is_dir():
            raise argparse.ArgumentTypeError(f"{text} is a file; expected a folder for the results")
        if not folder and path.is_dir():
            raise argparse.ArgumentTypeError(f"{text} is a folder; expected a file name such as {path / 'out.json'}")
        parent = path if folder else path.parent
        there = parent
        while not there.exists() and there != there.parent:  # nothing is made here: the run makes it
            there = there.parent
        if not there.is_dir():
            raise argparse.ArgumentTypeError(f"cannot make the folder {parent}: {there} is a file")
        if not os.access(there, os.W_OK | os.X_OK) or not _can_create_in(there):
            raise argparse.ArgumentTypeError(f"cannot write in {there}")
        return path
    return parse


def _can_create_in(folder: Path) -> bool:
    """Whether a file can be made in ``folder`` (tried: ``os.access`` says yes to root on /proc, /sys,
    and read-only mounts); the probe is gone at once."""
    import tempfile

    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def parser(name: str, description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"trunkplan bench {name}", description=description)
    p.add_argument("--quick", action="store_true", help="small sizes (a smoke run, e.g. in tests)")
    p.add_argument("--out", type=out_path(), default=f"bench-results/{name}.json", help="JSON results file")
    p.add_argument("--json", action="store_true", help="print the JSON results on stdout instead of the table")
    p.add_argument("--seed", type=seed, default=0, help="random seed, 0..2^32-1")
    return p


def _json_safe(value):
    """``value`` with every non-finite float as None, so that it is JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


@dataclass
class Report:
    """Rows of one benchmark run, written as a table and as JSON."""

    name: str
    rows: list[dict] = field(default_factory=list)
    targets: list[dict] = field(default_factory=list)
    meta: dict = field(default_factory=dict)

    def row(self, **values) -> None:
        self.rows.append(values)

    def target(self, what: str, goal: str, value: float, met: bool, baseline=None) -> None:
        """A goal and whether it is met; ``baseline``: the same-run figure it is compared with (shown when given)."""
        row = {"target": what, "goal": goal, "measured": value, "met": bool(met)}
        if baseline is not None:
            row["baseline"] = baseline
        self.targets.append(row)

    def as_dict(self) -> dict:
        return {
            "benchmark": self.name,
            "python": platform.python_version(),
            "machine": platform.machine(),
            "numpy": np.__version__,
            "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            **self.meta,
            "rows": self.rows,
            "targets": self.targets,
        }

    def emit(self, args) -> None:
        data = _json_safe(self.as_dict())  # NaN and inf are not JSON: null (a strict parser refused NaN)
        text = json.dumps(data, indent=2, allow_nan=False)
        if args.json:
            print(text)
        else:
            self._print_tables()
        write_results(args.out, text + "\n", quiet=args.json)

    def _print_tables(self) -> None:
        from rich.console import Console
        from rich.markup import escape
        from rich.table import Table

        cols = list(dict.fromkeys(k for r in self.rows for k in r))
        cells = [[_fmt(r.get(c)) for c in cols] for r in self.rows]
        table = Table(title=f"trunkplan bench {self.name}")
        fixed = 0  # the value columns are never cut or folded: only the text columns wrap
        for i, c in enumerate(cols):
            text = c in ("case", "method")
            width = None if text else max([len(c)] + [len(row[i]) for row in cells])
            fixed += 0 if text else width + 3
            table.add_column(c, justify="left" if text else "right", min_width=width, no_wrap=not text)
        for row in cells:
            table.add_row(*(escape(v) for v in row))
        console = Console(file=sys.stdout, width=max(140, fixed + 60))
        console.print(table)
        t = Table(title="targets")
        with_base = any("baseline" in r for r in self.targets)
        for c in ("target", "goal", "measured", *(("baseline",) if with_base else ()), "met"):
            t.add_column(c)
        for r in self.targets:
            base = (_fmt(r.get("baseline")),) if with_base else ()
            t.add_row(escape(r["target"]), escape(r["goal"]), _fmt(r["measured"]), *base, "yes" if r["met"] else "NO")
        console.print(t)


class ResultsNotWritten(Exception):
    """The results were printed but their file could not be written (the run's exit status is 1)."""


def write_results(out: Path, text: str, quiet: bool = False) -> None:
    """Write a results file after the results were printed: a disk that filled or a folder that
    went away during a run of minutes loses the file, not the run (:class:`ResultsNotWritten`)."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
    except OSError as exc:
        why = exc.strerror or str(exc)
        if exc.filename and str(exc.filename) != str(out):
            why += f": {exc.filename}"
        raise ResultsNotWritten(f"results printed above but not written to {out}: {why}") from None
    if not quiet:
        print(f"results written to {out}")


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        if v != 0 and (abs(v) >= 1e5 or abs(v) < 1e-2):
            return f"{v:.3g}"
        return f"{v:.3f}"
    return str(v)


def make_progress():
    """A rich progress bar on stderr (transient: it disappears when done)."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        console=Console(file=sys.stderr),
        transient=True,
    )
