"""A large heap and a full garbage collection at a chosen moment: the stall a long-running process
can put on a streaming thread, for the executor's and the live session's tests."""

from __future__ import annotations

import gc
import threading
import time


def large_heap(objects: int = 3_000_000) -> tuple[list, float]:
    """A heap of ``objects`` small lists, and how long a full collection of it takes unfrozen [s]."""
    gc.disable()  # built without the collections its own growth would trigger (seconds in a large test process)
    try:
        heap = [[i] for i in range(objects)]
    finally:
        gc.enable()
    t = time.perf_counter()
    gc.collect()
    return heap, time.perf_counter() - t


def collect_after(delay: float) -> list[float]:
    """Start a thread that sleeps ``delay`` s, then runs a full collection; its duration [s] is
    appended to the returned list."""
    took: list[float] = []

    def collect() -> None:
        time.sleep(delay)
        t = time.perf_counter()
        gc.collect()
        took.append(time.perf_counter() - t)

    threading.Thread(target=collect, daemon=True).start()
    return took
