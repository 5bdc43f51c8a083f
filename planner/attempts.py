"""Parallel plan attempts: independent seeds of one plan in forked processes, the best one kept.

python-fcl holds the GIL, so attempts run in processes. An :class:`AttemptPool` is owned by
whoever runs plans (the service's planning worker, the CLI) and handed to
:func:`planner.plan.plan`; it forks one child an attempt, at most ``workers`` at a time. A child
inherits the scene, the query and the scene's trunk checker by fork (nothing is pickled on the
way in) and sends its result back through a pipe. :meth:`AttemptPool.close` (or leaving its
``with`` block) stops children still running and reaps them all; no state lives in module globals.

Fork needs a parent without other threads holding locks: the service's planning workers are
spawned single-threaded processes and the CLI is single-threaded.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from multiprocessing.connection import wait

#: Seconds a child gets to exit after its result arrived or on close before it is killed [s].
_REAP_S = 5.0


class AttemptError(RuntimeError):
    """An attempt's process ended without a result (it crashed or was killed)."""


class AttemptPool:
    """Forked processes for parallel attempts of plans.

    workers : int, optional — attempts running at once (default: the CPU count)
    """

    def __init__(self, workers: int | None = None) -> None:
        self.workers = max(1, workers or os.cpu_count() or 1)
        self._ctx = multiprocessing.get_context("fork")
        self._live: dict = {}  # connection -> (index, process)
        self._closed = False

    def __enter__(self) -> AttemptPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def run(self, fn, jobs: list[tuple], until=None) -> list:
        """``[fn(*job) for job in jobs]``, each call in a forked child; results in job order.

        until : callable, optional — when a result satisfies ``until(result)``, the children still
            running are stopped, jobs not started are dropped, and their results are None (first wins)

        Re-raises an exception a call raised (in the parent, as raised in the child) and raises
        :class:`AttemptError` for a child that died without answering.
        """
        if self._closed:
            raise RuntimeError("the attempt pool is closed")
        results: list = [None] * len(jobs)
        pending = list(enumerate(jobs))
        try:
            while pending or self._live:
                while pending and len(self._live) < self.workers:
                    i, job = pending.pop(0)
                    self._fork(i, fn, job)
                for conn in wait(list(self._live)):
                    i, proc = self._live.pop(conn)
                    try:
                        kind, value = conn.recv()
                    except EOFError:
                        proc.join(_REAP_S)
                        raise AttemptError(
                            f"attempt {i + 1} ended without a result (exit code {proc.exitcode})"
                        ) from None
                    finally:
                        conn.close()
                    proc.join(_REAP_S)
                    if kind == "error":
                        raise value
                    results[i] = value
                    if until is not None and until(value):
                        pending.clear()
                        self._stop_live()
                        return results
        except BaseException:
            self._stop_live()
            raise
        return results

    def _fork(self, i: int, fn, job: tuple) -> None:
        recv, send = self._ctx.Pipe(duplex=False)
        proc = self._ctx.Process(target=_child, args=(send, fn, job), name=f"trunkplan-attempt-{i + 1}", daemon=True)
        proc.start()
        send.close()  # the child holds the sending end: EOF here when it dies
        self._live[recv] = (i, proc)

    def _stop_live(self) -> None:
        for conn, (_, proc) in list(self._live.items()):
            if proc.is_alive():
                proc.terminate()
            conn.close()
        deadline = time.monotonic() + _REAP_S
        for _, proc in self._live.values():
            proc.join(max(0.0, deadline - time.monotonic()))
            if proc.is_alive():
                proc.kill()
                proc.join()
        self._live.clear()

    def close(self) -> None:
        """Stop children still running, reap them; the pool takes no more work."""
        self._stop_live()
        self._closed = True


def _child(conn, fn, job) -> None:
    try:
        out = ("ok", fn(*job))
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which re-raises it
        out = ("error", exc)
    try:
        conn.send(out)
    except Exception as exc:  # an unpicklable exception: send its text
        conn.send(("error", AttemptError(f"{type(out[1]).__name__}: {out[1]}" if out[0] == "error" else repr(exc))))
    finally:
        conn.close()
