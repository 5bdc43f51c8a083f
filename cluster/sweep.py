"""Sweeps on Ray: independent runs fanned out as Ray tasks, results back in submission order.

    results = fan_out(run_one, [(args...), ...], address="auto", progress=callback)

``fn`` must be a module-level function (Ray ships it by reference: the workers import the same
trunkplan). Ray keeps a task's worker process alive between tasks, so module-level caches in
``fn``'s module (a scene and its checker) stay warm across the runs a worker gets. At most
``in_flight`` tasks are outstanding (default: twice the cluster's CPUs) so that progress is
reported as runs finish and a huge sweep does not flood the scheduler. A task whose worker or
node dies is retried once by Ray (``max_retries=1``); a second loss, or an exception in ``fn``,
fails the sweep with that run's error.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

_TASK = None


def _call(fn, args):
    return fn(*args)


def _task():
    global _TASK
    if _TASK is None:
        import ray

        _TASK = ray.remote(_call)
    return _TASK


def connect(address: str | None) -> None:
    """``ray.init(address)`` once (token auth from ``RAY_AUTH_TOKEN_PATH`` / ``RAY_AUTH_TOKEN``)."""
    try:
        import ray
    except ImportError:
        raise RuntimeError("Ray is not installed: pip install 'trunkplan[ray]'") from None
    if not ray.is_initialized():
        ray.init(address=address, log_to_driver=False, logging_level="ERROR", namespace="trunkplan")


def fan_out(fn: Callable, items: Sequence[tuple], address: str | None = "auto", num_cpus: float = 1.0,
            in_flight: int | None = None, progress: Callable[[int, int], Any] | None = None,
            stats: dict | None = None) -> list:
    """``[fn(*args) for args in items]``, computed as Ray tasks; ``progress(done, total)`` after each run."""
    import ray

    connect(address)
    task = _task().options(num_cpus=num_cpus, max_retries=1, retry_exceptions=False)
    fn_ref = ray.put(fn)
    limit = in_flight or max(2, int(2 * ray.cluster_resources().get("CPU", 1) // num_cpus))
    results: list = [None] * len(items)
    pending: dict = {}
    nxt = done = 0
    t0 = time.perf_counter()
    while done < len(items):
        while nxt < len(items) and len(pending) < limit:
            pending[task.remote(fn_ref, tuple(items[nxt]))] = nxt
            nxt += 1
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            results[pending.pop(ref)] = ray.get(ref)
            done += 1
            if progress:
                progress(done, len(items))
    if stats is not None:
        stats.update({"runs": len(items), "wall_s": time.perf_counter() - t0, "in_flight": limit})
    return results
