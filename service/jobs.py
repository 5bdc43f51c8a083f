"""Planning off the event loop: a bounded process pool and admission control (plans are kept in the store).

python-fcl holds the GIL, so plans run in worker processes (spawned, so no threads or
locks are inherited from the server). Admission (:meth:`PlanPool.reserve`) comes before any
parsing; the server checks a scene's outline only, and the worker parses its meshes and point
clouds (a bad mesh comes back as the worker's InputError, answered 422 naming the field).
Each worker caches scenes (stored revisions by name,
revision and hash; inline scenes by digest) and their collision checkers, so repeated plans
in one scene pay for the fcl set-up once. A stored scene arrives with its content (from the
store): workers never re-read scene files, which may have changed since.
"""

from __future__ import annotations

import asyncio
import atexit
import contextlib
import logging
import multiprocessing
import multiprocessing.util  # noqa: F401 — registers its exit hook (join every child) before any pool's
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from .errors import Problem, scrub_paths

log = logging.getLogger("trunkplan.service")

# ---------------------------------------------------------------- worker side
_scenes: dict[tuple, Any] = {}
_pool = None  # this worker's AttemptPool (_attempt_pool)


def _warm(scenes_dir: str | None = None, robots_dir: str | None = None) -> None:
    """Worker initializer: import the heavy modules once, warm the scenes folder's checkers
    (:func:`.warmup.warm_worker`), and keep nanobind's exit-time "leaked ..." report
    (harmless, from OMPL's bindings) off the server's stderr."""
    import atexit

    import ompl  # noqa: F401  (imports are the slow part of a worker's first plan)
    import trunkplan.planner.plan  # noqa: F401
    from trunkplan.formats import load_robot, robot_names
    from trunkplan.planner.collision import TrunkChecker
    from trunkplan.planner.scene import Obstacle

    names = robot_names()
    if names:  # compile (or load from numba's cache) the checker's kernels before the first plan
        ball = Obstacle("warm-up", "sphere", (0.01,), np.array([5.0, 5.0, 5.0]), np.array([0.0, 0.0, 0.0, 1.0]))
        TrunkChecker(load_robot(names[0]), [ball])

    def _quiet_exit() -> None:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 2)

    atexit.register(_quiet_exit)
    from .warmup import warm_worker

    warm_worker(scenes_dir, robots_dir)


def _scene_in_worker(ref: dict):
    from trunkplan.planner.scene import load_scene, scene_from_mapping

    if ref["kind"] == "stored":
        key = ("stored", ref["name"], ref["revision"], ref["hash"])
        if key not in _scenes:
            import dataclasses

            scene = scene_from_mapping(ref["data"], ref["base_dir"], f"{ref['name']}.yaml",
                                       robots_dir=ref["robots_dir"])
            _scenes[key] = dataclasses.replace(scene, revision=ref["revision"])
    elif ref["kind"] == "file":
        path = Path(ref["path"])
        key = ("file", str(path), path.stat().st_mtime_ns)
        if key not in _scenes:
            _scenes[key] = load_scene(path, robots_dir=ref["robots_dir"])
    else:
        key = ("inline", ref["digest"])
        if key not in _scenes:
            _scenes[key] = scene_from_mapping(ref["data"], ref["base_dir"], "<inline scene>",
                                              robots_dir=ref["robots_dir"])
    if len(_scenes) > 32:  # keep the worker's memory bounded
        _scenes.pop(next(iter(_scenes)))
    return _scenes[key]


