"""`trunkplan serve --planner ray` and the deployment's topology as real processes on loopback.

Inside the test cluster's private namespace: a throwaway PostgreSQL, two API replicas
(`serve --planner ray`, sharing the database), nginx with deploy/nginx.conf (only its three address
lines replaced, checked below) in front of them, and a
`serve --planner local` for comparison. Plans through the balancer equal the local service's in
HTTP status, plan status and validity (every posture re-checked with the planner's checker); a
planner actor SIGKILLed mid-plan is retried (200) or a clear 503, never a hang; a scene that fails to
build in the actor is the local service's 422 naming the field.
"""

from __future__ import annotations

import json
import shutil

import pytest
from _deploy_conf import NGINX_CONF, render_nginx_conf
from test_cluster_backend import _all_valid, _checker

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def topo(ray_cluster, tmp_path_factory):
    from trunkplan.store.testing import unavailable_reason

    if shutil.which("nginx") is None:
        pytest.skip("nginx is not installed (apt-get install nginx): the topology test SKIPPED")
    why = unavailable_reason()
    if why:
        pytest.skip(f"PostgreSQL is not available ({why}): the topology test SKIPPED")
    # not a Ray driver itself: the API replicas are the cluster's clients
    return ray_cluster.call("_cluster_bodies:service_topology", {"tmp": str(tmp_path_factory.mktemp("topo"))},
                            timeout=400, connect=False)


def test_health_names_the_planner_and_its_state(topo):
    ray_h, local_h = topo["health"]["a"]["planner"], topo["health"]["local"]["planner"]
    assert ray_h["kind"] == "ray" and ray_h["state"] == "running", topo["logs"]["a"]
    assert ray_h["actors"] == ray_h["ready"] == 1 and ray_h["address"] == "127.0.0.1:6379"
    assert local_h == {**local_h, "kind": "local", "state": "running", "workers": 1}


def test_plans_through_the_balancer_equal_the_local_service(topo):
    assert {r["code"] for r in topo["ray"]} == {200, 422}
    for (scene, query), local, ray in zip(topo["cases"], topo["local"], topo["ray"], strict=True):
        assert ray["code"] == local["code"], (scene, query, ray["body"])
        if local["code"] == 200:
            assert ray["body"]["status"] == local["body"]["status"] == "SUCCESS"
            checker = _checker(scene)
            assert _all_valid(checker, ray["body"]["trajectory"]) and _all_valid(checker, local["body"]["trajectory"])
            assert ray["body"]["metrics"]["path_length"] == pytest.approx(local["body"]["metrics"]["path_length"],
                                                                          rel=1e-9)
        else:  # the same failure status, as a problem document
            assert ray["body"]["code"] == local["body"]["code"] != "SUCCESS", (scene, query)
            assert ray["body"]["plan_id"]


def test_a_scene_that_fails_to_build_in_the_actor_is_the_local_services_422(topo):
    """An inline scene whose mesh file exists but is no mesh: through the balancer (a Ray replica, whose
    actor's InputError comes back as text and is re-parsed in the replica) the same 422 problem as the
    local service's, naming the field; no 500, no traceback, no server path."""
    ray, local = topo["unloadable"]["lb"], topo["unloadable"]["local"]
    assert ray["code"] == local["code"] == 422, ray
    assert ray["type"].startswith("application/problem+json")
    assert ray["body"] == local["body"]
    assert ray["body"]["code"] == "INVALID_SCENE" and ray["body"]["field"] == "scene.obstacles[0].file"
    assert ray["body"]["detail"].startswith("<inline scene>: obstacles[0].file: cannot load mesh 'fig1-hold-tip.yaml'")
    text = json.dumps(ray["body"])
    assert topo["scenes_dir"] not in text and "Traceback" not in text and 'File "' not in text


