"""Parallel plan attempts: independent seeds of one plan in forked processes, the best (or first) kept.

python-fcl holds the GIL, so attempts run in processes. An :class:`AttemptPool` is owned by
whoever runs plans (the service's planning worker, the CLI) and handed to
:func:`planner.plan.plan`; it forks one child an attempt, at most ``workers`` at a time. A child
inherits the scene, the query and the scene's trunk checker by fork (nothing is pickled on the
way in), writes its pickled result to a pipe and leaves with ``os._exit`` (no interpreter
teardown); it dies with its parent (``PR_SET_PDEATHSIG``), so a planning worker killed for
overrunning leaves no attempt running. No state lives in module globals (but the cached handle
of libc's ``prctl``).

The fork is kept cheap, since with ``first`` it is on the critical path of the answer
(``trunkplan bench latency``): a bare ``os.fork`` (no ``multiprocessing`` bootstrap), and the
collector's objects frozen across the fork so that the child's collections do not write to (and
so copy) every page of the parent's heap. When a result satisfies ``until`` (first success wins),
:meth:`AttemptPool.run` kills the children still running (SIGKILL: an attempt holds no resource
outside its process) and returns at once; killed and finished children are reaped at the
start of the pool's next run and by :meth:`AttemptPool.close` (or leaving its ``with`` block),
which waits for every child it ever started. No child outlives the pool, and none is left
running when ``run`` returns or raises.

Fork needs a parent without other threads holding locks: the service's planning workers are
spawned processes whose only other thread sleeps (it watches the server's pid), and the CLI is
single-threaded.
"""

from __future__ import annotations

import contextlib
import gc
import os
import pickle
import selectors
import signal
import time

from trunkplan.lifetime import die_with_parent, libc_prctl


class AttemptError(RuntimeError):
    """An attempt's process ended without a result (it crashed or was killed)."""