def run_plan(ref: dict, query_doc: dict | None, query_name: str | None, overrides: dict, seed: int | None,
             attempts: int, objective: str | None) -> dict:
    """Worker entry point: plan and return the ARCHITECTURE.md §5 result dict (never raises for planning failures)."""
    import dataclasses

    from trunkplan.planner.plan import AttemptPool, checker_for, plan, split_overrides
    from trunkplan.planner.scene import query_from_mapping

    scene = _scene_in_worker(ref)  # meshes and point clouds are parsed here, never in the server
    fields, kwargs = split_overrides(overrides)  # (budget, first: plan()'s, not the query's)
    query = scene.query(query_name) if query_name else query_from_mapping(query_doc, scene.robot, "request")
    if fields:
        query = dataclasses.replace(query, **fields)
    checker = checker_for(scene)  # the planner's checker cache: built once a scene
    result = plan(scene, query, seed=seed, attempts=attempts, objective=objective, checker=checker,
                  pool=_attempt_pool(AttemptPool), **kwargs)
    return result.to_dict()


def _attempt_pool(make):
    """This worker's pool of parallel attempts, kept for its life: its children stay warm between
    plans of the same stored scene (planner.attempts), and die with the worker."""
    global _pool
    if _pool is None:
        _pool = make()
    return _pool


def scene_hash_job(data: dict, base_dir: str, source: str, robots_dir: str) -> str:
    """Worker entry point of a scene upload: build the whole scene (meshes, point clouds) and
    return its content hash; an InputError names the bad field."""
    from trunkplan.planner.scene import scene_from_mapping

    return scene_from_mapping(data, base_dir, source, robots_dir=robots_dir).hash


# ---------------------------------------------------------------- worker process
def _die_with_parent(parent_pid: int) -> None:
    """Exit when the server dies, even by SIGKILL: PR_SET_PDEATHSIG on Linux, and a watch thread
    (the death signal follows the thread that spawned the worker; the watch covers any race)."""
    from trunkplan.lifetime import die_with_parent

    die_with_parent(parent_pid)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _limit_memory(memory_mb: int | None) -> None:
    if memory_mb:
        import resource

        limit = int(memory_mb) * 1024 * 1024
        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        if hard != resource.RLIM_INFINITY:
            limit = min(limit, hard)
        resource.setrlimit(resource.RLIMIT_AS, (limit, hard))


def _worker_main(conn, parent_pid: int, memory_mb: int | None, warm_args: tuple = (None, None)) -> None:
    """One planning worker: warm up (``warm_args``: the scenes and robots folders whose checkers it
    builds before its first plan), say ready, then run one job at a time from the pipe."""
    # Ctrl-C in a terminal signals the whole process group: the server stops its workers itself
    # (a KeyboardInterrupt here would print a traceback for each idle worker)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent_pid)
    _limit_memory(memory_mb)
    try:
        _warm(*warm_args)
    except BaseException as exc:  # noqa: BLE001 — an import or the kernels failed: the pool says why
        if isinstance(exc, MemoryError):
            why = ("out of memory" + (f" (its address space is bounded at {memory_mb} MB: TRUNKPLAN_WORKER_MEMORY_MB)"
                                      if memory_mb else ""))
        else:
            why = f"{type(exc).__name__}: {exc}"[:300]
        with contextlib.suppress(Exception):
            conn.send(("failed", why))
        return
    conn.send(("ready", os.getpid()))
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        fn, args = job
        try:
            out = ("ok", fn(*args))
        except MemoryError:
            out = ("oom", memory_mb)
        except BaseException as exc:  # noqa: BLE001 — reported to the server, which logs it as a 500
            out = ("err", exc)
        try:
            conn.send(out)
        except Exception as exc:  # an unpicklable exception: send its text
            conn.send(("err", RuntimeError(f"{type(out[1]).__name__}: {exc}")))


# ---------------------------------------------------------------- server side
class _Worker:
    def __init__(self, ctx, memory_mb: int | None, warm_args: tuple = (None, None)):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, os.getpid(), memory_mb, warm_args),
                                name="trunkplan-worker")
        self.proc.start()
        child.close()

    @property
    def pid(self) -> int | None:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.is_alive()

    def kill(self) -> None:
        with contextlib.suppress(Exception):
            self.proc.kill()
        with contextlib.suppress(Exception):
            self.proc.join(2.0)
        with contextlib.suppress(Exception):
            self.conn.close()


ACQUIRE_TIMEOUT_S = 120.0  #: a queued plan waits this long for a worker at most


