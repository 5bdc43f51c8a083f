"""Parallel plan attempts: independent seeds of one plan in forked processes, the best (or first) kept.

python-fcl holds the GIL, so attempts run in processes. An :class:`AttemptPool` is owned by
whoever runs plans (the service's planning worker, the CLI) and handed to
:func:`planner.plan.plan`. A child inherits the scene, the query and the scene's trunk checker
by fork (nothing is pickled on the way in), writes its pickled result to a pipe and leaves with
``os._exit`` (no interpreter teardown); it dies with its parent (``PR_SET_PDEATHSIG``), so a
planning worker killed for overrunning leaves no attempt running. No state lives in module
globals (but the cached handle of libc's ``prctl``).

Warm children. A fork is costly on the critical path of a first-wins answer (``trunkplan bench
latency``), and not for the fork itself (2 ms): after it every page is shared copy-on-write, so
the child *and the parent* take a page fault on each page they first write — every Python
object they touch, since touching one writes its reference count. That is 10–20 ms on a plan of
the tunnel problem. So a child stays alive after its answer (blocked on its pipe, idle) and runs
later jobs of the pool whose large arguments (the scene, its checker) are the very objects it
inherited (``is``); scalars (seed, clock, budget) and small picklable arguments (a query) are
sent pickled. Its pages are its own by then: a warm child's plan costs what the same plan costs
in the parent. A job that fits no idle child gets a new one, and an idle child is killed when
the pool needs its slot. The pool keeps what each child inherited alive.

Stopping. When a result satisfies ``until`` (first success wins), :meth:`AttemptPool.run`
returns at once. With ``stoppable`` (the jobs poll :attr:`AttemptPool.stop`, as the plan's
deadline checks do) the others are stopped through that shared flag: they end at their next
deadline check and stay warm; their answers are dropped at the start of the next run, which
kills one that has not answered within :data:`DRAIN_S`. Without it the others are killed
(SIGKILL: an attempt holds no resource outside its process). ``here`` runs the first job in the
calling process itself, warm, while children run the others. Dead children are reaped at the
start of the pool's next run and by :meth:`AttemptPool.close` (or leaving its ``with`` block),
which kills and waits for every child it ever started. No child outlives the pool; between
runs its children are idle or ending.

The collector's objects are frozen across each fork so that the child's collections do not
write to (and so copy) every page of the parent's heap. Fork needs a parent without other
threads holding locks the children need: the service's planning workers are spawned processes
whose only other thread sleeps (it watches the server's pid), and the CLI's only other thread
is its progress spinner on a terminal (the children never write to the terminal).
"""

from __future__ import annotations

import contextlib
import gc
import mmap
import os
import pickle
import selectors
import signal
import struct
import time

from trunkplan.lifetime import die_with_parent, libc_prctl

#: Seconds a stopped attempt may take to reach its next deadline check and answer before the next
#: run kills it [s]: far above the plan's longest step between checks.
DRAIN_S = 1.0

#: Argument types sent pickled to a warm child as they are.
_SCALARS = (int, float, str, bytes, bool, type(None))

#: Largest pickled size of another argument a warm child is sent [bytes]; a larger one (a scene
#: with meshes) must be the very object the child inherited, or the job gets a new child.
SMALL_ARG = 64 * 1024

_HEADER = struct.Struct("<Q")  # the length of each message on a pipe


class AttemptError(RuntimeError):
    """An attempt's process ended without a result (it crashed or was killed)."""


class StopFlag:
    """A flag the attempts of one run share across fork: one byte of anonymous shared memory.

    Set by the attempt whose answer satisfies the run's ``until`` (in a child before it writes the
    answer, or by the pool when the answer is the calling process's own): the other attempts see
    it at their next deadline check and stop (:attr:`planner.validity.Validity.stop`). Reading it
    is a memory read, cheap enough for every validity check.
    """

    def __init__(self) -> None:
        self._byte = mmap.mmap(-1, 1)  # MAP_SHARED | MAP_ANONYMOUS: the same page in every child

    def set(self) -> None:
        self._byte[0] = 1

    def clear(self) -> None:
        self._byte[0] = 0

    def is_set(self) -> bool:
        return self._byte[0] != 0


class _Inherited:
    """Stands, in a job sent to a warm child, for the argument the child inherited at that place."""


