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


def _goal_scene_and_query(seed=4):
    from _planner_common import octarm_scene, query
    from trunkplan.planner.scene import TipGoal

    return octarm_scene(), query("goal", TipGoal((0.3, 0.0, 0.9), 1e-3), seed=seed)


def test_plan_first_returns_a_successful_attempt_that_its_seed_repeats():
    from trunkplan.planner.plan import plan

    scene, q = _goal_scene_and_query()
    with AttemptPool(2, spare_cores_only=False) as pool:  # forked whatever the machine's load
        res = plan(scene, q, seed=4, attempts=2, first=True, pool=pool)
    assert res.status == "SUCCESS" and "first success of 2 parallel attempts, seed " in res.detail
    seed = int(res.detail.split("seed ")[-1].split(";")[0])
    assert seed in (4, 5)
    again = plan(scene, q, seed=seed)  # the same attempt, alone, in this process
    assert again.to_dict()["trajectory"] == res.to_dict()["trajectory"]


def test_without_a_seed_the_attempts_get_a_drawn_one_that_repeats_the_plan():
    import dataclasses

    from trunkplan.planner.plan import plan

    scene, q = _goal_scene_and_query()
    q = dataclasses.replace(q, seed=None)
    with AttemptPool(2, spare_cores_only=False) as pool:
        res = plan(scene, q, attempts=2, pool=pool)
        other = plan(scene, q, attempts=2, pool=pool)
    assert res.success and "best of 2 parallel attempts, seed " in res.detail
    seed = int(res.detail.split("seed ")[-1].split(";")[0])
    assert seed != int(other.detail.split("seed ")[-1].split(";")[0])  # drawn afresh each plan
    assert plan(scene, q, seed=seed).to_dict()["trajectory"] == res.to_dict()["trajectory"]


def test_with_no_spare_core_the_attempts_run_in_this_process_with_the_same_results():
    from trunkplan.planner.plan import plan

    scene, q = _goal_scene_and_query()
    before = _children()
    with AttemptPool(1) as one, AttemptPool(2, spare_cores_only=False) as two:
        first_here = plan(scene, q, seed=4, attempts=2, first=True, pool=one)
        assert not one.children and _children() == before  # nothing was forked
        assert "first success of 2 attempts, one after another (no spare core), seed 4;" in first_here.detail
        assert one.ran_in == ["here", None]  # what ran where (it said nothing, or an earlier run's)
        assert first_here.to_dict()["trajectory"] == plan(scene, q, seed=4).to_dict()["trajectory"]
        best_here = plan(scene, q, seed=4, attempts=2, pool=one)
        assert one.ran_in == ["here", "here"]
        best_forked = plan(scene, q, seed=4, attempts=2, pool=two)
    assert "best of 2 attempts, one after another" in best_here.detail
    assert best_here.to_dict()["trajectory"] == best_forked.to_dict()["trajectory"]


def _spin(seconds):
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        pass


def test_parallel_attempts_only_on_spare_cores():
    from trunkplan.planner.attempts import spare_cores

    cpus = len(os.sched_getaffinity(0))
    assert 1 <= spare_cores() <= cpus
    with AttemptPool(2) as pool, AttemptPool(2, spare_cores_only=False) as forced:
        spinners = []  # a busy loop on every core: one child each (a child forks no further)
        for _ in range(cpus):
            pid = os.fork()
            if pid == 0:
                try:
                    _spin(3.0)
                finally:
                    os._exit(0)
            spinners.append(pid)
        try:
            assert spare_cores() == 1 and pool.parallel_now(2) == 1
            assert forced.parallel_now(2) == min(2, forced.workers)
        finally:
            for pid in spinners:
                os.kill(pid, 9)
                os.waitpid(pid, 0)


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


