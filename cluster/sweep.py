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

import contextlib
import os
import re
import socket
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


#: a Ray address: HOST:PORT (a GCS) or ray://HOST:PORT (Ray Client); "auto" is taken as well
RAY_ADDRESS = re.compile(r"(ray://)?(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.-]+):[0-9]{1,5}")


class ClusterUnreachable(ConnectionError):
    """No Ray cluster at the address (a sentence naming it, no traceback)."""


#: How long connecting to a cluster may take [s]: a port where something else listens (an HTTP
#: server) kept ``ray.init`` retrying for minutes.
CONNECT_TIMEOUT_S = 45.0


def _init_within(timeout: float, **kwargs) -> None:
    """``ray.init(**kwargs)``, given up after ``timeout`` (TimeoutError): it runs in a thread of its
    own, left to end with the process when it does not return."""
    import threading

    import ray

    box: dict = {}

    def init() -> None:
        try:
            ray.init(**kwargs)
        except BaseException as exc:  # noqa: BLE001 — handed to the caller
            box["error"] = exc

    thread = threading.Thread(target=init, name="trunkplan-ray-init", daemon=True)
    thread.start()
    thread.join(timeout)
    if thread.is_alive():
        raise TimeoutError
    if "error" in box:
        raise box["error"]


def connect(address: str | None, option: str = "--ray") -> None:
    """``ray.init(address)`` once (token auth from ``RAY_AUTH_TOKEN_PATH`` / ``RAY_AUTH_TOKEN``).

    Raises :class:`ClusterUnreachable` naming ``option``: a malformed address, or one where nothing
    listens (in seconds, not after Ray's minutes of retries), or a cluster that refuses the driver.
    """
    try:
        import ray
    except ImportError:
        raise ClusterUnreachable("Ray is not installed: pip install 'trunkplan[ray]'") from None
    if ray.is_initialized():
        return
    target = os.environ.get("RAY_ADDRESS") if address in (None, "auto") else address
    if address in (None, "auto") and target:
        option = "RAY_ADDRESS"  # the address came from there: the message names where it was set
    if target and target != "auto":
        if not RAY_ADDRESS.fullmatch(target):
            raise ClusterUnreachable(f"{option}: {target[:40]!r} is not auto, HOST:PORT or ray://HOST:PORT")
        host, _, port = target.removeprefix("ray://").rpartition(":")
        if not 1 <= int(port) <= 65535:
            raise ClusterUnreachable(f"{option}: {target[:40]!r}: the port must be 1..65535")
        try:
            socket.create_connection((host.strip("[]"), int(port)), timeout=5).close()
        except (OSError, ValueError) as exc:
            raise ClusterUnreachable(f"cannot connect to the Ray cluster at {target} ({option}): "
                                     f"{getattr(exc, 'strerror', None) or exc}") from None
    try:
        _init_within(CONNECT_TIMEOUT_S, address=address, log_to_driver=False, logging_level="ERROR",
                     namespace="trunkplan")
    except TimeoutError:
        raise ClusterUnreachable(
            f"cannot connect to the Ray cluster at {target or address} ({option}): no answer as a Ray cluster within "
            f"{CONNECT_TIMEOUT_S:.0f} s (is it a Ray head's GCS port, HOST:6379, or a Ray Client's ray://HOST:10001?)"
        ) from None
    except Exception as exc:  # ConnectionError, auth failures: one line for the user
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        token = os.environ.get("RAY_AUTH_TOKEN_PATH", "").strip()
        hint = ""
        if "Failed to connect" in first or "auth" in first.lower():  # Ray says no more of a refused token
            hint = (f" (a cluster with token authentication refuses a client whose token is not its own: "
                    f"check that RAY_AUTH_TOKEN_PATH{'=' + token if token else ''} names the cluster's token file)")
        raise ClusterUnreachable(f"cannot connect to the Ray cluster at {target or address} ({option}): "
                                 f"{first}{hint}") from None


def fan_out(fn: Callable, items: Sequence[tuple], address: str | None = "auto", num_cpus: float = 1.0,
            in_flight: int | None = None, progress: Callable[[int, int], Any] | None = None,
            stats: dict | None = None) -> list:
    """``[fn(*args) for args in items]``, computed as Ray tasks; ``progress(done, total)`` after each run."""
    import ray

    connect(address)
    from .pool import capacity_problem

    problem = capacity_problem(None, num_cpus, task=True)  # none free (a service's actors hold them): it waited
    if problem:                                              # with no word, forever
        from .pool import head_address

        raise ClusterUnreachable(f"the Ray cluster at {head_address(address) or address}: {problem}")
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
            index = pending.pop(ref)
            try:
                results[index] = ray.get(ref)
            except ray.exceptions.RayTaskError as exc:
                # the task's own error (bad input: the same InputError as locally), raised as it was raised
                # there: not wrapped in the worker's traceback and paths; the tasks still queued are
                # canceled, and their errors are not printed by Ray as "unhandled"
                os.environ.setdefault("RAY_IGNORE_UNHANDLED_ERRORS", "1")
                for other in pending:
                    with contextlib.suppress(Exception):
                        ray.cancel(other, force=True)
                cause = getattr(exc, "cause", None)
                if isinstance(cause, Exception):
                    raise cause from None
                raise
            done += 1
            if progress:
                progress(done, len(items))
    if stats is not None:
        stats.update({"runs": len(items), "wall_s": time.perf_counter() - t0, "in_flight": limit})
    return results
