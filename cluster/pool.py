"""The Ray planner backend: warm planner actors behind a bounded queue, routed by scene hash.

    pool = RayPlanPool(address="auto", queue=8)
    pool.start()                         # connects (ray.init) and starts the actors
    fut = pool.submit(job, timeout=30)   # Future[dict]; ClusterBusy when full; timeout: the run bound at least
    result = fut.result()                # the result document (ARCHITECTURE.md §5), or a ClusterError
    pool.shutdown()

A *job* is the mapping :func:`plan_job` builds from the arguments the service passes to its
local pool's worker (``run_plan(ref, query_doc, query_name, overrides, seed, attempts, objective)``):
``{"scene": ref, "query": doc | None, "query_name": str | None, "overrides": {...}, "seed", "attempts",
"objective"}``, plus an optional ``"time_limit"``: the per-attempt limit the pool enforces (default:
``overrides["time_limit"]``, else ``default_time_limit``).

Behaviour
  * **Warm actors, routed by scene.** ``actors`` long-lived :class:`~trunkplan.cluster.replica.PlannerReplica`
    actors (default: one per CPU of the cluster), spread over the nodes, each running one plan at a
    time. A job goes to the first *idle* actor in its scene's rendezvous-hash order: with spare
    capacity every plan of a scene lands on the same actor, so the scene's checker is built once
    per actor; under load a scene spills over to the next actors in its order. Each actor keeps
    at most ``checkers`` scenes (LRU).
  * **Admission.** At most ``actors + queue`` jobs are running or waiting; beyond that
    :meth:`submit` raises :class:`ClusterBusy` (the service answers 503 with Retry-After).
    Jobs wait here, in the pool, not in Ray: an actor is given a job only when it is idle, so
    the time bound counts from the start of the plan and a dying actor takes only its own job.
  * **Time bound.** A plan running longer than ``time_limit × attempts + grace_s`` is abandoned:
    its actor is killed (C++ planning code cannot be interrupted) and replaced, and the future
    fails with :class:`PlanTimedOut` (a ``timeout`` given to :meth:`submit` raises that bound to at
    least itself). A job that cannot start within ``max_wait_s`` (no actor free) fails with
    :class:`PlanLost`.
  * **Failures.** An actor or node that dies mid-plan: the job is retried once on another actor
    (the dead one is replaced in the background); a second death fails it with :class:`PlanLost`.
    An exception raised by the planning code itself fails the job with :class:`PlanFailed` and is not retried.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import logging
import queue as queue_mod
import socket
import threading
import time
from collections import deque
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger("trunkplan.cluster")


#: How long the start waits for the CPUs its actors need to be free (an earlier service's actors
#: end within seconds of it) [s].
CAPACITY_WAIT_S = 15.0


#: How often the pool probes the Ray head's port [s], how long a probe's connect may take [s], and
#: how many probes in a row must fail before the head counts as lost [-].
HEAD_PROBE_S = 2.0
PROBE_CONNECT_S = 2.0
HEAD_MISSES = 2


def head_address(address: str | None) -> str | None:
    """The HOST:PORT that answers for the cluster this process is connected to: a Ray Client
    address's server, else the GCS (the head); None when Ray does not say."""
    if address and address.startswith("ray://"):
        return address.removeprefix("ray://")
    try:
        import ray

        gcs = ray.get_runtime_context().gcs_address
    except Exception:  # noqa: BLE001 — an older Ray, a client connection
        gcs = None
    if gcs:
        return str(gcs)
    return address if address and address != "auto" and ":" in address else None


