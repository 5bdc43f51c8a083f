"""The attempt pool: forked children, results in order, errors and crashes reported, clean shutdown."""

from __future__ import annotations

import os
import time

import pytest
from trunkplan.planner.attempts import AttemptError, AttemptPool


def _pid_and_value(v):
    return os.getpid(), v * v


def _fail(msg):
    raise ValueError(msg)


def _die(code):
    os._exit(code)


def _interval(path, pause):
    t0 = time.monotonic()
    time.sleep(pause)
    with open(path, "a") as f:
        f.write(f"{os.getpid()} {t0} {time.monotonic()}\n")
    return True


def _sleep_forever(pidfile):
    tmp = f"{pidfile}.tmp"
    with open(tmp, "w") as f:
        f.write(str(os.getpid()))
    os.replace(tmp, pidfile)  # the pid file appears whole
    time.sleep(120)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie still answers kill(0); reaped children do not exist at all
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split()[2] != "Z"


def test_results_come_back_in_job_order_from_other_processes():
    with AttemptPool(2) as pool:
        out = pool.run(_pid_and_value, [(i,) for i in range(5)])
    assert [v for _, v in out] == [0, 1, 4, 9, 16]
    assert os.getpid() not in {pid for pid, _ in out}


def test_a_child_exception_is_raised_in_the_parent():
    with AttemptPool(2) as pool, pytest.raises(ValueError, match="bad seed 3"):
        pool.run(_fail, [("bad seed 3",)])


def test_a_child_that_dies_is_an_attempt_error_naming_its_exit_code():
    with AttemptPool(1) as pool, pytest.raises(AttemptError, match=r"attempt 1 ended without a result \(exit code 7\)"):
        pool.run(_die, [(7,)])


def test_at_most_workers_children_run_at_once(tmp_path):
    log = tmp_path / "intervals"
    with AttemptPool(1) as pool:
        assert pool.run(_interval, [(log, 0.2)] * 3) == [True] * 3
    spans = sorted(tuple(map(float, line.split()[1:])) for line in log.read_text().splitlines())
    assert len(spans) == 3
    for (_, end), (start, _) in zip(spans, spans[1:], strict=False):
        assert start >= end  # one after the other, never overlapping


def test_a_failing_attempt_stops_and_reaps_the_others(tmp_path):
    pidfile = tmp_path / "pid"
    pool = AttemptPool(2)
    t0 = time.monotonic()
    with pytest.raises(ValueError):
        pool.run(_interval_then_fail, [(pidfile,), (pidfile, True)])
    assert time.monotonic() - t0 < 30  # the sleeper was not waited for
    pid = int(pidfile.read_text())
    assert not _alive(pid)
    pool.close()
    with pytest.raises(RuntimeError, match="closed"):
        pool.run(_pid_and_value, [(1,)])


def _interval_then_fail(pidfile, fail=False):
    if not fail:
        _sleep_forever(pidfile)
    while not os.path.exists(pidfile):  # fail once the sleeper is surely running
        time.sleep(0.01)
    raise ValueError("attempt failed")


def _sleep_or_answer(pidfile, answer):
    if answer is None:
        _sleep_forever(pidfile)
    while not os.path.exists(pidfile):  # answer once the sleeper is surely running
        time.sleep(0.01)
    return answer


def _children() -> set[int]:
    """This process's children, from the kernel (not from the pool's own bookkeeping)."""
    out: set[int] = set()
    for task in os.listdir("/proc/self/task"):
        with open(f"/proc/self/task/{task}/children") as f:
            out |= {int(p) for p in f.read().split()}
    return out


def _not_running(pid: int, timeout: float = 10.0) -> bool:
    """True once ``pid`` is a zombie or gone (a SIGKILLed child takes a moment to die)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if not _alive(pid):
            return True
        time.sleep(0.01)
    return False


def test_first_wins_returns_at_once_kills_the_others_and_close_reaps_every_child(tmp_path):
    pidfile = tmp_path / "pid"
    before = _children()
    with AttemptPool(2) as pool:
        t0 = time.monotonic()
        out = pool.run(_sleep_or_answer, [(pidfile, None), (pidfile, "found")], until=lambda r: r == "found")
        assert time.monotonic() - t0 < 30  # the sleeper was not waited for
        assert out == [None, "found"] and pool.answered == [1] and pool.cpu[0] is None
        sleeper = int(pidfile.read_text())
        assert sleeper in pool.children and _not_running(sleeper)  # killed at once, reaped later
        # a result that does not satisfy ``until`` is kept and the run goes on; the pool stays usable,
        # and the next run reaped the first run's children
        assert pool.run(_pid_and_value, [(2,), (3,)], until=lambda r: r[1] == 9)[1][1] == 9
        assert sleeper not in _children()
        with pytest.raises(ChildProcessError):
            os.waitpid(sleeper, os.WNOHANG)  # reaped: no longer a child of this process
    assert _children() == before and not pool.children  # close reaped every child, none is left


def test_plan_with_attempts_leaves_no_child_behind():
    from _planner_common import octarm_scene, query
    from trunkplan.planner.plan import plan
    from trunkplan.planner.scene import TipGoal

    before = _children()
    for first in (True, False):  # its own pool, closed before plan returns
        res = plan(octarm_scene(), query("goal", TipGoal((0.3, 0.0, 0.9), 1e-3)), seed=4, attempts=2, first=first)
        assert res.success
        assert _children() == before


def test_a_frozen_collector_stays_frozen_and_an_unfrozen_one_is_given_back():
    import gc

    with AttemptPool(1) as pool:
        assert gc.get_freeze_count() == 0
        pool.run(_pid_and_value, [(1,)])
        assert gc.get_freeze_count() == 0  # frozen for the fork only
        gc.freeze()  # as the service's warm worker does
        try:
            frozen = gc.get_freeze_count()
            assert frozen > 0
            pool.run(_pid_and_value, [(1,)])
            assert gc.get_freeze_count() >= frozen - 100  # not unfrozen by the pool (a few were freed)
        finally:
            gc.unfreeze()


def _unpicklable():
    return lambda: None


def test_an_unpicklable_result_is_an_attempt_error():
    with AttemptPool(1) as pool, pytest.raises(AttemptError, match="unpicklable result"):
        pool.run(_unpicklable, [()])


def test_plan_first_returns_a_successful_attempt():
    from _planner_common import octarm_scene, query
    from trunkplan.planner.plan import plan
    from trunkplan.planner.scene import TipGoal

    res = plan(octarm_scene(), query("goal", TipGoal((0.3, 0.0, 0.9), 1e-3)), seed=4, attempts=2, first=True)
    assert res.status == "SUCCESS" and "first success of 2 parallel attempts" in res.detail


def _burn_or_sleep(seconds, burn):
    t_end = time.process_time() + seconds if burn else None
    if burn:
        while time.process_time() < t_end:
            pass
    else:
        time.sleep(seconds)
    return burn


def test_each_attempt_reports_its_own_cpu_time_not_the_parents():
    sum(range(3_000_000))  # CPU time of the parent before the fork: not an attempt's
    with AttemptPool(2) as pool:
        assert pool.run(_burn_or_sleep, [(0.3, True), (0.3, False)]) == [True, False]
        burned, slept = pool.cpu
    assert 0.3 <= burned < 1.0
    assert slept < 0.1