class _Child:
    """A forked child of the pool: its pipes, what it inherited, and the job it is running."""

    __slots__ = ("answers", "busy", "fn", "inherited", "jobs", "pid", "until")

    def __init__(self, pid: int, jobs: int, answers: int, fn, until, inherited: tuple) -> None:
        self.pid, self.jobs, self.answers = pid, jobs, answers  # jobs: our writing end; answers: our reading end
        self.fn, self.until, self.inherited = fn, until, inherited
        self.busy: int | None = None  # index of the job it is running (of this run, or of the last: ending)

    def message(self, i: int, fn, until, job: tuple) -> bytes | None:
        """``job`` as this idle child's next message, or None when it cannot run it. The function,
        ``until`` and each argument must be the very object the child inherited at that place (sent
        as a reference), a scalar, or a small picklable object (sent pickled, at most
        :data:`SMALL_ARG` bytes: a query, a module's function; never a scene's checker). An
        inherited object is the child's copy as it was at the fork: the pool's callers do not
        change their scenes, queries and checkers after making them (they are frozen dataclasses
        and a cache)."""
        if self.busy is not None or len(job) != len(self.inherited):
            return None
        out = []
        for a, b in zip((fn, until, *job), (self.fn, self.until, *self.inherited), strict=True):
            if type(a) in _SCALARS:
                out.append(a)
            elif a is b:
                out.append(_Inherited())
            else:
                try:
                    data = pickle.dumps(a, protocol=pickle.HIGHEST_PROTOCOL)
                except Exception:  # noqa: BLE001 - unpicklable (fcl objects, locks, lambdas): only by fork
                    return None
                if len(data) > SMALL_ARG:
                    return None
                out.append(a)
        return pickle.dumps((i, tuple(out)), protocol=pickle.HIGHEST_PROTOCOL)


