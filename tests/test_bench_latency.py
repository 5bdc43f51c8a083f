"""The latency benchmark's machine check: two processes at once against one alone."""

from __future__ import annotations

import os

from trunkplan.benchmarks import latency


def test_two_cores_speed_pairs_this_process_with_a_child_that_it_reaps(monkeypatch):
    forks = []
    real_fork = os.fork

    def fork():
        pid = real_fork()
        if pid:
            forks.append(pid)
        return pid

    monkeypatch.setattr(os, "fork", fork)
    monkeypatch.setattr(latency, "_spin", lambda n=0, real=latency._spin: real(200_000))
    share = latency._two_cores_speed(rounds=3)
    assert len(forks) == 3  # one child a round
    for pid in forks:  # each was waited for: none is left, not even a zombie
        try:
            os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            continue
        raise AssertionError(f"child {pid} was not reaped")
    # the share of its speed alone each of two processes keeps: near 1 on two free cores, about
    # 0.5 when they share one; a child that died before sending its time would give 0
    assert 0.3 < share < 1.5