def capacity_problem(actors: int | None, num_cpus: float = 1.0, wait_s: float = CAPACITY_WAIT_S,
                     task: bool = False) -> str | None:
    """Why the connected cluster cannot start ``actors`` planner actors (with ``task``: one task) of
    ``num_cpus`` CPUs each (None when it can, at once or within ``wait_s``; ``actors`` None: as
    many as it has CPUs)."""
    import ray

    deadline = time.monotonic() + wait_s
    while True:
        total = float(ray.cluster_resources().get("CPU", 0.0))
        free = float(ray.available_resources().get("CPU", 0.0))
        n = 1 if task else actors or max(1, int(total // num_cpus))
        need = n * num_cpus
        if need > total or need <= free or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    who = "a task needs" if task else f"--ray-actors: {n} planner actors need"
    if need > total:
        return f"{who} {need:g} CPUs; the cluster has {total:g}: ask for fewer or add nodes"
    if need > free:
        return (f"{who} {need:g} CPUs; {free:g} of the cluster's {total:g} are free (other jobs hold the rest, "
                f"e.g. a service's planner actors): free them or add nodes")
    return None


class ClusterError(Exception):
    """Base of the pool's errors; ``status``/``code`` say how an HTTP front end should answer."""

    status = 503
    code = "PLANNER_UNAVAILABLE"

    def __init__(self, message: str, retry_after: int | None = None):
        super().__init__(message)
        self.retry_after = retry_after


class ClusterBusy(ClusterError):
    """The queue is full: try again after ``retry_after`` seconds."""

    code = "SERVER_BUSY"


class PlanTimedOut(ClusterError):
    """The plan ran past its time bound; its actor was replaced."""

    status = 504
    code = "TIMED_OUT"


class PlanLost(ClusterError):
    """The plan's actor (or node) died twice, or no actor was available in time."""


class PlanFailed(ClusterError):
    """The planning code raised (a defect, not a planning failure: those are result statuses)."""

    status = 500
    code = "INTERNAL_ERROR"


def plan_job(ref: dict, query_doc: dict | None, query_name: str | None, overrides: dict | None,
             seed: int | None, attempts: int = 1, objective: str | None = None) -> dict:
    """The job mapping, from the local pool worker's arguments (``trunkplan.service.jobs.run_plan``)."""
    return {"scene": ref, "query": query_doc, "query_name": query_name, "overrides": dict(overrides or {}),
            "seed": seed, "attempts": attempts, "objective": objective}


def scene_hash(ref: dict) -> str:
    """The routing key of a scene reference: its content hash (given, the inline digest, or the file's bytes)."""
    if ref.get("hash"):
        return str(ref["hash"])
    if ref["kind"] == "inline":
        return str(ref["digest"])
    return _file_hash(ref["path"])


_FILE_HASHES: dict[tuple, str] = {}


def _file_hash(path: str) -> str:
    import os

    st = os.stat(path)
    key = (path, st.st_mtime_ns, st.st_size)
    h = _FILE_HASHES.get(key)
    if h is None:
        with open(path, "rb") as f:
            h = hashlib.sha256(f.read()).hexdigest()
        if len(_FILE_HASHES) > 1024:
            _FILE_HASHES.clear()
        _FILE_HASHES[key] = h
    return h


def rendezvous_order(key: str, slots: int) -> list[int]:
    """Slot indices by decreasing rendezvous (highest-random-weight) score for ``key``."""
    def score(i: int) -> bytes:
        return hashlib.blake2b(f"{key}/{i}".encode(), digest_size=8).digest()

    return sorted(range(slots), key=score, reverse=True)


@dataclass
class _Job:
    doc: dict
    key: str
    future: Future
    deadline: float  # start by then, else PlanLost
    wait: float  # seconds a job may wait for an actor (again after a retry)
    bound: float  # seconds a plan may run
    retries: int = 1
    tried: set[int] = field(default_factory=set)
    started: float | None = None
    submitted: float = field(default_factory=time.monotonic)


@dataclass
class _Slot:
    index: int
    actor: Any = None
    state: str = "starting"  # starting | ready | dead
    job: _Job | None = None
    ref: Any = None  # the running plan's ObjectRef
    ready_ref: Any = None
    pid: int | None = None  # the actor's process id (on its node), once ready
    generation: int = 0
    started_at: float = field(default_factory=time.monotonic)


class RayPlanPool:
    """Planner actors on a Ray cluster with the local pool's admission rules (see the module docstring)."""

    def __init__(self, address: str | None = "auto", actors: int | None = None, queue: int = 8,
                 retry_after_s: int = 2, checkers: int = 8, grace_s: float = 10.0, num_cpus: float = 1.0,
                 max_wait_s: float = 60.0, start_timeout_s: float = 120.0, namespace: str = "trunkplan",
                 default_time_limit: float = 30.0, init_kwargs: dict | None = None):
        self.address, self.n_actors, self.queue_size = address, actors, queue
        self.retry_after, self.checkers, self.grace_s = retry_after_s, checkers, grace_s
        self.num_cpus, self.max_wait_s, self.start_timeout_s = num_cpus, max_wait_s, start_timeout_s
        #: the head's HOST:PORT the pool probes (None: not known), and since when it has not answered
        self.head: str | None = None
        self.head_lost_at: float | None = None
        self._head_stop = threading.Event()
        self.namespace, self.init_kwargs = namespace, dict(init_kwargs or {})
        self.default_time_limit = default_time_limit
        self._slots: list[_Slot] = []
        self._queue: deque[_Job] = deque()
        self._events: queue_mod.SimpleQueue = queue_mod.SimpleQueue()
        self._lock = threading.Lock()
        self._pending = 0
        self._thread: threading.Thread | None = None
        self._running = False
        self.stats = {"submitted": 0, "retried": 0, "timed_out": 0, "lost": 0, "replaced": 0, "rejected": 0}

    # ------------------------------------------------------------ life cycle
    @property
    def capacity(self) -> int:
        return len(self._slots) + self.queue_size

    @property
    def workers(self) -> int:
        return len(self._slots)

    @property
    def pending(self) -> int:
        return self._pending

    def start(self) -> None:
        """Connect and start the actors (a second call, on a running pool, does nothing)."""
        import ray

        if self._running:
            return
        if not ray.is_initialized():
            ray.init(address=self.address, namespace=self.namespace, log_to_driver=False,
                     logging_level="ERROR", **self.init_kwargs)
        problem = capacity_problem(self.n_actors, self.num_cpus)
        if problem:  # the actors would wait for CPUs until the start timeout, and then fail
            raise ClusterError(problem, retry_after=self.retry_after)
        n = self.n_actors or max(1, int(ray.cluster_resources().get("CPU", 1) // self.num_cpus))
        self._slots = [_Slot(i) for i in range(n)]
        for slot in self._slots:
            self._spawn(slot)
        try:
            pids = ray.get([s.ready_ref for s in self._slots], timeout=self.start_timeout_s)
        except Exception as exc:
            self._kill_all()
            raise ClusterError(f"the planner actors did not start within {self.start_timeout_s:.0f} s: {exc}",
                               retry_after=self.retry_after) from None
        # every actor answered: ready now, not when the loop gets to its "ready" event (a first job
        # queued before that went to whichever actor's event came first, not to its scene's home)
        for slot, pid in zip(self._slots, pids, strict=True):
            slot.pid, slot.state = pid, "ready"
        self._running = True
        self._thread = threading.Thread(target=self._loop, name="trunkplan-ray-dispatch", daemon=True)
        self._thread.start()
        self.head = head_address(self.address)
        if self.head is not None:
            self._head_stop.clear()
            threading.Thread(target=self._watch_head, name="trunkplan-ray-head", daemon=True).start()

    def _watch_head(self) -> None:
        """Probe the head's port every HEAD_PROBE_S: while it does not answer, plans are refused at
        once and the health says ``recovering`` (the actors' calls would fail after seconds each),
        and the log says what Ray then does to this process."""
        host, _, port = self.head.rpartition(":")
        misses = 0
        while not self._head_stop.wait(HEAD_PROBE_S):
            try:
                socket.create_connection((host.strip("[]"), int(port)), timeout=PROBE_CONNECT_S).close()
                misses = 0
            except OSError:
                misses += 1
            up = misses < HEAD_MISSES  # one missed probe (a busy machine) is not a lost head
            if not up and self.head_lost_at is None:
                self.head_lost_at = time.monotonic()
                log.error("the Ray head at %s does not answer: plans are refused until it does; Ray ends this "
                          "process if it stays away for 60 s (RAY_gcs_rpc_server_reconnect_timeout_s)", self.head)
            elif up and self.head_lost_at is not None:
                log.warning("the Ray head at %s answers again (after %.0f s)", self.head,
                            time.monotonic() - self.head_lost_at)
                self.head_lost_at = None

    def shutdown(self) -> None:
        self._head_stop.set()
        if self._thread is not None:
            self._events.put(("stop",))
            self._thread.join(30)
            self._thread = None
        self._kill_all()

    def status(self) -> dict:
        """What the service's health reports: running, recovering (no actor ready) or stopped; actors; plans pending."""
        ready = sum(1 for s in self._slots if s.state == "ready")
        lost = self.head_lost_at
        state = "stopped" if not self._running else ("running" if ready and lost is None else "recovering")
        out = {"state": state, "actors": len(self._slots), "ready": ready, "pending": self._pending,
               "capacity": self.capacity, **{k: self.stats[k] for k in ("retried", "timed_out", "lost", "replaced")}}
        if lost is not None:
            out["detail"] = f"the Ray head at {self.head} has not answered for {time.monotonic() - lost:.0f} s"
        return out

    def actor_info(self, timeout: float = 30.0) -> list[dict]:
        """Each actor's pid, node, plan count and cached scenes (slot order)."""
        import ray

        return ray.get([s.actor.info.remote() for s in self._slots], timeout=timeout)

    # ------------------------------------------------------------ submitting
    def submit(self, job: dict, timeout: float | None = None) -> Future:
        """Queue a plan; the future resolves to the result document or fails with a :class:`ClusterError`."""
        if not self._running:
            raise ClusterError("the Ray planner pool is not running", retry_after=self.retry_after)
        lost = self.head_lost_at
        if lost is not None:
            raise ClusterError(f"the Ray head at {self.head} has not answered for {time.monotonic() - lost:.0f} s; "
                               f"retry later", retry_after=self.retry_after)
        tl = float(job.get("time_limit") or (job.get("overrides") or {}).get("time_limit") or self.default_time_limit)
        bound = tl * max(1, int(job.get("attempts") or 1)) + self.grace_s
        key = scene_hash(job["scene"])
        now = time.monotonic()
        with self._lock:
            if self._pending >= self.capacity:
                self.stats["rejected"] += 1
                raise ClusterBusy(f"{self._pending} plans are running or queued on the cluster (capacity "
                                  f"{self.capacity}); retry later", retry_after=self.retry_after)
            self._pending += 1
            self.stats["submitted"] += 1
        fut: Future = Future()
        fut.add_done_callback(self._release)
        if timeout is not None:  # the caller's run bound (the service's: time limit plus its grace)
            bound = max(bound, float(timeout))
        # the wait for a free actor is the queue's own (it was what the run bound left: 1 s)
        wait = self.max_wait_s
        self._events.put(("job", _Job(job, key, fut, now + wait, wait, bound)))
        return fut

    async def run(self, job: dict, timeout: float | None = None) -> dict:
        """``await`` form of :meth:`submit` (for the service's event loop)."""
        fut = self.submit(job, timeout)
        try:
            return await asyncio.wrap_future(fut)
        except asyncio.CancelledError:
            fut.cancel()  # a job still queued is dropped; a running one finishes on its actor
            raise

    def _release(self, _fut: Future) -> None:
        with self._lock:
            self._pending -= 1

    # ------------------------------------------------------------ the dispatcher thread
    def _spawn(self, slot: _Slot) -> None:
        from .replica import replica_class

        slot.generation += 1
        slot.state, slot.job, slot.ref, slot.pid = "starting", None, None, None
        slot.started_at = time.monotonic()
        slot.actor = replica_class().options(
            num_cpus=self.num_cpus, max_restarts=0, max_task_retries=0, max_concurrency=1,
            scheduling_strategy="SPREAD",
        ).remote(self.checkers)
        slot.ready_ref = slot.actor.ping.remote()
        gen = slot.generation
        slot.ready_ref.future().add_done_callback(lambda _f: self._events.put(("ready", slot.index, gen)))

    def _replace(self, slot: _Slot, why: str) -> None:
        import ray

        log.warning("planner actor %d replaced: %s", slot.index, why)
        self.stats["replaced"] += 1
        with contextlib.suppress(Exception):  # already gone
            ray.kill(slot.actor, no_restart=True)
        self._spawn(slot)

    def _kill_all(self) -> None:
        import ray

        for slot in self._slots:
            if slot.job is not None:
                self._fail(slot.job, PlanLost("the planner pool shut down", retry_after=self.retry_after))
            with contextlib.suppress(Exception):
                ray.kill(slot.actor, no_restart=True)
        while self._queue:
            self._fail(self._queue.popleft(), PlanLost("the planner pool shut down", retry_after=self.retry_after))
        self._running = False

    def _loop(self) -> None:
        while True:
            try:
                ev = self._events.get(timeout=self._next_wakeup())
            except queue_mod.Empty:
                ev = None
            if ev is not None:
                if ev[0] == "stop":
                    break
                try:
                    self._handle(ev)
                except Exception:  # never let the dispatcher die: it would hang every caller
                    log.exception("trunkplan ray dispatcher: %s", ev[0])
            self._check_deadlines()
            self._dispatch()
        self._running = False

    def _next_wakeup(self) -> float:
        now = time.monotonic()
        soonest = now + 0.5
        for s in self._slots:
            if s.job is not None and s.job.started is not None:
                soonest = min(soonest, s.job.started + s.job.bound)
        for j in self._queue:
            soonest = min(soonest, j.deadline)
        return max(0.0, soonest - now)

    @staticmethod
    def _fail(job: _Job, exc: Exception) -> None:
        fut = job.future
        if fut.done() or (not fut.running() and not fut.set_running_or_notify_cancel()):
            return  # finished or cancelled already
        fut.set_exception(exc)

    def _handle(self, ev: tuple) -> None:
        import ray
        from ray.exceptions import GetTimeoutError, RayActorError, RayTaskError

        kind = ev[0]
        if kind == "job":
            self._queue.append(ev[1])
            return
        slot = self._slots[ev[1]]
        if ev[2] != slot.generation:
            return  # an event of an actor already replaced
        if kind == "ready":
            try:
                slot.pid = ray.get(slot.ready_ref, timeout=0)
                slot.state = "ready"
            except Exception as exc:  # the replacement failed to start: try again
                self._replace(slot, f"did not start: {exc}")
            return
        # kind == "done"
        job, ref = slot.job, slot.ref
        if job is None or ref is not ev[3]:
            return
        slot.job, slot.ref = None, None
        try:
            result = ray.get(ref, timeout=0)
        except RayTaskError as exc:  # the planning code raised: not retried
            cause = exc.cause if getattr(exc, "cause", None) is not None else exc
            job.future.set_exception(PlanFailed(f"the planner raised {type(cause).__name__}: {cause}"))
            return
        except (RayActorError, GetTimeoutError, ray.exceptions.RayError) as exc:
            self._replace(slot, f"died mid-plan: {type(exc).__name__}")
            if job.retries > 0:
                job.retries -= 1
                job.tried.add(slot.index)
                job.started = None
                job.deadline = time.monotonic() + job.wait
                self.stats["retried"] += 1
                self._queue.appendleft(job)
            else:
                self.stats["lost"] += 1
                self._fail(job, PlanLost(
                    f"the planner actor died during the plan twice ({type(exc).__name__}); retry later",
                    retry_after=self.retry_after))
            return
        job.future.set_result(result)

    def _check_deadlines(self) -> None:
        now = time.monotonic()
        for slot in self._slots:
            job = slot.job
            if job is not None and job.started is not None and now > job.started + job.bound:
                self.stats["timed_out"] += 1
                slot.job, slot.ref = None, None
                self._fail(job, PlanTimedOut(
                    f"the plan did not finish within {job.bound:.1f} s (time limit plus {self.grace_s:g} s grace); "
                    "its planner actor was replaced"))
                self._replace(slot, "plan past its time bound")
        for job in [j for j in self._queue if now > j.deadline]:
            self._queue.remove(job)
            self.stats["lost"] += 1
            self._fail(job, PlanLost(f"no planner actor became free within {now - job.submitted:.1f} s; retry later",
                                     retry_after=self.retry_after))
        for slot in self._slots:
            if slot.state == "starting" and now > slot.started_at + self.start_timeout_s:
                self._replace(slot, f"did not start within {self.start_timeout_s:.0f} s")

    def _dispatch(self) -> None:
        idle = {s.index for s in self._slots if s.state == "ready" and s.job is None}
        if not idle:
            return
        for job in list(self._queue):
            if not idle:
                break
            if job.future.cancelled():
                self._queue.remove(job)
                continue
            order = [i for i in rendezvous_order(job.key, len(self._slots)) if i in idle]
            if not order:
                continue
            fresh = [i for i in order if i not in job.tried]  # a retry prefers another slot's actor
            index = (fresh or order)[0]
            self._queue.remove(job)
            if job.started is None and not job.future.running() and not job.future.set_running_or_notify_cancel():
                continue  # cancelled while queued
            idle.discard(index)
            self._start(self._slots[index], job)

    def _start(self, slot: _Slot, job: _Job) -> None:
        job.started = time.monotonic()
        slot.job = job
        slot.ref = ref = slot.actor.plan.remote(job.doc)
        gen = slot.generation
        ref.future().add_done_callback(lambda _f: self._events.put(("done", slot.index, gen, ref)))
