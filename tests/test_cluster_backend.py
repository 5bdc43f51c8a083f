"""The Ray planner backend on a real two-node loopback cluster (token auth, private network namespace).

Plans through Ray equal the local path's in status and validity (every returned posture re-checked
with the planner's collision checker); actors killed mid-plan are retried or fail clearly and in
bounded time; a plan past its time bound is abandoned and its actor replaced; a full queue is a 503;
a scene that fails to build in the actor is the client's 422 naming the field, never a 500.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from _cluster_bodies import TIME_BUDGETED, part
from trunkplan import locations
from trunkplan.planner.collision import TrunkChecker
from trunkplan.planner.scene import load_scene

pytestmark = pytest.mark.slow


def _checker(scene_name: str):
    scene = load_scene(locations.scenes_dir() / f"{scene_name}.yaml")
    return TrunkChecker(scene.robot, scene.obstacles)


def _all_valid(checker, trajectory) -> bool:
    for w in trajectory:
        s, k, p = (np.array([sec[key] for sec in w["sections"]]) for key in ("s", "kappa", "phi"))
        if not checker.is_valid(s, k, p):
            return False
    return True


# two pools in one driver process (the test budget: one start-up, one connection, three actors started):
# two actors for routing, the local/Ray comparison and the actor kills; one actor for admission, the
# re-parse fallback and the time bound
BODIES = ["two_actor_pool", "one_actor_pool"]


@pytest.fixture(scope="module")
def backend(ray_cluster, tmp_path_factory):
    """Every body of this module in one driver process."""
    kwargs = {"one_actor_pool": {"tmp": str(tmp_path_factory.mktemp("reparse"))}}
    return ray_cluster.call("_cluster_bodies:many", {"bodies": [[b, kwargs.get(b, {})] for b in BODIES]},
                            timeout=600)


@pytest.fixture(scope="module")
def equal_run(backend):
    return part(backend, "plans_local_and_ray")


def test_ray_plans_equal_local_in_status_and_validity(equal_run):
    r = equal_run
    for (scene, query), local, first, again in zip(r["cases"], r["local"], r["ray"], r["ray_sequential"], strict=True):
        assert local["status"] == first["status"] == again["status"], (scene, query)
        if local["status"] == "SUCCESS":
            checker = _checker(scene)
            for res in (local, first, again):
                assert res["trajectory"]
                assert _all_valid(checker, res["trajectory"]), (scene, query)
            # same seed, same planner, same code: the same path on the cluster
            assert first["metrics"]["path_length"] == pytest.approx(local["metrics"]["path_length"], rel=1e-9)
            for res in (local, first, again):  # the goal is met
                assert res["metrics"]["max_tip_error"] < 1e-9, (scene, query)
            if (scene, query) in TIME_BUDGETED:
                continue
            def last(res):
                return [sec[k] for sec in res["trajectory"][-1]["sections"] for k in ("s", "kappa", "phi")]

            assert last(first) == pytest.approx(last(local), abs=1e-12)
        else:
            assert not first["trajectory"]
    assert {x["status"] for x in r["ray"]} >= {"SUCCESS", "START_STATE_IN_COLLISION", "NO_IK_SOLUTION"}


def test_actors_spread_over_both_nodes_and_keep_checkers_warm(equal_run):
    actors, before = equal_run["actors"], equal_run["actors_before"]
    assert len({a["node_id"] for a in actors}) == 2  # SPREAD: one actor on the head, one on the worker node
    assert [a["pid"] for a in actors] == [a["pid"] for a in before]  # the same warm actors throughout
    n_plans = 2 * len(equal_run["cases"])
    assert sum(a["plans"] for a in actors) - sum(a["plans"] for a in before) == n_plans
    scenes = {s for s, _ in equal_run["cases"]}  # the routing plans before were in two of these scenes
    for a in actors:  # a checker per scene and actor at most: the rest were cache hits
        assert a["checkers_built"] <= len(scenes)
        assert a["checkers_built"] + a["cache_hits"] == a["plans"]


def test_sequential_plans_go_to_the_scene_home_actor(backend):
    r = part(backend, "routing")
    homes, actors = r["homes"], r["actors"]
    per_actor = {i: [s for s in ("error-cases", "fig1-hold-tip") if homes[s] == i] for i in range(2)}
    for i, a in enumerate(actors):
        assert a["plans"] == 3 * len(per_actor[i])  # every plan of a scene on its home actor
        assert a["checkers_built"] == len(per_actor[i])  # each scene's checker built once


def test_full_queue_is_refused_with_retry_after(backend):
    r = part(backend, "admission")
    assert r["capacity"] == 2  # one actor + a queue of one
    assert r["third"]["retry_after"] == 3 and "capacity 2" in r["third"]["busy"]
    assert r["service"]["status"] == 503 and r["service"]["code"] == "SERVER_BUSY"
    assert r["service"]["headers"] == {"Retry-After": "3"}
    assert r["held"] == ["SUCCESS", "SUCCESS"]
    assert r["after"] == "NO_IK_SOLUTION" and r["pending_after"] == 0


def test_actor_killed_mid_plan_is_retried_then_fails_clearly(backend):
    r = part(backend, "killed_mid_plan")
    retried = r["retried"]
    assert retried["status"] == "SUCCESS" and retried["stats"]["retried"] == 1
    assert _all_valid(_checker("fig1-hold-tip"), retried["trajectory"])
    assert retried["elapsed"] < 2.0 + 2.0 + 10.0  # the kill, a second 2 s plan, slack for a loaded machine
    twice = r["twice"]
    assert isinstance(twice, dict), "a plan whose actors died twice must fail"
    assert "died during the plan twice" in twice["error"]
    assert twice["elapsed"] < 30.0  # never a hang
    assert twice["killed"][0]["pid"] != twice["killed"][1]["pid"]
    assert r["after"] == "NO_IK_SOLUTION"  # the replacements serve the next plan
    assert r["stats"]["replaced"] >= 3 and r["stats"]["lost"] == 1
    assert len({a["pid"] for a in r["actors"]}) == 2


def test_plan_past_its_time_bound_is_cancelled_and_its_actor_replaced(backend):
    r = part(backend, "time_bound")
    assert isinstance(r["result"], dict), "the plan should have been abandoned"
    assert "did not finish within 1.5 s" in r["result"]["error"]
    assert 1.5 <= r["result"]["elapsed"] < 4.0  # well before the planner's own 5 s
    assert r["pids"][0] != r["pids"][1]  # a new actor process
    assert r["after"] == "NO_IK_SOLUTION"
    assert r["stats"]["timed_out"] == 1 and r["stats"]["replaced"] == 1


def _no_server_path(http: dict, tmp: str) -> None:
    body = http["body"]
    text = json.dumps(body)
    assert tmp not in text and "/tmp/" not in text, body
    assert "Traceback" not in text and 'File "' not in text, body


def test_a_scene_that_fails_to_build_in_the_actor_is_a_422_naming_the_field(backend):
    """An inline or stored scene whose mesh exists but does not load: the actor's InputError comes back
    as text; the adapter's re-parse here raises it with its field, answered 422 INVALID_SCENE."""
    r = part(backend, "reparse_fallback")
    for kind, field, source in (("inline", "scene.obstacles[0].file", "<inline scene>"),
                                ("stored", "obstacles[0].file", "broken.yaml")):
        got = r[kind]
        assert got["raised"] == "InputError", (kind, got)
        assert got["field"] == "obstacles[0].file" and got["source"] == source
        http = got["http"]
        assert http["status"] == 422 and http["body"]["code"] == "INVALID_SCENE"
        assert http["body"]["field"] == field
        assert http["body"]["detail"] == f"{source}: obstacles[0].file: mesh 'meshes/garbage.stl' has no triangles"
        _no_server_path(http, r["tmp"])
    assert r["after"]["result"] == "SUCCESS" and r["pending_after"] == 0  # the actor plans on


def test_an_actor_input_error_the_reparse_does_not_reproduce_stays_its_problem(backend):
    """The actor's error says "raised InputError" but the scene re-parses cleanly here (the query was bad),
    or the ref is a file (never re-parsed): the PlanFailed surfaces as its 500 problem, without server paths."""
    r = part(backend, "reparse_fallback")
    query = r["query"]
    assert query["raised"] == "Problem", query
    assert query["http"]["status"] == 500 and query["http"]["body"]["code"] == "INTERNAL_ERROR"
    assert query["http"]["body"]["detail"] == ("the planner raised InputError: request: goal.tip: expected 3 "
                                               "numbers, got 2")
    file = r["file"]
    assert file["raised"] == "Problem", file
    assert file["http"]["status"] == 500 and file["http"]["body"]["code"] == "INTERNAL_ERROR"
    assert file["http"]["body"]["detail"] == ("the planner raised InputError: broken.yaml: obstacles[0].file: "
                                              "mesh 'meshes/garbage.stl' has no triangles")
    for got in (query, file):
        _no_server_path(got["http"], r["tmp"])
