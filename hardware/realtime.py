"""Making a Python thread keep time: thread switch interval and SCHED_FIFO, both undone after use."""

from __future__ import annotations

import contextlib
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
