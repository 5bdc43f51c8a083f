"""Making a Python thread keep time: thread switch interval, SCHED_FIFO and short garbage
collections, each undone after use."""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import sys
import threading
from collections.abc import Callable, Sequence

log = logging.getLogger(__name__)

_switch_lock = threading.Lock()
_switch_users = 0
_switch_saved = 0.0


def lower_switch_interval(value: float | None) -> Callable[[], None]:
    """Lower the interpreter's thread switch interval while any execution runs; returns the undo."""
    global _switch_users, _switch_saved
    if value is None:
        return lambda: None
    with _switch_lock:
        if _switch_users == 0:
            _switch_saved = sys.getswitchinterval()
            sys.setswitchinterval(min(value, _switch_saved))
        _switch_users += 1

    def restore() -> None:
        global _switch_users
        with _switch_lock:
            _switch_users -= 1
            if _switch_users == 0:
                sys.setswitchinterval(_switch_saved)

    return restore


_gc_lock = threading.Lock()
_gc_users = 0
_gc_give_back = False


@contextlib.contextmanager
def short_collections():
    """While inside, the cyclic garbage collector scans only objects made since entering.

    A full collection of a long-running process's heap (~0.3 s for 3 million objects) holds the
    interpreter lock and would stall a streaming thread past the controller's watchdog, so the
    objects already there are frozen (``gc.freeze``). Nested and concurrent users share one
    freeze; when the last one leaves, the objects are given back to the collector unless the
    process had frozen objects itself before (the service after its warm-up keeps them frozen).
    """
    global _gc_users, _gc_give_back
    with _gc_lock:
        if _gc_users == 0:
            _gc_give_back = gc.get_freeze_count() == 0
            gc.collect(1)  # the young generations only: cheap, and not frozen as garbage
            gc.freeze()
        _gc_users += 1
    try:
        yield
    finally:
        with _gc_lock:
            _gc_users -= 1
            if _gc_users == 0 and _gc_give_back:
                gc.unfreeze()


_realtime_warned = False


@contextlib.contextmanager
def realtime_priority(priority: int | None, helpers: Sequence[int] = ()):
    """SCHED_FIFO for the calling thread while inside; yields whether it took effect.

    helpers : native thread ids that take the interpreter lock on the streaming thread's behalf
        (the controller's receiving thread). They get the same priority: a normal-priority thread
        preempted while holding the GIL would otherwise stall the real-time one (priority inversion).
    """
    if priority is None or not hasattr(os, "sched_setscheduler"):
        yield False
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # pid 0: this thread
        raised = []
        for tid in helpers:
            with contextlib.suppress(OSError):  # the thread may have ended
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
                raised.append(tid)
    except (OSError, ValueError) as exc:
        global _realtime_warned
        if not _realtime_warned:
            _realtime_warned = True
            log.warning("executor: no real-time priority (%s); streaming at normal priority", exc)
        yield False
        return
    try:
        yield True
    finally:
        for tid in [0, *raised]:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))


def make_thread_realtime(priority: int | None) -> bool:
    """SCHED_FIFO for the calling thread for the rest of its life, where allowed; True if it took."""
    if priority is None or not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, ValueError):
        return False
    return True
