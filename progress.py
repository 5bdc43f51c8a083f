"""A shared rich progress bar for long CLI tasks: always on stderr, so ``--json`` stdout stays clean.

Use it as a context manager; ``advance`` takes a count, and ``enabled=False`` (``--quiet``,
tests) turns it into a no-op with the same interface::

    with progress("sampling", total=n) as bar:
        for chunk in chunks:
            ...
            bar.advance(len(chunk))
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager


class Bar:
    """Handle of one running task (see :func:`progress`)."""

    def __init__(self, prog=None, task=None) -> None:
        self._prog, self._task = prog, task
        self.completed = 0

    def advance(self, n: int = 1) -> None:
        self.completed += n
        if self._prog is not None:
            self._prog.advance(self._task, n)

    def describe(self, text: str) -> None:
        if self._prog is not None:
            self._prog.update(self._task, description=text)


@contextmanager
def progress(description: str, total: int | None, enabled: bool = True) -> Iterator[Bar]:
    """A transient rich progress bar on stderr for ``total`` steps (None: unknown total)."""
    if not enabled:
        yield Bar()
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(file=sys.stderr),
        transient=True,
    ) as prog:
        yield Bar(prog, prog.add_task(description, total=total))
