"""Shared plumbing for benchmark scripts: arguments, a results table, JSON output."""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


def parser(name: str, description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"trunkplan bench {name}", description=description)
    p.add_argument("--quick", action="store_true", help="small sizes (a smoke run, e.g. in tests)")
    p.add_argument("--out", type=Path, default=Path("bench-results") / f"{name}.json", help="JSON results file")
    p.add_argument("--json", action="store_true", help="print the JSON results on stdout instead of the table")
    p.add_argument("--seed", type=int, default=0)
    return p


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
        data = self.as_dict()
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(data, indent=2) + "\n")
        if args.json:
            print(json.dumps(data, indent=2))
            return
        from rich.console import Console
        from rich.table import Table

        console = Console(file=sys.stdout, width=140)
        cols = list(dict.fromkeys(k for r in self.rows for k in r))
        table = Table(title=f"trunkplan bench {self.name}")
        for c in cols:
            table.add_column(c, justify="left" if c in ("case", "method") else "right")
        for r in self.rows:
            table.add_row(*(_fmt(r.get(c)) for c in cols))
        console.print(table)
        t = Table(title="targets")
        with_base = any("baseline" in r for r in self.targets)
        for c in ("target", "goal", "measured", *(("baseline",) if with_base else ()), "met"):
            t.add_column(c)
        for r in self.targets:
            base = (_fmt(r.get("baseline")),) if with_base else ()
            t.add_row(r["target"], r["goal"], _fmt(r["measured"]), *base, "yes" if r["met"] else "NO")
        console.print(t)
        console.print(f"results written to {args.out}")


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