class AttemptPool:
    """Forked processes for parallel attempts of plans, kept warm between runs.

    workers : int, optional — attempts running at once, and children kept (default: the CPU count)
    spare_cores_only : run attempts of a plan in parallel only on cores no other task is running
        on (:meth:`parallel_now`, which :func:`planner.plan.plan` asks); False: always in parallel
    """

    def __init__(self, workers: int | None = None, spare_cores_only: bool = True) -> None:
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.spare_cores_only = spare_cores_only
        self._children: list[_Child] = []
        self._unreaped: set[int] = set()  # pids that ended or were killed, not yet waited for
        self._closed = False
        #: set by the attempt whose answer satisfies a run's ``until`` (cleared at each run's start):
        #: the others poll it and stop (pass it to the jobs; :func:`planner.plan.plan` does)
        self.stop = StopFlag()
        #: CPU seconds each job of the last :meth:`run` took (in a new child: from the fork, its
        #: copy-on-write page faults included); None for a job without an answer
        self.cpu: list[float | None] = []
        #: indices of the last run's jobs in the order their answers arrived (with ``until``, the
        #: last one is the answer that satisfied it)
        self.answered: list[int] = []
        #: for each job of the last run: "here" (the calling process), "new" (a child forked for
        #: it) or "warm" (a child kept from an earlier job); None for a job not started
        self.ran_in: list[str | None] = []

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
            self.settle()  # this pool's own ending attempts are no other task
            n = min(n, spare_cores())
        return max(1, n)

    @property
    def children(self) -> set[int]:
        """Pids of this pool's children not yet reaped (working, idle, dying or exited)."""
        return {c.pid for c in self._children} | self._unreaped

    def run(self, fn, jobs: list[tuple], until=None, workers: int | None = None, here: bool = False,
            stoppable: bool = False) -> list:
        """``[fn(*job) for job in jobs]``, each call in a child (warm or forked for it); results in job order.

        until : callable, optional — when a result satisfies ``until(result)``, jobs not started are
            dropped, the others are stopped (``stoppable``) or killed, their results are None and
            the call returns at once (first wins)
        workers : int, optional — at most this many at once (default and upper bound: the pool's;
            with ``here``, this process counts as one of them while its job runs)
        here : run the first job in this process, warm (no fork, no copy-on-write faults), while
            children run the others. With ``until``, a child whose answer satisfies it sets
            :attr:`stop` first: the job here must poll it and end early when it is set (its result
            is then dropped: None, and the child's answer is returned)
        stoppable : the jobs poll :attr:`stop` and end soon once it is set: the losers of a first
            win are stopped, not killed, and their children stay warm

        Re-raises an exception a call raised (in the parent, as raised in the child) and raises
        :class:`AttemptError` for a child that died without answering.
        """
        if self._closed:
            raise RuntimeError("the attempt pool is closed")
        self.settle()  # every attempt of an earlier run has ended: none can set the flag below
        self.stop.clear()
        limit = min(self.workers, workers or self.workers)
        results: list = [None] * len(jobs)
        self.cpu, self.answered, self.ran_in = [None] * len(jobs), [], [None] * len(jobs)
        pending = list(enumerate(jobs))
        running: dict[int, _Child] = {}  # answers fd -> child
        sel = selectors.DefaultSelector()

        def start(i: int, job: tuple) -> None:
            for child in list(self._children):
                message = child.message(i, fn, until, job)
                if message is None:
                    continue
                try:
                    _send(child.jobs, message)
                except BaseException as exc:  # a message cut short leaves its pipe out of step: the child goes
                    self._kill(child)
                    if isinstance(exc, OSError):  # it had died (a broken pipe): another child, or a new one
                        continue
                    raise
                self.ran_in[i] = "warm"
                break
            else:
                child = self._fork(i, fn, job, until)
                self.ran_in[i] = "new"
            child.busy = i
            running[child.answers] = child
            sel.register(child.answers, selectors.EVENT_READ)

        def won() -> list:
            pending.clear()
            if stoppable:  # the others end at their next deadline check; their answers are dropped by the next run
                self.stop.set()
            else:
                for child in list(running.values()):
                    self._kill(child)
            return results

        kept = None  # the job here's answer when a child's win stopped it: returned if that win never arrives

        def fallback() -> bool:
            if kept is None or until is None or not until(kept[1]):
                return False
            results[kept[0]], self.cpu[kept[0]] = kept[1], kept[2]
            self.answered.append(kept[0])
            return True

        try:
            if here and pending:
                i, job = pending.pop(0)
                while pending and len(running) < limit - 1:  # the children start while this process works
                    start(*pending.pop(0))
                self.ran_in[i] = "here"
                c = time.process_time()
                value = fn(*job)
                if self.stop.is_set():  # a child won: its answer is read below
                    kept = (i, value, time.process_time() - c)
                else:
                    self.cpu[i] = time.process_time() - c
                    self.answered.append(i)
                    results[i] = value
                    if until is not None and until(value):
                        return won()
            while pending or running:
                while pending and len(running) < limit:
                    start(*pending.pop(0))
                for key, _ in sel.select():
                    child = running[key.fd]
                    answer = _receive(child.answers)  # (cut short by an exception: killed below, still running)
                    del running[key.fd]
                    sel.unregister(key.fd)
                    i, child.busy = child.busy, None
                    if answer is None:
                        self._kill(child)
                        code = self._wait(child.pid)
                        if fallback():
                            return won()
                        raise AttemptError(f"attempt {i + 1} ended without a result (exit code {code})")
                    kind, value, self.cpu[i] = pickle.loads(answer)
                    self.answered.append(i)
                    if kind == "error":
                        if fallback():
                            return won()
                        raise value
                    results[i] = value
                    if until is not None and until(value):
                        return won()
        except BaseException:
            for child in running.values():
                self._kill(child)
            self.reap()
            raise
        finally:
            sel.close()
        return results

    def _fork(self, i: int, fn, job: tuple, until) -> _Child:
        """A new child running ``job``; an idle child is killed first when the pool is full."""
        if len(self._children) >= self.workers:
            self._kill(next(c for c in self._children if c.busy is None))
        parent, prctl = os.getpid(), libc_prctl()  # ctypes loaded before the fork
        jobs_r, jobs_w = os.pipe()
        answers_r, answers_w = os.pipe()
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
            for fd in (jobs_r, jobs_w, answers_r, answers_w):
                os.close(fd)
            raise
        if pid == 0:  # the child: never returns into the caller's code
            try:
                for fd in (jobs_w, answers_r, *(fd for c in self._children for fd in (c.jobs, c.answers))):
                    os.close(fd)  # the other children's pipes are not this one's to hold open
                die_with_parent(parent, prctl)  # a worker killed for overrunning leaves no attempt running
                _serve(jobs_r, answers_w, fn, until, job, self.stop)
            finally:
                os._exit(1)
        if own:
            gc.unfreeze()
        os.close(jobs_r)
        os.close(answers_w)  # the child holds the writing end: EOF here when it dies
        child = _Child(pid, jobs_w, answers_r, fn, until, job)
        self._children.append(child)
        return child

    def _kill(self, child: _Child) -> None:
        """Kill ``child`` (it is reaped later) and drop its pipes."""
        with contextlib.suppress(ProcessLookupError):
            os.kill(child.pid, signal.SIGKILL)
        os.close(child.jobs)
        os.close(child.answers)
        self._children.remove(child)
        self._unreaped.add(child.pid)

    def settle(self) -> None:
        """Wait for the attempts the last run stopped to end, dropping their answers (killing those
        that do not answer within :data:`DRAIN_S`), and reap the dead children. Every run starts
        with it; call it to have no attempt of this pool running (before measuring, say)."""
        for child in [c for c in self._children if c.busy is None]:  # an idle child may have died (OOM killer)
            try:
                gone = os.waitpid(child.pid, os.WNOHANG)[0] != 0
            except ChildProcessError:
                gone = True
            if gone:
                os.close(child.jobs)
                os.close(child.answers)
                self._children.remove(child)
        ending = {c.answers: c for c in self._children if c.busy is not None}
        if ending:
            t_end = time.monotonic() + DRAIN_S
            with selectors.DefaultSelector() as sel:
                for fd in ending:
                    sel.register(fd, selectors.EVENT_READ)
                while ending and (left := t_end - time.monotonic()) > 0:
                    for key, _ in sel.select(left):
                        child = ending.pop(key.fd)
                        sel.unregister(key.fd)
                        try:
                            answer = _receive(child.answers)
                        except BaseException:  # cut short: its pipe is out of step
                            self._kill(child)
                            raise
                        if answer is None:  # it died
                            self._kill(child)
                        else:
                            child.busy = None
            for child in ending.values():  # never reached a deadline check
                self._kill(child)
        self.reap()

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
        """Kill every child (working or idle) and reap them all; the pool takes no more work."""
        for child in list(self._children):
            self._kill(child)
        self.reap()
        self._closed = True

    def __del__(self) -> None:  # a pool dropped without close still leaves no zombie behind
        try:
            if not self._closed and (self._children or self._unreaped):
                self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