class AttemptPool:
    """Forked processes for parallel attempts of plans.

    workers : int, optional — attempts running at once (default: the CPU count)
    spare_cores_only : fork attempts of a plan only onto cores no other task is running on
        (:meth:`parallel_now`, which :func:`planner.plan.plan` asks); False: always fork
    """

    def __init__(self, workers: int | None = None, spare_cores_only: bool = True) -> None:
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.spare_cores_only = spare_cores_only
        self._live: dict[int, tuple[int, int, bytearray]] = {}  # read fd -> (job index, pid, bytes so far)
        self._unreaped: set[int] = set()  # pids that ended or were killed, not yet waited for
        self._closed = False
        #: CPU seconds each job of the last :meth:`run` took in its child, from the fork to its
        #: answer (its copy-on-write page faults included); None for a job without an answer
        self.cpu: list[float | None] = []
        #: indices of the last run's jobs in the order their answers arrived (with ``until``, the
        #: last one is the answer that satisfied it)
        self.answered: list[int] = []

    def __enter__(self) -> AttemptPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def parallel_now(self, attempts: int) -> int:
        """How many of ``attempts`` to run at once now: at most ``workers``, and with
        ``spare_cores_only`` at most the cores no other task is running on (this process's own
        included). Two attempts sharing one core take twice as long each, plus the forks: on a
        busy machine one attempt after another in the caller's process answers sooner.
        """
        n = min(attempts, self.workers)
        if self.spare_cores_only and n > 1:
            n = min(n, spare_cores())
        return max(1, n)

    @property
    def children(self) -> set[int]:
        """Pids of this pool's children not yet reaped (running, dying or exited)."""
        return {pid for _, pid, _ in self._live.values()} | self._unreaped

    def run(self, fn, jobs: list[tuple], until=None, workers: int | None = None) -> list:
        """``[fn(*job) for job in jobs]``, each call in a forked child; results in job order.

        until : callable, optional — when a result satisfies ``until(result)``, the children still
            running are killed, jobs not started are dropped, their results are None and the call
            returns at once (first wins); the killed children are reaped by the next run or close
        workers : int, optional — at most this many at once (default and upper bound: the pool's)

        Re-raises an exception a call raised (in the parent, as raised in the child) and raises
        :class:`AttemptError` for a child that died without answering.
        """
        if self._closed:
            raise RuntimeError("the attempt pool is closed")
        self.reap()
        limit = min(self.workers, workers or self.workers)
        results: list = [None] * len(jobs)
        self.cpu, self.answered = [None] * len(jobs), []
        pending = list(enumerate(jobs))
        sel = selectors.DefaultSelector()
        try:
            while pending or self._live:
                while pending and len(self._live) < limit:
                    i, job = pending.pop(0)
                    sel.register(self._fork(i, fn, job), selectors.EVENT_READ)
                for key, _ in sel.select():
                    fd = key.fd
                    i, pid, buf = self._live[fd]
                    chunk = os.read(fd, 1 << 20)
                    if chunk:
                        buf += chunk
                        continue
                    sel.unregister(fd)  # EOF: the child wrote its whole answer, or died
                    os.close(fd)
                    del self._live[fd]
                    self._unreaped.add(pid)
                    if not buf:
                        raise AttemptError(f"attempt {i + 1} ended without a result (exit code {self._wait(pid)})")
                    kind, value, self.cpu[i] = pickle.loads(buf)
                    self.answered.append(i)
                    if kind == "error":
                        raise value
                    results[i] = value
                    if until is not None and until(value):
                        pending.clear()
                        self._kill_live()
                        return results
        except BaseException:
            self._kill_live()
            self.reap()
            raise
        finally:
            sel.close()
        return results

    def _fork(self, i: int, fn, job: tuple) -> int:
        parent, prctl = os.getpid(), libc_prctl()  # ctypes loaded before the fork
        r, w = os.pipe()
        # the parent's objects out of the child's collections, which would otherwise write to (and
        # so copy) every page of the heap; a process that froze them itself (the service's warm
        # worker) keeps its frozen set, and only what was frozen here is given back below
        own = gc.get_freeze_count() == 0
        if own:
            gc.freeze()
        try:
            pid = os.fork()
        except BaseException:
            if own:
                gc.unfreeze()
            os.close(r)
            os.close(w)
            raise
        if pid == 0:  # the child: never returns into the caller's code
            try:
                os.close(r)
                die_with_parent(parent, prctl)  # a worker killed for overrunning leaves no attempt running
                _child(w, fn, job)
            finally:
                os._exit(1)
        if own:
            gc.unfreeze()
        os.close(w)  # the child holds the writing end: EOF here when it is done or dies
        self._live[r] = (i, pid, bytearray())
        return r

    def _kill_live(self) -> None:
        """Kill the children still running (they are reaped later) and drop their pipes."""
        for fd, (_, pid, _) in self._live.items():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
            os.close(fd)
            self._unreaped.add(pid)
        self._live.clear()

    def _wait(self, pid: int) -> int | None:
        """Reap ``pid``; its exit code (negative: the signal that ended it)."""
        try:
            _, status = os.waitpid(pid, 0)
        except ChildProcessError:  # reaped elsewhere
            status = None
        self._unreaped.discard(pid)
        return None if status is None else os.waitstatus_to_exitcode(status)

    def reap(self) -> None:
        """Wait for the children that ended or were killed (none of them is still working)."""
        for pid in list(self._unreaped):
            self._wait(pid)

    def close(self) -> None:
        """Kill children still running, reap every child; the pool takes no more work."""
        self._kill_live()
        self.reap()
        self._closed = True

    def __del__(self) -> None:  # a pool dropped without close still leaves no zombie behind
        try:
            if not self._closed and (self._live or self._unreaped):
                self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


def spare_cores(samples: int = 3, interval: float = 3e-4) -> int:
    """Cores free for this process and its children now: the usable CPUs less the tasks other than
    this one that are running or runnable (Linux's /proc/loadavg, the median of a few samples
    ``interval`` seconds apart; elsewhere every usable CPU)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1
    counts = []
    try:
        for k in range(samples):
            if k:
                time.sleep(interval)
            with open("/proc/loadavg") as f:
                counts.append(int(f.read().split()[3].split("/")[0]))  # runnable tasks, this one included
    except (OSError, ValueError, IndexError):
        return cpus
    others = sorted(counts)[len(counts) // 2] - 1
    return max(1, cpus - others)


def _child(fd: int, fn, job) -> None:
    """Run ``fn(*job)``; write ``("ok", result, cpu)`` or ``("error", exception, cpu)`` pickled to ``fd``."""
    try:
        out = ("ok", fn(*job))
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which re-raises it
        out = ("error", exc)
    cpu = time.process_time()  # a forked child's clock starts at the fork
    try:
        data = pickle.dumps((*out, cpu), protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as exc:  # an unpicklable result or exception: send its text
        text = f"{type(out[1]).__name__}: {out[1]}" if out[0] == "error" else f"unpicklable result: {exc!r}"
        data = pickle.dumps(("error", AttemptError(text), cpu))
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]
    os.close(fd)
    os._exit(0)
