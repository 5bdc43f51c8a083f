"""A child process that must not outlive its parent (standard library only).

Used by the planner's forked attempts and the service's simulator process: Linux's
``PR_SET_PDEATHSIG`` has the kernel kill the child when its parent dies, even by SIGKILL.
"""

from __future__ import annotations

import functools
import os
import signal


@functools.cache
def libc_prctl():
    """libc's prctl (Linux), or None. Call it in the parent before a fork (ctypes is then loaded)."""
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


def die_with_parent(parent: int, prctl=None) -> None:
    """In a child of ``parent`` (its pid): be killed when the parent dies, even by SIGKILL; exit at
    once when it already has."""
    prctl = prctl if prctl is not None else libc_prctl()
    if prctl is not None:
        prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # it died before the call
        os._exit(1)