class _WorkerLost(Exception):
    pass


#: A worker that fails to warm up is retried after 1 s, then 2, 4, ... at most this long [s].
WARM_RETRY_MAX_S = 30.0


class Readiness:
    """When the pool's first workers were all warm (``ready``, ``warm_s``), or why not (``error``)."""

    def __init__(self) -> None:
        self.ready, self.error, self.warm_s = False, None, None
        self._t0 = time.monotonic()

    def mark(self, before=None) -> None:
        if before is not None:
            try:
                before()
            except Exception as exc:  # noqa: BLE001 — ready anyway; the health detail says what failed
                self.error = f"warm-up of the app process failed: {exc}"
                log.warning("%s", self.error)
        self.warm_s = time.monotonic() - self._t0
        self.ready = True


class PlanPool:
    """At most ``workers`` plans run and ``queue`` wait; beyond that, 503 with Retry-After.

    Self-healing: a worker that dies (OOM killer, kill -9) is replaced, and while the pool has
    fewer ready workers than it should :attr:`health` is ``"degraded"``; a plan running past its
    timeout is killed with its worker, which is replaced. Each worker's address space is bounded
    (RLIMIT_AS, ``memory_mb``), and workers exit when the server dies.
    """

    def __init__(self, workers: int, queue: int, retry_after_s: int, memory_mb: int | None = None,
                 warm: tuple[str, str] | None = None):
        self.workers, self.capacity, self.retry_after = workers, workers + queue, retry_after_s
        self.memory_mb = memory_mb
        self._warm_args = tuple(warm) if warm else (None, None)  # (scenes_dir, robots_dir) each worker warms
        self.readiness = Readiness() if warm is not None else None  # GET /v1/health/ready
        self._before_ready = None
        self._ctx = multiprocessing.get_context("spawn")
        self._pending = 0
        self._lock = threading.Lock()
        self._all: list[_Worker] = []  # every live worker (busy, idle or warming up)
        self._idle: asyncio.Queue | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop = threading.Event()
        #: set by serve's stop signal: workers that end now (the same signal, sent to the process
        #: group, by systemd or `timeout`) are not replaced
        self.stopping = False
        self._wake = threading.Event()
        self._monitor: threading.Thread | None = None
        self.replaced = 0
        self._healing = 0  # replacements under way
        #: why the last worker failed to warm up, while workers keep failing (None once one is ready)
        self.start_problem: str | None = None
        self._warm_failures = 0  # in a row

    def start(self, before_ready=None) -> None:
        """Spawn the workers (in the monitor thread); ``before_ready`` (a callable, e.g. the
        catalog's warm-up) runs once the first workers are up, before the pool counts as ready."""
        self._before_ready = before_ready
        try:
            self._loop = asyncio.get_running_loop()
        except RuntimeError:
            self._loop = None
        self._idle = asyncio.Queue()
        # the monitor thread spawns every worker (PR_SET_PDEATHSIG follows the spawning thread: it must live)
        self._monitor = threading.Thread(target=self._watch, name="plan-pool-monitor", daemon=True)
        self._monitor.start()
        # A process that exits without closing the pool (no lifespan shutdown) must not hang in
        # multiprocessing's exit hook, which joins children: atexit runs this one first (LIFO).
        atexit.register(self.shutdown)

    def _spawn_ready(self) -> None:
        w = _Worker(self._ctx, self.memory_mb, self._warm_args)
        with self._lock:
            self._all.append(w)
        why = None
        try:
            deadline = time.monotonic() + 300
            while not w.conn.poll(0.2):
                if self._stop.is_set() or not w.alive() or time.monotonic() > deadline:
                    why = "no word within 300 s" if w.alive() else None
                    raise EOFError
            kind, value = w.conn.recv()
            if kind != "ready":
                why = str(value)
                raise EOFError
        except (EOFError, OSError):
            if self._stop.is_set():  # shut down while warming up
                self._forget(w)
                return
            self._forget(w)
            why = why or f"it died (exit code {w.proc.exitcode})"
            self._warm_failures += 1
            # clients read it (GET /v1/health/ready needs no token): no server paths; the log has them
            self.start_problem = f"a planning worker could not start: {scrub_paths(why)}"
            delay = min(WARM_RETRY_MAX_S, 2.0 ** (self._warm_failures - 1))
            log.error("planning worker %s could not start while warming up: %s; retrying in %.0f s",
                      w.pid, why, delay)
            self._stop.wait(delay)  # (a worker that cannot start would otherwise be respawned every second)
            return
        self._warm_failures, self.start_problem = 0, None
        w.ready = True
        if self._stop.is_set():
            self._forget(w)
        elif self._loop is not None:
            self._loop.call_soon_threadsafe(self._idle.put_nowait, w)

    def _forget(self, w: _Worker) -> None:
        w.kill()
        with self._lock:
            if w in self._all:
                self._all.remove(w)
        self._wake.set()

    def _watch(self) -> None:
        first = True
        while not self._stop.is_set():
            with self._lock:
                dead = [w for w in self._all if not w.alive()]
            if dead:
                self._healing = len(dead)
            for w in dead:
                if self.stopping:  # the stop signal of the process group ended it too: not replaced
                    log.info("planning worker %s ended (exit code %s) as the service stops", w.pid, w.proc.exitcode)
                else:
                    log.warning("planning worker %s died (exit code %s); replacing it", w.pid, w.proc.exitcode)
                self._forget(w)
            with self._lock:
                missing = 0 if self.stopping else self.workers - len(self._all)
            if missing > 0 and not first:
                self._healing = missing
            for _ in range(max(0, missing)):
                if self._stop.is_set():
                    break
                if not first:
                    self.replaced += 1
                self._spawn_ready()
            self._healing = 0
            if first and self.readiness is not None:
                self.readiness.mark(self._before_ready)
            first = False
            self._wake.wait(0.25)
            self._wake.clear()

    @property
    def ready(self) -> bool:
        """The first workers have warmed up and one at least serves (GET /v1/health/ready)."""
        return self.readiness is None or (self.readiness.ready and self.serving())

    def serving(self) -> bool:
        """Whether a worker is warm and alive (busy or idle)."""
        with self._lock:
            return any(getattr(w, "ready", False) and w.alive() for w in self._all)

    def shutdown(self) -> None:
        atexit.unregister(self.shutdown)
        self._stop.set()
        self._wake.set()
        with self._lock:
            workers, self._all = list(self._all), []
        for w in workers:
            if not getattr(w, "ready", False):
                w.kill()  # still warming up: nothing to finish
                continue
            with contextlib.suppress(Exception):  # idle: exits at once; busy: after its plan
                w.conn.send(None)
        deadline = time.monotonic() + 5.0
        for w in workers:
            w.proc.join(max(0.0, deadline - time.monotonic()))
            w.kill()
        if self._monitor is not None:
            self._monitor.join(5.0)

    @property
    def pending(self) -> int:
        return self._pending

    def status(self) -> dict:
        """The health document's ``planner`` entry."""
        if self._stop.is_set() or self._idle is None:
            state = "stopped"
        else:
            state = "recovering" if self.health == "degraded" else "running"
        return {"kind": "local", "state": state, "workers": self.workers, "pending": self._pending,
                "capacity": self.capacity}

    def pids(self) -> list[int]:
        with self._lock:
            return [w.pid for w in self._all if w.pid is not None]

    @property
    def health(self) -> str:
        """``"degraded"`` from a worker's death until its replacement is ready, else ``"ok"``."""
        with self._lock:
            dead = any(not w.alive() for w in self._all)
        return "degraded" if dead or self._healing else "ok"

    async def _acquire(self) -> _Worker:
        while True:
            w = await self._idle.get()
            if w.alive():
                w.busy = True
                return w
            self._forget(w)

    def _release(self, w: _Worker) -> None:
        w.busy = False
        if w.alive() and not self._stop.is_set():
            self._idle.put_nowait(w)
        else:
            self._forget(w)

    async def _call(self, w: _Worker, fn, args, timeout: float):
        loop = asyncio.get_running_loop()
        try:
            w.conn.send((fn, args))
        except (OSError, EOFError, ValueError):
            raise _WorkerLost from None
        ready = loop.create_future()
        fd = w.conn.fileno()
        loop.add_reader(fd, lambda: ready.done() or ready.set_result(None))
        try:
            await asyncio.wait_for(ready, timeout)
        except TimeoutError:
            log.warning("plan on worker %s past its bound of %.1f s: killing the worker", w.pid, timeout)
            w.kill()
            raise Problem(504, "TIMED_OUT", f"the plan did not finish within {timeout:.1f} s; it was stopped") from None
        finally:
            loop.remove_reader(fd)
        try:
            kind, value = await asyncio.to_thread(w.conn.recv)
        except (EOFError, OSError):
            raise _WorkerLost from None
        if kind == "oom":
            w.kill()  # a worker that ran out of memory is not trusted again: it is replaced
            raise Problem(422, "OUT_OF_MEMORY", f"the plan needed more than a worker's memory bound ({value} MB)")
        if kind == "err":
            raise value
        return value

    def reserve(self) -> Slot:
        """Admission: take a place among the running and queued plans, or 503 SERVER_BUSY at once.

        Taken before the request's scene is parsed, so a full pool costs a flood nothing; hand the
        slot to :meth:`submit` (which gives it back) or :meth:`Slot.release` it."""
        with self._lock:
            if self._pending >= self.capacity:
                raise Problem(503, "SERVER_BUSY", f"{self._pending} plans are running or queued (capacity "
                              f"{self.capacity}); retry later", headers={"Retry-After": str(self.retry_after)})
            self._pending += 1
        return Slot(self)

    def _give_back(self) -> None:
        with self._lock:
            self._pending -= 1

    async def submit(self, fn, *args, timeout: float, slot: Slot | None = None) -> Any:
        """Run ``fn(*args)`` on a worker; ``slot`` from :meth:`reserve` (else one is reserved here)."""
        slot = slot if slot is not None else self.reserve()
        try:
            if self._idle is None or self._stop.is_set():
                raise Problem(503, "SERVER_BUSY", "the planning pool is not running",
                              headers={"Retry-After": str(self.retry_after)})
            problem = self.start_problem
            if problem is not None and not self.serving():  # no worker at all, and none can start: at once
                raise Problem(503, "PLANNER_UNAVAILABLE", f"{problem} (see the service's log); retry later",
                              headers={"Retry-After": str(self.retry_after)})
            for attempt in range(2):  # a worker lost under a plan: once more on another (plans are pure)
                try:
                    w = await asyncio.wait_for(self._acquire(), ACQUIRE_TIMEOUT_S)
                except TimeoutError:
                    raise Problem(503, "PLANNER_UNAVAILABLE", f"no planning worker was free within "
                                  f"{ACQUIRE_TIMEOUT_S:.0f} s; retry later",
                                  headers={"Retry-After": str(self.retry_after)}) from None
                try:
                    return await self._call(w, fn, args, timeout)
                except _WorkerLost:
                    log.warning("planning worker %s died during a plan (exit code %s)", w.pid, w.proc.exitcode)
                    w.kill()
                    if attempt:
                        raise Problem(503, "WORKER_LOST", "the planning worker died during the plan (e.g. out of "
                                      "memory); it is being replaced, retry later",
                                      headers={"Retry-After": str(self.retry_after)}) from None
                finally:
                    self._release(w)
        finally:
            slot.release()


class Slot:
    """A place in a :class:`PlanPool` taken at admission; given back exactly once."""

    def __init__(self, pool: PlanPool) -> None:
        self._pool, self._held = pool, True

    def release(self) -> None:
        if self._held:
            self._held = False
            self._pool._give_back()
