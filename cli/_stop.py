"""Ctrl-C and SIGTERM for the commands that serve until stopped (``view``, ``controller-sim``).

:class:`StopSignals` turns SIGINT and SIGTERM into a *stop request* — a flag the command's main
loop polls — instead of a ``KeyboardInterrupt`` raised wherever the main thread happens to be.
Two failures of the plain KeyboardInterrupt made ``trunkplan view`` ignore a Ctrl-C:

* **SIGINT inherited as ignored.** A command started as a background job of a non-interactive
  shell (``sh -c 'pytest … &'``, many CI runners) inherits SIGINT set to SIG_IGN, and Python
  then installs no KeyboardInterrupt handler at all: the signal was dropped by the kernel.
  Installing our own handler takes SIGINT back (as uvicorn does for ``trunkplan serve``).
* **A KeyboardInterrupt swallowed during start-up.** trimesh guards its optional imports with
  ``except BaseException``; a Ctrl-C landing there vanished, and the viewer went on to serve.
  A flag cannot be swallowed: a stop requested during start-up is honoured once start-up is over.

A second signal raises ``KeyboardInterrupt`` (the way out of a stop that hangs). Signal handlers
run in the main thread between bytecodes, so the handler only assigns a flag: it takes no lock
(a lock the interrupted main thread holds would deadlock it).
"""

from __future__ import annotations

import signal
import time

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """Context manager: SIGINT/SIGTERM set :attr:`requested`; the previous handlers come back on exit."""

    def __init__(self, signals=SIGNALS) -> None:
        self.signals = tuple(signals)
        self.requested: int | None = None  # the signal number, once one arrived
        self._previous: dict[int, object] = {}

    def _handle(self, signum, _frame) -> None:
        if self.requested is not None:
            raise KeyboardInterrupt  # the second one: stop waiting for a clean stop
        self.requested = signum

    def __enter__(self) -> StopSignals:
        for sig in self.signals:
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
        self._previous.clear()

    def wait(self, poll: float = 0.05) -> int:
        """Block until a stop is requested; return the signal number."""
        while self.requested is None:
            time.sleep(poll)  # a signal ends the sleep early only when its handler raises; poll is the latency
        return self.requested