def spare_cores(samples: int = 3, interval: float = 3e-4) -> int:
    """Cores free for this process and its children now: the usable CPUs less the tasks other than
    this one that are running or runnable (Linux's /proc/loadavg, the median of a few samples
    ``interval`` seconds apart; a first sample with every CPU free is taken at once: another task
    only seen busy for a moment is what the median is for; elsewhere every usable CPU)."""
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
            if counts[0] <= 1:  # nothing else runs: no need to look again
                return cpus
    except (OSError, ValueError, IndexError):
        return cpus
    others = sorted(counts)[len(counts) // 2] - 1
    return max(1, cpus - others)


def _send(fd: int, data: bytes) -> None:
    """Write one message (its length, then its bytes) to a pipe."""
    view = memoryview(_HEADER.pack(len(data)) + data)
    while view:
        view = view[os.write(fd, view):]


def _read(fd: int, n: int) -> bytes | None:
    """Exactly ``n`` bytes from a pipe, or None when it closes first (the other end died)."""
    buf = bytearray()
    while len(buf) < n:
        chunk = os.read(fd, min(n - len(buf), 1 << 20))
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


def _receive(fd: int) -> bytes | None:
    """One message from a pipe, or None when it closed (the other end died)."""
    header = _read(fd, _HEADER.size)
    if header is None:
        return None
    return _read(fd, _HEADER.unpack(header)[0])


def _serve(jobs: int, answers: int, fn, until, job: tuple, stop: StopFlag) -> None:
    """A child's life: run ``fn(*job)``, write ``("ok", result, cpu)`` or ``("error", exception, cpu)``
    pickled to ``answers`` (setting ``stop`` first when the result satisfies ``until``: the other
    attempts then stop), then wait for the next job on ``jobs``; leave when it closes."""
    here, t_cpu = (fn, until, *job), 0.0  # what it inherited; a forked child's clock starts at the fork
    while True:
        try:
            out = ("ok", fn(*job))
            if until is not None and until(out[1]):
                stop.set()
        except BaseException as exc:  # noqa: BLE001 - reported to the parent, which re-raises it
            out = ("error", exc)
        cpu = time.process_time() - t_cpu
        try:
            data = pickle.dumps((*out, cpu), protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # an unpicklable result or exception: send its text
            text = f"{type(out[1]).__name__}: {out[1]}" if out[0] == "error" else f"unpicklable result: {exc!r}"
            data = pickle.dumps(("error", AttemptError(text), cpu))
        del out
        _send(answers, data)
        message = _receive(jobs)
        if message is None:  # the pool let go of this child
            os._exit(0)
        _, sent = pickle.loads(message)
        fn, until, *args = (b if isinstance(a, _Inherited) else a for a, b in zip(sent, here, strict=True))
        job = tuple(args)
        t_cpu = time.process_time()