def test_an_attempt_dies_with_its_parent_even_by_sigkill(tmp_path):
    import signal
    import subprocess
    import sys

    pidfile = tmp_path / "pid"
    code = (
        "import sys; sys.path.insert(0, sys.argv[2]); import test_planner_attempts as t\n"
        "from trunkplan.planner.attempts import AttemptPool\n"
        "AttemptPool(1).run(t._sleep_forever, [(sys.argv[1],)])\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(pidfile), os.path.dirname(__file__)])
    try:
        t_end = time.monotonic() + 60
        while not pidfile.exists():
            assert time.monotonic() < t_end and proc.poll() is None, "the attempt never started"
            time.sleep(0.02)
        attempt = int(pidfile.read_text())
        assert _alive(attempt)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert _not_running(attempt)  # killed with its parent, not left running as an orphan


def test_cli_first_wins_names_a_seed_that_repeats_the_plan(capsys):
    import json

    from trunkplan.cli import main

    assert main(["plan", "quad-curl", "--json", "--seed", "1", "--attempts", "2", "--first"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["status"] == "SUCCESS" and "first success of 2 " in doc["detail"]
    seed = int(doc["detail"].split("seed ")[-1].split(";")[0])
    assert seed in (1, 2)
    assert main(["plan", "quad-curl", "--json", "--seed", str(seed)]) == 0
    assert json.loads(capsys.readouterr().out)["trajectory"] == doc["trajectory"]


@pytest.mark.parametrize("attempts, pool_args", [(4, (1,)), (6, (2, False))], ids=["one after another", "forked"])
def test_attempts_share_the_plans_deadline_however_they_are_scheduled(attempts, pool_args, monkeypatch):
    from test_planner_deadlines import GRACE, SLACK, _long_goal_query, _long_trunk_scene
    from trunkplan.planner.checkers import checker_for
    from trunkplan.planner.pipeline import finish
    from trunkplan.planner.plan import plan

    # waypoints every 2 mm (10 000+): at 1 cm a fast machine finished an attempt within the bound
    # (2 145 waypoints), and a plan that succeeds shows nothing about the deadline (forked attempts
    # inherit the setting)
    monkeypatch.setattr(finish, "WAYPOINT_RESOLUTION", 0.002)
    scene = _long_trunk_scene()
    q = _long_goal_query(scene, 0.5)  # every attempt runs out of time
    checker_for(scene)  # the one-time build, out of the measurement
    with AttemptPool(*pool_args) as pool:  # one at a time / two at a time: never all at once
        t = time.perf_counter()
        res = plan(scene, q, seed=1, attempts=attempts, pool=pool)
        took = time.perf_counter() - t
    assert res.status == "TIMED_OUT", res.detail
    # one bound, not one an attempt (or a wave of attempts: 4 and 3 bounds). A loaded machine
    # stretches the bound itself: twice the bound still tells the two apart
    assert took < 2 * (q.time_limit + GRACE(q.time_limit)) + SLACK


# -- warm children, the stop flag, the attempt in this process ------------------------------------
class _Big:
    """An argument a warm child must inherit: it cannot be pickled (as a scene's fcl checker)."""

    def __init__(self, value):
        self.value = value

    def __reduce__(self):
        raise TypeError("only by fork")


def _pid_value_seed(big, seed):
    return os.getpid(), big.value, seed


def test_a_child_stays_warm_for_jobs_on_the_objects_it_inherited():
    big, other = _Big("scene"), _Big("another scene")
    with AttemptPool(1) as pool:
        (pid, value, seed), = pool.run(_pid_value_seed, [(big, 1)])
        assert (value, seed) == ("scene", 1) and pool.ran_in == ["new"] and pid != os.getpid()
        # the same inherited object, a new scalar: the same process, sent only the scalar
        assert pool.run(_pid_value_seed, [(big, 2)]) == [(pid, "scene", 2)] and pool.ran_in == ["warm"]
        # a small picklable argument in place of the inherited one is sent pickled
        assert pool.run(_pid_value_seed, [(_Small("query"), 3)]) == [(pid, "query", 3)]
        assert pool.ran_in == ["warm"]
        # an object it never inherited (and cannot be sent): a new child, the old one killed for its slot
        (pid2, value, _), = pool.run(_pid_value_seed, [(other, 4)])
        assert value == "another scene" and pool.ran_in == ["new"] and pid2 != pid
        assert _not_running(pid) and pool.children >= {pid2}
        # another function: not the warm child's either
        pool.run(_pid_and_value, [(3,)])
        assert pool.ran_in == ["new"]


class _Small:
    def __init__(self, value):
        self.value = value


def _poll_stop(pool, pidfile, answer, pause):
    """An attempt that polls the pool's stop flag, as the plan's deadline checks do."""
    if pidfile is not None:
        with open(f"{pidfile}.tmp", "w") as f:
            f.write(str(os.getpid()))
        os.replace(f"{pidfile}.tmp", pidfile)  # the pid file appears whole
    t_end = time.monotonic() + pause
    while time.monotonic() < t_end:
        if pool.stop.is_set():
            return ("stopped", os.getpid())
        time.sleep(0.002)
    return (answer, os.getpid())


def _won(r):
    return r[0] == "found"


def test_here_runs_the_first_job_in_this_process_and_a_stopped_child_stays_warm(tmp_path):
    pool = AttemptPool(2)
    try:
        pidfile = tmp_path / "child"
        t0 = time.monotonic()
        # this process finds it at once; the child (which would take 60 s) is stopped, not killed
        out = pool.run(_poll_stop, [(pool, None, "found", 0.0), (pool, str(pidfile), "found", 60.0)],
                       until=_won, here=True, stoppable=True)
        assert time.monotonic() - t0 < 30
        assert out == [("found", os.getpid()), None] and pool.ran_in == ["here", "new"] and pool.answered == [0]
        assert pool.stop.is_set()
        while not pidfile.exists():
            time.sleep(0.01)
        child = int(pidfile.read_text())
        # the next run drops its stopped answer and runs in it again, warm
        out = pool.run(_poll_stop, [(pool, None, "slow", 0.0), (pool, None, "next", 0.0)], until=_won, here=True,
                       stoppable=True)  # the same function and ``until``: the child fits
        assert out == [("slow", os.getpid()), ("next", child)] and pool.ran_in == ["here", "warm"]
        assert not pool.stop.is_set()
    finally:
        pool.close()
    assert _not_running(child)


def test_a_child_that_wins_stops_the_job_here_whose_result_is_dropped():
    with AttemptPool(2) as pool:
        out = pool.run(_poll_stop, [(pool, None, "found", 60.0), (pool, None, "found", 0.05)],
                       until=_won, here=True, stoppable=True)
        assert out[0] is None and out[1][0] == "found" and out[1][1] != os.getpid()
        assert pool.answered == [1] and pool.cpu[0] is None


def test_a_stopped_attempt_that_does_not_stop_is_killed_by_the_next_run(tmp_path, monkeypatch):
    from trunkplan.planner import attempts

    monkeypatch.setattr(attempts, "DRAIN_S", 0.2)
    pidfile = tmp_path / "pid"
    with AttemptPool(2) as pool:
        out = pool.run(_sleep_or_answer, [(pidfile, "found"), (pidfile, None)], until=lambda r: r == "found",
                       here=True, stoppable=True)  # the child sleeps and never looks at the flag
        assert out == ["found", None]
        sleeper = int(pidfile.read_text())
        assert _alive(sleeper)  # stopped (the flag), not killed
        t0 = time.monotonic()
        assert pool.run(_pid_and_value, [(2,)])[0][1] == 4
        assert time.monotonic() - t0 < 10 and _not_running(sleeper)
        assert sleeper not in pool.children  # killed and reaped


def test_plan_first_reuses_the_pools_warm_child_and_repeats_its_seed():
    from trunkplan.planner.plan import plan

    scene, q = _goal_scene_and_query()
    with AttemptPool(2, spare_cores_only=False) as pool:
        plan(scene, q, seed=4, attempts=2, first=True, pool=pool)
        assert pool.ran_in == ["here", "new"]
        child = pool.children
        res = plan(scene, q, seed=6, attempts=2, first=True, pool=pool)
        assert pool.ran_in == ["here", "warm"] and pool.children == child  # no fork on the second plan
    seed = int(res.detail.split("seed ")[-1].split(";")[0])
    assert res.success and seed in (6, 7)
    assert plan(scene, q, seed=seed).to_dict()["trajectory"] == res.to_dict()["trajectory"]


def test_a_stop_flag_ends_an_attempt_at_its_next_deadline_check():
    from trunkplan.planner.attempts import StopFlag
    from trunkplan.planner.pipeline import run_attempt

    scene, q = _goal_scene_and_query()
    stop = StopFlag()
    assert run_attempt(scene, q, 4, None, None, time.perf_counter(), stop=stop).success
    stop.set()
    t0 = time.perf_counter()
    res = run_attempt(scene, q, 4, None, None, t0, stop=stop)
    assert res.status == "TIMED_OUT" and "another attempt succeeded first" in res.detail


def test_an_idle_child_that_died_is_replaced_not_reused():
    import signal

    big = _Big("scene")
    with AttemptPool(1) as pool:
        (pid, _, _), = pool.run(_pid_value_seed, [(big, 1)])
        os.kill(pid, signal.SIGKILL)  # as the OOM killer would, while it is idle
        assert _not_running(pid)
        (pid2, value, seed), = pool.run(_pid_value_seed, [(big, 2)])
        assert (value, seed) == ("scene", 2) and pid2 != pid and pool.ran_in == ["new"]
        assert pid not in _children()  # reaped, not left a zombie


def _found_once_stopped(pool):
    while not pool.stop.is_set():
        time.sleep(0.002)
    return "found"


def _claim_and_die(pool):
    pool.stop.set()  # a win announced, and then no answer
    os._exit(3)


def test_a_win_that_never_arrives_returns_the_success_found_here():
    with AttemptPool(2) as pool, pytest.raises(AttemptError):  # nothing found here: the dead winner is an error
        pool.run(_claim_and_die, [(pool,)], until=lambda r: r == "found")
    with AttemptPool(2) as pool:
        out = pool.run(_found_or_claim, [(pool, True), (pool, False)], until=lambda r: r == "found", here=True,
                       stoppable=True)
        assert out == ["found", None] and pool.answered == [0]


def _found_or_claim(pool, here):
    return _found_once_stopped(pool) if here else _claim_and_die(pool)


def test_a_threaded_planner_runs_its_attempts_in_children_that_are_killed():
    import dataclasses

    from trunkplan.planner.plan import plan

    scene, q = _goal_scene_and_query()
    q = dataclasses.replace(q, planner="PRM", time_limit=5.0)
    with AttemptPool(2, spare_cores_only=False) as pool:
        res = plan(scene, q, seed=4, attempts=2, first=True, pool=pool)
        assert res.success and "here" not in pool.ran_in  # OMPL's PRM loop polls no stop flag


def test_a_path_clearance_search_stops_at_the_flag():
    import math

    import numpy as np
    from trunkplan import locations
    from trunkplan.planner.attempts import StopFlag
    from trunkplan.planner.checkers import checker_for
    from trunkplan.planner.plan import plan
    from trunkplan.planner.scene import load_scene

    scene = load_scene(locations.scene_file("mesh-obstacles"))  # its path clearance is one best-first search
    res = plan(scene, scene.query("over-the-rock"), seed=4).to_dict()
    assert res["status"] == "SUCCESS"
    S, K, P = (np.array([[sec[k] for sec in w["sections"]] for w in res["trajectory"]]) for k in ("s", "kappa", "phi"))
    checker, stop = checker_for(scene), StopFlag()
    assert checker.min_clearance(S, K, P, stop=stop) == pytest.approx(res["metrics"]["min_clearance"], abs=1e-12)
    stop.set()
    assert math.isnan(checker.min_clearance(S, K, P, stop=stop))  # abandoned, never a value


def test_the_service_worker_keeps_its_pool_and_its_next_plan_of_a_scene_runs_warm(monkeypatch):
    from _cluster_bodies import ref_of
    from trunkplan.service import jobs

    monkeypatch.setattr(jobs, "_pool", None)
    made = jobs._attempt_pool(AttemptPool)
    try:
        assert jobs._attempt_pool(AttemptPool) is made  # one pool for the worker's life
    finally:
        made.close()
    # the worker's entry point, as a planning worker calls it (here in this process), with a pool
    # that runs the attempts in parallel whatever the machine's load; the query's overrides make
    # a new query object each plan, sent pickled to the warm child
    pool = AttemptPool(2, spare_cores_only=False)
    monkeypatch.setattr(jobs, "_pool", pool)
    args = (ref_of("fig1-hold-tip"), None, "reach-past-the-ball", {"time_limit": 5.0, "first": True}, 4, 2, None)
    with pool:
        assert jobs.run_plan(*args)["status"] == "SUCCESS" and pool.ran_in == ["here", "new"]
        child = pool.children
        second = jobs.run_plan(*args)
        assert second["status"] == "SUCCESS" and "first success of 2 parallel attempts" in second["detail"]
        assert pool.ran_in == ["here", "warm"] and pool.children == child  # no fork for the second plan