def test_the_balancer_runs_the_shipped_nginx_conf(topo):
    """Only the three address lines differ from deploy/nginx.conf (the rest is the shipped file)."""
    shipped = NGINX_CONF.read_text().splitlines()
    ran = topo["nginx_conf"].splitlines()
    assert topo["nginx_conf"] == render_nginx_conf("127.0.0.1:8101", "127.0.0.1:8102", "127.0.0.1:8100")
    changed = [(a.strip(), b.strip()) for a, b in zip(shipped, ran, strict=True) if a != b]
    tail = " max_fails=1 fail_timeout=10s;"
    assert changed == [(f"server api1:8000{tail}", f"server 127.0.0.1:8101{tail}"),
                       (f"server api2:8000{tail}", f"server 127.0.0.1:8102{tail}"),
                       ("listen 8080;", "listen 127.0.0.1:8100;")]


def test_the_balancer_spreads_requests_over_both_replicas(topo):
    assert set(topo["upstreams"]) == {"127.0.0.1:8101", "127.0.0.1:8102"}


def test_a_plan_made_through_one_replica_is_read_through_the_other_and_the_balancer(topo):
    reads = topo["reads"]
    assert topo["db_upgrade"] == 0
    assert reads == {"a": [200] * len(topo["cases"]), "b": [200] * len(topo["cases"]),
                     "lb": [200] * len(topo["cases"])}


def test_a_planner_actor_killed_mid_plan_is_retried_or_a_clear_503(topo):
    k = topo["killed"]
    assert k["pids"], "no planner actor was seen running the plan"
    assert not k["hung"] and k["elapsed"] < 60
    if k["code"] == 200:
        assert k["status"] == "SUCCESS"
        assert _all_valid(_checker("fig1-hold-tip"), k["trajectory"])
        assert topo["health_after"]["planner"]["retried"] == 1
    else:
        assert k["code"] == 503 and k["code_field"] == "PLANNER_UNAVAILABLE"
    assert topo["health_after"]["planner"]["replaced"] >= 1
    assert topo["health_after"]["planner"]["state"] == "running"


def test_plan_arguments_among_the_fields_work_on_ray_as_locally(topo):
    # `first` and `budget` are plan()'s arguments, not the query's: the actor passed them to the
    # query and answered 500 (TypeError); the local service answered 200
    ray, local = topo["extras"]["a"], topo["extras"]["local"]
    assert [r["code"] for r in ray] == [r["code"] for r in local] == [200, 200], (ray, local)
    assert [r["status"] for r in ray] == [r["status"] for r in local] == ["SUCCESS", "SUCCESS"]
    assert "first success of 2" in ray[0]["detail"]


def test_plans_beyond_the_actors_wait_in_the_queue(topo):
    # one actor, three plans of 1.5 s at once: the two queued ones waited 1 s, then 503 PLANNER_UNAVAILABLE
    assert [code for code, _, _ in topo["queued"]] == [200, 200, 200], topo["queued"]
    assert {status for _, status, _ in topo["queued"]} == {"SUCCESS"}


def test_serve_asking_for_more_actors_than_the_cluster_has_cpus_says_so(ray_cluster):
    out = ray_cluster.call("_cluster_bodies:serve_with_more_actors_than_cpus", {}, timeout=150, connect=False)
    lines = [ln for ln in out["stderr"].splitlines() if ln.strip()]
    assert out["code"] == 2 and "Traceback" not in out["stderr"] and "serving on" not in out["stderr"], out
    assert lines[-1] == ("trunkplan serve: --ray-actors: 3 planner actors need 3 CPUs; the cluster has 2: "
                         "ask for fewer or add nodes"), lines
    assert out["elapsed"] < 60


def test_a_sweep_with_no_free_cpu_says_so(topo):
    r = topo["sweep_no_cpu"]
    assert r["code"] == 2 and "Traceback" not in r["stderr"], r
    assert "a task needs 1 CPUs; 0 of the cluster's 2 are free" in r["stderr"], r["stderr"]
    assert r["elapsed"] < 90


def test_a_stop_signal_ends_serve_on_ray_as_on_the_local_planner(topo):
    # Ray's own SIGTERM handler made it exit 15; the local service ends as SIGTERM's (-15 here, 143 in a shell)
    assert topo["ended"]["ray"] == topo["ended"]["local"] == -15, topo["ended"]
