"""Pieces of the Ray backend that need no cluster: routing order, job mapping, the per-actor scene LRU."""

from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np
import pytest
from trunkplan import locations
from trunkplan.cluster.pool import plan_job, rendezvous_order, scene_hash
from trunkplan.cluster.replica import SceneCache, execute
from trunkplan.service.jobs import run_plan


def _ref(name: str) -> dict:
    scenes = locations.scenes_dir()
    return {"kind": "file", "path": str(scenes / f"{name}.yaml"), "robots_dir": str(locations.robots_dir(scenes))}


def test_rendezvous_order_is_a_stable_permutation_and_moves_few_keys():
    keys = [f"scene-{i}" for i in range(400)]
    for k in keys[:20]:
        assert sorted(rendezvous_order(k, 5)) == list(range(5))
        assert rendezvous_order(k, 5) == rendezvous_order(k, 5)
    homes4 = [rendezvous_order(k, 4)[0] for k in keys]
    homes5 = [rendezvous_order(k, 5)[0] for k in keys]
    moved = sum(a != b for a, b in zip(homes4, homes5, strict=True))
    assert moved == sum(h == 4 for h in homes5)  # adding an actor moves only the keys it now wins
    assert 40 < moved < 130  # about a fifth
    assert min(np.bincount(homes5, minlength=5)) > 40  # spread


def test_plan_job_takes_run_plan_arguments():
    params = list(inspect.signature(run_plan).parameters)
    assert list(inspect.signature(plan_job).parameters) == ["ref", *params[1:]]
    job = plan_job(_ref("error-cases"), None, "unreachable-tip", {"time_limit": 1.0}, 3, 1, None)
    assert job["query_name"] == "unreachable-tip" and job["overrides"] == {"time_limit": 1.0} and job["seed"] == 3


def test_scene_hash_is_the_file_content_hash(tmp_path):
    import hashlib
    import shutil

    ref = _ref("error-cases")
    assert scene_hash(ref) == hashlib.sha256(Path(ref["path"]).read_bytes()).hexdigest()
    copy = tmp_path / "copy.yaml"
    shutil.copy(ref["path"], copy)
    assert scene_hash({**ref, "path": str(copy)}) == scene_hash(ref)
    assert scene_hash({"kind": "inline", "digest": "abc", "data": {}}) == "abc"
    assert scene_hash({**ref, "hash": "rev-7"}) == "rev-7"


def test_scene_cache_is_lru_bounded_and_execute_matches_run_plan():
    cache = SceneCache(size=1)
    a, b = _ref("error-cases"), _ref("fig1-hold-tip")
    cache.get(a)
    cache.get(a)
    assert (cache.built, cache.hits) == (1, 1)
    cache.get(b)
    cache.get(a)  # a was dropped for b
    assert (cache.built, cache.hits) == (3, 1) and len(cache.scene_keys()) == 1
    args = (a, None, "start-in-collision", {"planner": "RRTConnect", "time_limit": 1.0}, None, 1, None)
    ours, theirs = execute(plan_job(*args), cache), run_plan(*args)
    assert ours["status"] == theirs["status"] == "START_STATE_IN_COLLISION"
    assert ours["detail"] == theirs["detail"]


def test_fan_out_without_ray_says_how_to_install(monkeypatch):
    import builtins

    from trunkplan.cluster import sweep

    real = builtins.__import__

    def no_ray(name, *args, **kw):
        if name == "ray":
            raise ImportError("no ray")
        return real(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(sweep.ClusterUnreachable, match=r"pip install 'trunkplan\[ray\]'"):  # one line, exit 2
        sweep.connect("auto")


def test_a_ray_failure_reaches_the_client_as_one_line_without_server_paths():
    from trunkplan.service.ray_pool import failure_detail

    remote = ("the planner raised RayTaskError: ray::PlannerReplica.plan() (pid=4242, ip=127.0.0.1)\n"
              "Traceback (most recent call last):\n"
              '  File "/srv/trunkplan/cluster/replica.py", line 90, in execute\n'
              "ValueError: boom")
    assert failure_detail(remote) == remote.splitlines()[0]  # the remote traceback stays in the log
    assert failure_detail("the planner raised InputError: /srv/scenes/x.yaml: obstacles[0].file: no triangles") == (
        "the planner raised InputError: x.yaml: obstacles[0].file: no triangles")
    assert len(failure_detail("x" * 5000)) == 500


def test_a_head_that_stops_answering_refuses_plans_at_once_and_says_so(monkeypatch, caplog):
    # the head killed: health said "running" for 60 s while every plan failed after seconds, and then
    # Ray ended the service with no word of trunkplan's. The pool probes the head's port.
    import logging
    import socket
    import threading
    import time

    from trunkplan.cluster import pool as cluster_pool

    monkeypatch.setattr(cluster_pool, "HEAD_PROBE_S", 0.1)
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen()
    port = listener.getsockname()[1]
    p = cluster_pool.RayPlanPool(address=f"127.0.0.1:{port}")
    p._running, p.head = True, f"127.0.0.1:{port}"  # as start() leaves it (no Ray here)
    watcher = threading.Thread(target=p._watch_head, daemon=True)
    with caplog.at_level(logging.WARNING, logger="trunkplan.cluster"):
        watcher.start()
        try:
            time.sleep(0.5)
            assert p.head_lost_at is None and "detail" not in p.status()
            listener.close()  # the head goes away
            deadline = time.monotonic() + 10
            while p.head_lost_at is None and time.monotonic() < deadline:
                time.sleep(0.05)
            status = p.status()
            assert status["state"] == "recovering" and status["detail"].startswith(f"the Ray head at 127.0.0.1:{port}")
            with pytest.raises(cluster_pool.ClusterError, match="has not answered for"):
                p.submit({"scene": _ref("fig1-hold-tip"), "time_limit": 1.0})
            # and the service's readiness says so (a balancer stops routing to it)
            from trunkplan.service.errors import Problem
            from trunkplan.service.ray_pool import RayPlanPool as ServicePool
            from trunkplan.service.routers.health import ready

            service_pool = ServicePool.__new__(ServicePool)
            service_pool.backend, service_pool.retry_after = p, 1
            with pytest.raises(Problem) as refused:
                ready(service_pool)
            assert refused.value.status == 503 and "has not answered" in refused.value.detail
            assert service_pool.health == "degraded"
            back = socket.socket()  # and comes back on the same port
            back.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            back.bind(("127.0.0.1", port))
            back.listen()
            deadline = time.monotonic() + 10
            while p.head_lost_at is not None and time.monotonic() < deadline:
                time.sleep(0.05)
            assert p.head_lost_at is None
            back.close()
        finally:
            p._head_stop.set()
            watcher.join(5)
    text = caplog.text
    assert "does not answer: plans are refused until it does" in text and "answers again" in text
