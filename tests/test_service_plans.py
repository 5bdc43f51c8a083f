"""HTTP API end to end: plans in worker processes, setpoints, executions on the embedded
simulated controller (a real TCP server), SSE events, cancel, tokens, 409 and 503."""

import copy
import json
import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from fastapi.testclient import TestClient
from tests.test_service_basic import ROOT, assert_problem
from trunkplan import kinematics
from trunkplan.formats import load_robot, robot_hash, robot_to_mapping
from trunkplan.hardware.executor import Executor
from trunkplan.hardware.inprocess import InProcessController
from trunkplan.hardware.trajectory import trajectory_from_plan
from trunkplan.planner.scene import scene_from_mapping
from trunkplan.service.app import create_app
from trunkplan.service.catalog import Catalog
from trunkplan.service.settings import Settings

SCENE = {
    "format": "trunkplan-scene/1",
    "name": "ball",
    "robot": "octarm-vi",
    "obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.05, "position": [0.3, 0.0, 0.6]}],
}
# the embedded simulator starts straight with every section at mid-length
START = {"sections": [{"s": 0.375, "kappa": 0.0, "phi": 0.0}, {"s": 0.35, "kappa": 0.0, "phi": 0.0},
                      {"s": 0.33, "kappa": 0.0, "phi": 0.0}]}
GOAL_PLAN = {"scene": SCENE, "mode": "goal", "start": START, "goal": {"tip": [0.15, 0.0, 1.0], "tolerance": 0.002},
             "seed": 1, "time_limit": 5.0}
TOKEN = "s3cret-token-0123456"


def settings(**kw):
    import tempfile

    kw.setdefault("data_dir", tempfile.mkdtemp(prefix="trunkplan-test-"))
    return Settings(scenes_dir=ROOT / "scenes", pool_size=1, **kw)


@pytest.fixture(scope="module")
def client():
    with TestClient(create_app(settings(api_token=TOKEN))) as c:
        yield c


@pytest.fixture(scope="module")
def goal_plan(client):
    r = client.post("/v1/plans", json=GOAL_PLAN)
    assert r.status_code == 200, r.text
    return r.json()


AUTH = {"Authorization": f"Bearer {TOKEN}"}


def slowed(plan: dict, factor: float, new_id: str) -> dict:
    """The same path, ``factor`` times slower (a longer execution to interrupt or watch)."""
    doc = copy.deepcopy(plan)
    doc["id"] = new_id
    for w in doc["trajectory"]:
        w["t"] *= factor
    doc["metrics"]["duration"] = doc["trajectory"][-1]["t"]
    return doc


def test_goal_plan_result_is_design_json(goal_plan):
    assert set(goal_plan) == {"id", "status", "detail", "mode", "planner", "robot", "robot_hash", "scene", "links",
                              "trajectory", "metrics"}
    assert goal_plan["status"] == "SUCCESS" and goal_plan["mode"] == "goal"
    # self-contained: the full robot definition, its hash, and the inline scene's identity
    octarm = load_robot(ROOT / "scenes" / "robots" / "octarm-vi.yaml")
    assert goal_plan["robot"] == robot_to_mapping(octarm) and goal_plan["robot_hash"] == robot_hash(octarm)
    inline = scene_from_mapping(SCENE, ROOT / "scenes", robots_dir=ROOT / "scenes" / "robots")
    assert goal_plan["scene"] == {"name": "ball", "revision": 1, "hash": inline.hash}
    wp = goal_plan["trajectory"]
    assert wp[0]["t"] == 0.0 and all(b["t"] > a["t"] for a, b in zip(wp, wp[1:], strict=False))
    secs = [kinematics.Section(**s) for s in wp[-1]["sections"]]
    tip = kinematics.forward(secs, [0.03, 0.025, 0.02]).tip
    assert np.linalg.norm(tip - [0.15, 0.0, 1.0]) <= 0.002 + 1e-9
    assert set(goal_plan["metrics"]) == {"planning_time", "min_clearance", "path_length", "max_tip_error", "duration",
                                        "angle_error"}


def test_plan_is_stored_and_setpoints_stream(client, goal_plan):
    assert client.get(f"/v1/plans/{goal_plan['id']}").json() == goal_plan
    r = client.get(f"/v1/plans/{goal_plan['id']}/setpoints", params={"rate_hz": 50})
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/x-ndjson")
    rows = [json.loads(x) for x in r.text.strip().split("\n")]
    t = np.array([x["t"] for x in rows])
    assert np.allclose(np.diff(t)[:-1], 1 / 50) and 0 < np.diff(t)[-1] <= 1 / 50 + 1e-12  # ends on the goal
    assert t[-1] == pytest.approx(goal_plan["metrics"]["duration"], abs=1 / 50)
    assert np.array(rows[0]["lengths"]).shape == (3, 3)
    p = np.array([x["pressures_kpa"] for x in rows])
    assert p.min() >= 0 and p.max() <= 800
    assert_problem(client.get("/v1/plans/nope"), 404, "NOT_FOUND", "plan_id")
    assert_problem(client.get(f"/v1/plans/{goal_plan['id']}/setpoints", params={"rate_hz": 0}), 422,
                   "INVALID_REQUEST", "rate_hz")


def test_setpoints_route_serves_what_the_executor_streams(client, goal_plan):
    """One sampler: the route's rows are the executor's setpoints, and those are what went on the wire."""
    rate = 100.0
    r = client.get(f"/v1/plans/{goal_plan['id']}/setpoints", params={"rate_hz": rate})
    rows = [json.loads(x) for x in r.text.strip().split("\n")]
    route_t = np.array([x["t"] for x in rows])
    route_l, route_p = (np.array([x[k] for x in rows]) for k in ("lengths", "pressures_kpa"))

    sent = []

    class Recording(InProcessController):  # the real in-process backend, keeping what it was sent
        def send_setpoint(self, pressures):
            sent.append(np.array(pressures, dtype=float))
            return super().send_setpoint(pressures)

    robot = Catalog(ROOT / "scenes").robot(goal_plan["robot"]["name"])
    trajectory = trajectory_from_plan(goal_plan)
    with Recording(robot, start=trajectory.sections[0]) as ctl:
        executor = Executor(ctl)
        record = executor.execute(trajectory, rate)
    assert record.status == "SUCCEEDED", record.detail
    sp = executor.setpoints
    np.testing.assert_array_equal(sp.t, route_t)  # JSON floats round-trip exactly
    np.testing.assert_array_equal(sp.lengths, route_l)
    np.testing.assert_array_equal(sp.pressures, route_p)
    # every setpoint sent is one of the rows, in order (late periods skipped), the last row last
    i = 0
    for p in sent:
        while i < len(route_p) and not np.array_equal(route_p[i], p):
            i += 1
        assert i < len(route_p), "a setpoint was sent that the route does not serve"
    assert np.array_equal(sent[0], route_p[0]) and np.array_equal(sent[-1], route_p[-1])
    assert len(sent) >= len(route_p) - record.missed_deadlines


def test_planning_failures_are_problems_with_plan_status(client):
    body = {**GOAL_PLAN, "goal": {"tip": [0.0, 0.0, 2.5], "tolerance": 0.001}}
    p = assert_problem(client.post("/v1/plans", json=body), 422, "NO_IK_SOLUTION")
    assert p["plan_id"] and p["detail"]
    bad_start = {**GOAL_PLAN, "start": {"sections": [{"s": 0.9, "kappa": 0, "phi": 0}] * 3}}
    assert_problem(client.post("/v1/plans", json=bad_start), 422, "START_STATE_INVALID")


@pytest.mark.parametrize(
    "patch, code, field",
    [
        ({"scene": "no-such-scene"}, "NOT_FOUND", "scene"),
        ({"scene": "../etc/passwd"}, "INVALID_NAME", "scene"),
        ({"planner": "Dijkstra"}, "INVALID_REQUEST", "planner"),
        ({"time_limit": 1000}, "INVALID_REQUEST", "time_limit"),
        ({"mode": None}, "INVALID_REQUEST", "mode"),
        # the request's own query fields are INVALID_REQUEST, each at its field (a model check included)
        ({"start": {"sections": [{"s": 0.3, "kappa": 0, "phi": 0}]}}, "INVALID_REQUEST", "start.sections"),
        ({"mode": "follow"}, "INVALID_REQUEST", "goal"),  # a tip goal: follow takes a path
        ({"mode": "follow", "goal": {"path": [[0.1, 0, 1.0], [0.15, 0, 1.0]]}, "start": None}, "INVALID_REQUEST",
         "start"),
        ({"goal": {"tip": [0.15, 0.0]}}, "INVALID_REQUEST", "goal.tip"),
        ({"scene": {**SCENE, "obstacles": [{"name": "x", "shape": "blob", "position": [0, 0, 1]}]}},
         "INVALID_SCENE", None),
    ],
)
def test_bad_plan_requests(client, patch, code, field):
    body = {k: v for k, v in {**GOAL_PLAN, **patch}.items() if v is not None}
    status = 404 if code == "NOT_FOUND" else 422
    problem = assert_problem(client.post("/v1/plans", json=body), status, code, field)
    if field == "goal.tip":  # a point one number short is one problem of the point, not "tip[2] is missing"
        assert problem["detail"] == "request: goal.tip: expected 3 numbers, got 2"


def test_execution_needs_token(client, goal_plan):
    r = client.post("/v1/executions", json={"plan_id": goal_plan["id"]})
    assert_problem(r, 401, "UNAUTHORIZED")
    assert r.headers["www-authenticate"] == "Bearer"
    r = client.post("/v1/executions", json={"plan_id": goal_plan["id"]}, headers={"Authorization": "Bearer wrong"})
    assert_problem(r, 403, "FORBIDDEN")


def _events(client, eid):
    out = []
    with client.stream("GET", f"/v1/executions/{eid}/events") as ev:
        name = None
        for line in ev.iter_lines():
            if line.startswith("event: "):
                name = line[7:]
            elif line.startswith("data: "):
                out.append((name, json.loads(line[6:])))
    return out


def test_execution_end_to_end_with_events(client, goal_plan):
    r = client.post("/v1/executions", json={"plan_id": goal_plan["id"], "rate_hz": 100}, headers=AUTH)
    assert r.status_code == 202, r.text
    eid = r.json()["id"]
    # a second execution on the same controller while this one runs: 409
    busy = client.post("/v1/executions", json={"plan_id": goal_plan["id"]}, headers=AUTH)
    assert_problem(busy, 409, "CONTROLLER_BUSY")
    events = _events(client, eid)
    names = [n for n, _ in events]
    assert names[-1] == "final" and "progress" in names
    final = client.get(f"/v1/executions/{eid}").json()
    assert final["status"] == "SUCCEEDED" and final["code"] == "OK"
    # the goal setpoint repeats until the controller settles on it; late periods are skipped, never
    # replayed: every slot was sent or counted as missed (a loaded machine misses 20 % of them), and
    # a stream that stalled would still fail the floor
    record = next(d for n, d in events if n == "final")["record"]
    assert final["setpoints_planned"] > 100 and final["setpoints_sent"] > 0.5 * final["setpoints_planned"]
    assert record["setpoints_sent"] + record["missed_deadlines"] >= record["setpoints_planned"], record
    ctl = client.get("/v1/controller").json()
    assert ctl["connected"] and ctl["execution"] is None
    end = goal_plan["trajectory"][-1]["sections"]
    assert np.allclose([s["s"] for s in ctl["sections"]], [s["s"] for s in end], atol=5e-3)


def test_a_plan_too_long_to_sample_is_refused_before_anything_is_allocated(client, goal_plan):
    """A plan's duration has no bound of its own (a robot's speed limit may be tiny): sampled at the
    rate it would take the service's memory, so it is refused, naming rate_hz, and nothing moves."""
    from trunkplan.hardware.trajectory import MAX_SETPOINTS

    slow = copy.deepcopy(goal_plan)
    slow["id"] = "a-very-slow-plan"
    for wp in slow["trajectory"]:
        wp["t"] *= 1e5  # the same path, 1e5 times slower: within every speed limit
    slow["metrics"]["duration"] *= 1e5
    duration = slow["trajectory"][-1]["t"] - slow["trajectory"][0]["t"]
    assert duration * 100 > MAX_SETPOINTS
    before = client.get("/v1/executions").json()["items"]
    body = assert_problem(client.post("/v1/executions", json={"plan": slow, "rate_hz": 100}, headers=AUTH), 422,
                          "INVALID_REQUEST", "rate_hz")
    assert "setpoints at 100 Hz, over the limit of 1000000 for 9 actuators; lower the rate" in body["detail"]
    # refused before anything is stored: no execution, and not the posted plan either
    assert client.get("/v1/executions").json()["items"] == before
    assert client.get("/v1/plans/a-very-slow-plan").status_code == 404
    # a stored plan (as an older version of the service could have stored it): the same refusal, and
    # the setpoints route's
    st = client.app.state.store
    st.put_plan(request={"plan": "posted"}, result=slow, robot_hash=slow["robot_hash"], scene_hash=None,
                plan_id=slow["id"], client=None)
    body = assert_problem(client.post("/v1/executions", json={"plan_id": slow["id"], "rate_hz": 100}, headers=AUTH),
                          422, "INVALID_REQUEST", "rate_hz")
    assert "over the limit of 1000000" in body["detail"]
    assert client.get("/v1/executions").json()["items"] == before
    body = assert_problem(client.get("/v1/plans/a-very-slow-plan/setpoints", params={"rate_hz": 100}), 422,
                          "INVALID_REQUEST", "rate_hz")
    assert "setpoints at 100 Hz, over the limit of 1000000" in body["detail"]


def test_numbers_of_a_posted_plan_are_bounded(client, goal_plan):
    """Times of 1e308 once reached the setpoint count (an OverflowError, 500); every number of a
    plan document is bounded by its schema, and an id the document may have executes by id too."""
    before = client.get("/v1/executions").json()["items"]
    for where, value in ((("trajectory", 1, "t"), 1e308), (("trajectory", 0, "t"), -1.0),
                         (("trajectory", 0, "redundancy", "r1"), 1e300), (("links", 0), 1e300),
                         (("metrics", "duration"), 1e308)):
        bad = copy.deepcopy(goal_plan)
        bad["id"] = "out-of-bounds"
        node = bad
        for k in where[:-1]:
            node = node[k]
        node[where[-1]] = value
        body = assert_problem(client.post("/v1/executions", json={"plan": bad}, headers=AUTH), 422, "INVALID_PLAN")
        assert body["field"].startswith("plan." + ".".join(map(str, where[:1]))), body
        assert len(body["detail"]) < 300, body["detail"]
    assert client.get("/v1/executions").json()["items"] == before
    # a plan id of up to 64 characters (the document's and the database column's limit) is one
    # executions can name; a longer one is refused naming the field (it was a 500 on PostgreSQL)
    long_id = "L" * 64
    assert_problem(client.post("/v1/executions", json={"plan_id": long_id}, headers=AUTH), 404, "NOT_FOUND", "plan_id")
    assert client.get("/v1/executions", params={"plan_id": long_id}).status_code == 200
    too_long = {**copy.deepcopy(goal_plan), "id": "L" * 65}
    body = assert_problem(client.post("/v1/executions", json={"plan": too_long}, headers=AUTH), 422, "INVALID_PLAN")
    assert body["field"] == "plan.id", body


def test_budget_is_a_number_not_a_string_or_a_boolean(client):
    for budget in ("0.5", True):
        assert_problem(client.post("/v1/plans", json={"scene": "fig1-hold-tip", "query": "hold-tip-bend-section-2",
                                                      "budget": budget}), 422, "INVALID_REQUEST", "budget")


def test_a_rate_too_slow_for_the_controllers_watchdog_is_a_422_and_nothing_is_stored(client, goal_plan):
    """The embedded simulator's watchdog is 100 ms: 5 Hz would fault it at the first late setpoint."""
    before = client.get("/v1/executions").json()["items"]
    body = assert_problem(client.post("/v1/executions", json={"plan_id": goal_plan["id"], "rate_hz": 5},
                                      headers=AUTH), 422, "INVALID_REQUEST", "rate_hz")
    assert "watchdog is 100 ms: at least 20 Hz" in body["detail"], body
    assert client.get("/v1/executions").json()["items"] == before
    posted = {**goal_plan, "id": "posted-at-5-hz"}
    assert_problem(client.post("/v1/executions", json={"plan": posted, "rate_hz": 5}, headers=AUTH), 422,
                   "INVALID_REQUEST", "rate_hz")
    assert client.get("/v1/plans/posted-at-5-hz").status_code == 404
    assert client.get("/v1/executions").json()["items"] == before


def test_cancel_mid_stream(client):
    # plan back from where the last execution left the trunk: its posture is the new start
    here = client.get("/v1/controller").json()["sections"]
    body = {**GOAL_PLAN, "start": {"sections": here}, "goal": {"tip": [-0.15, 0.1, 0.95], "tolerance": 0.002}}
    plan = client.post("/v1/plans", json=body)
    assert plan.status_code == 200, plan.text
    eid = client.post("/v1/executions", json={"plan_id": plan.json()["id"]}, headers=AUTH).json()["id"]
    time.sleep(0.3)
    t0 = time.monotonic()
    r = client.post(f"/v1/executions/{eid}/cancel", headers=AUTH)
    assert r.status_code == 200
    assert r.json()["status"] == "CANCELED"
    assert time.monotonic() - t0 < 1.0
    assert _events(client, eid)[-1][0] == "final"
    assert_problem(client.get("/v1/executions/nope"), 404, "NOT_FOUND", "execution_id")


def test_overload_answers_503_with_retry_after():
    slow = {**GOAL_PLAN, "planner": "RRTstar", "time_limit": 1.5}
    with TestClient(create_app(settings(queue_size=0))) as c, ThreadPoolExecutor(6) as pool:
        codes = list(pool.map(lambda _: c.post("/v1/plans", json=slow), range(6)))
    statuses = sorted(r.status_code for r in codes)
    assert set(statuses) <= {200, 503}, statuses
    assert 503 in statuses and 200 in statuses
    busy = next(r for r in codes if r.status_code == 503)
    assert busy.headers["retry-after"] == "2"
    assert_problem(busy, 503, "SERVER_BUSY")


def test_named_query_from_the_current_posture(client):
    """Plan the shipped Fig. 1 query from wherever the controller is (start: "current")."""
    here = client.get("/v1/controller").json()["sections"]
    r = client.post("/v1/plans", json={"scene": "fig1-hold-tip", "query": "reach-past-the-ball", "start": "current",
                                       "seed": 3})
    assert r.status_code == 200, r.text
    first = r.json()["trajectory"][0]["sections"]
    assert np.allclose([[s["s"], s["kappa"]] for s in first], [[s["s"], s["kappa"]] for s in here], atol=1e-9)
    both = client.post("/v1/plans", json={"scene": "fig1-hold-tip", "query": "reach-past-the-ball", "mode": "goal"})
    assert_problem(both, 422, "INVALID_REQUEST", "query")
    assert_problem(client.post("/v1/plans", json={"scene": "fig1-hold-tip", "query": "nope"}), 404, "NOT_FOUND",
                   "query")


def test_unreachable_controller_serves_plans_and_answers_503_for_executions(goal_plan):
    with TestClient(create_app(settings(controller="tcp://127.0.0.1:9"))) as c:
        ctl = c.get("/v1/controller").json()
        assert ctl["connected"] is False and ctl["embedded"] is False
        plan = c.post("/v1/plans", json=GOAL_PLAN)
        assert plan.status_code == 200
        r = c.post("/v1/executions", json={"plan_id": plan.json()["id"]})
        body = assert_problem(r, 503, "CONTROLLER_UNAVAILABLE")
        assert "tcp://127.0.0.1:9" in body["detail"]
        assert r.headers["retry-after"]


def test_parallel_attempts_through_the_service(client):
    """attempts > 1 fork inside the (single-threaded, spawned) planning worker, never the server."""
    r = client.post("/v1/plans", json={"scene": "fig1-hold-tip", "query": "reach-past-the-ball", "attempts": 2,
                                       "seed": 4})
    assert r.status_code == 200, r.text
    assert "best of 2 " in r.json()["detail"]  # parallel attempts, or one after another on a busy machine
    r = client.post("/v1/plans", json={"scene": "fig1-hold-tip", "query": "reach-past-the-ball", "attempts": 8,
                                       "first": True, "seed": 4})
    assert r.status_code == 200, r.text
    assert "first success of 8 " in r.json()["detail"]
    # a worker keeps its attempts' children warm for its next plans (planner.attempts): at most one
    # a core, and once the stopped losers have reached their next deadline check, all idle (asleep
    # on their pipes), none running on
    t_end = time.monotonic() + 10
    while True:
        states = {}
        for pid in client.app.state.pool.pids():
            kids = []
            for task in os.listdir(f"/proc/{pid}/task"):
                with open(f"/proc/{pid}/task/{task}/children") as f:
                    kids += f.read().split()
            assert len(kids) <= os.cpu_count()
            for kid in kids:
                with open(f"/proc/{kid}/stat") as f:
                    states[kid] = f.read().rsplit(")", 1)[1].split()[0]
        if all(state == "S" for state in states.values()) or time.monotonic() > t_end:
            break
        time.sleep(0.05)
    assert all(state == "S" for state in states.values()), states


def test_a_full_disk_is_503_store_unavailable_and_nothing_is_stored(tmp_path):
    """SQLite's real "database or disk is full" (its file capped with max_page_count on every
    connection): POST /v1/plans is 503 STORE_UNAVAILABLE with Retry-After, no 500 and no stored
    plan; with room again, the same request is stored."""
    import sqlalchemy as sa

    with TestClient(create_app(settings(data_dir=str(tmp_path)))) as c:
        engine = c.app.state.store.engine
        with engine.connect() as conn:
            pages = conn.exec_driver_sql("PRAGMA page_count").scalar()

        def cap(dbapi, _record):
            dbapi.execute(f"PRAGMA max_page_count = {pages}")

        sa.event.listen(engine, "connect", cap)
        engine.dispose()  # new connections: capped at the size the file has now
        before = c.get("/v1/plans").json()["items"]
        try:
            r = c.post("/v1/plans", json=GOAL_PLAN)
            assert r.status_code == 503 and r.headers.get("retry-after"), r.text
            body = r.json()
            assert body["code"] == "STORE_UNAVAILABLE" and "disk is full" in body["detail"], body
            assert str(tmp_path) not in r.text
        finally:
            sa.event.remove(engine, "connect", cap)
            engine.dispose()
        assert c.get("/v1/plans").json()["items"] == before
        assert c.post("/v1/plans", json=GOAL_PLAN).status_code == 200


def test_an_executions_end_waits_for_its_log_while_the_disk_is_full(tmp_path):
    """The disk fills mid-execution (SQLite's real "database or disk is full"): the stream goes
    on, the API answers from the process, and the stored record stays RUNNING (a stored final
    status means a complete log). With room again the log is written, then the end: every
    setpoint sent is in the log, nothing lost."""
    import sqlalchemy as sa

    with TestClient(create_app(settings(api_token=TOKEN, data_dir=str(tmp_path)))) as c:
        st = c.app.state.store
        plan = c.post("/v1/plans", json=GOAL_PLAN).json()
        slow = slowed(plan, 3.0, "slow-" + plan["id"][:20])
        r = c.post("/v1/executions", json={"plan": slow}, headers=AUTH)
        assert r.status_code == 202, r.text
        eid = r.json()["id"]
        deadline = time.monotonic() + 30
        while c.get(f"/v1/executions/{eid}").json()["setpoints_sent"] < 20:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        engine = st.engine
        with engine.connect() as conn:
            pages = conn.exec_driver_sql("PRAGMA page_count").scalar()

        def cap(dbapi, _record):
            dbapi.execute(f"PRAGMA max_page_count = {pages}")

        sa.event.listen(engine, "connect", cap)
        engine.dispose()
        try:
            while c.get(f"/v1/executions/{eid}").json()["status"] == "RUNNING":
                assert time.monotonic() < deadline + 30
                time.sleep(0.1)
            done = c.get(f"/v1/executions/{eid}").json()
            assert done["status"] == "SUCCEEDED", done  # the stream did not stop for the database
            time.sleep(1.0)
            assert st.get_execution(eid).status == "RUNNING", "an end stored before its log"
        finally:
            sa.event.remove(engine, "connect", cap)
            engine.dispose()
        deadline = time.monotonic() + 40
        while st.get_execution(eid).status == "RUNNING":
            assert time.monotonic() < deadline, "the end was not stored once the disk had room"
            time.sleep(0.2)
        stored = st.get_execution(eid)
        assert stored.status == "SUCCEEDED"
        sent = [row for row in st.read_log(eid, kind="setpoint")]
        assert len(sent) == done["setpoints_sent"], (len(sent), done["setpoints_sent"])


def test_the_executions_list_shows_a_running_one_as_the_process_knows_it(client):
    """Mid-run, the stored record says RUNNING with nothing sent (the summary is stored at the
    end); the list shows this process's running execution as GET /v1/executions/{id} does."""
    here = client.get("/v1/controller").json()["sections"]  # from where earlier tests left the trunk
    r = client.post("/v1/plans", json={**GOAL_PLAN, "start": {"sections": here},
                                       "goal": {"tip": [0.1, -0.1, 0.98], "tolerance": 0.002}})
    assert r.status_code == 200, r.text
    slow = slowed(r.json(), 4.0, "listed-" + r.json()["id"][:20])
    r = client.post("/v1/executions", json={"plan": slow}, headers=AUTH)
    assert r.status_code == 202, r.text
    eid = r.json()["id"]
    try:
        deadline = time.monotonic() + 30
        while client.get(f"/v1/executions/{eid}").json()["setpoints_sent"] < 20:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        listed = next(e for e in client.get("/v1/executions").json()["items"] if e["id"] == eid)
        assert listed["status"] == "RUNNING" and listed["setpoints_sent"] >= 20, listed
        # a filter holds for what is shown: this run is RUNNING, not SUCCEEDED
        assert eid not in [e["id"] for e in client.get("/v1/executions?status=SUCCEEDED").json()["items"]]
        assert client.app.state.store.get_execution(eid).summary.get("setpoints_sent") is None  # the stored one
    finally:
        client.post(f"/v1/executions/{eid}/cancel", headers=AUTH)


def test_an_inline_scene_is_stored_with_the_query_planned_only(client):
    """Each inline query may carry thousands of path points: the stored request keeps the one
    planned (and says how many were left out), so a tokenless client cannot store megabytes a plan."""
    path = [[0.1 + 0.001 * i, 0.0, 0.9] for i in range(2000)]
    queries = [{"name": "hold", "mode": "goal", "start": START, "goal": {"tip": [0.15, 0.0, 1.0], "tolerance": 0.002}}]
    queries += [{"name": f"f{i}", "mode": "follow", "start": START, "goal": {"path": path}} for i in range(5)]
    r = client.post("/v1/plans", json={"scene": {**SCENE, "queries": queries}, "query": "hold", "seed": 1})
    assert r.status_code == 200, r.text[:500]
    stored = client.app.state.store.get_plan(r.json()["id"]).request
    assert [q["name"] for q in stored["scene"]["queries"]] == ["hold"] and stored["scene_queries_not_stored"] == 5
    assert stored["scene"]["obstacles"] == SCENE["obstacles"] and len(json.dumps(stored)) < 5000
    r = client.post("/v1/plans", json={"scene": {**SCENE, "queries": queries}, "query": "hold", "start": START})
    assert r.status_code == 200, r.text[:500]  # a named query with a start of the request's: the same one kept
    assert [q["name"] for q in client.app.state.store.get_plan(r.json()["id"]).request["scene"]["queries"]] == ["hold"]
    r = client.post("/v1/plans", json={**GOAL_PLAN, "scene": {**SCENE, "queries": queries}})  # mode + goal: none
    assert r.status_code == 200, r.text[:500]
    stored = client.app.state.store.get_plan(r.json()["id"]).request
    assert stored["scene"]["queries"] == [] and stored["scene_queries_not_stored"] == 6


def test_the_plans_list_filter_takes_plan_statuses_only(client):
    r = client.get("/v1/plans", params={"status": "BOGUS"})  # an empty list before, as if none had it
    assert r.status_code == 422 and r.json()["field"] == "status", r.text
    assert client.get("/v1/plans", params={"status": "SUCCESS"}).status_code == 200


def test_an_execution_retention_removed_is_gone_from_the_process_too(tmp_path):
    """The process that ran an execution kept serving it (GET 200, its events replayed) after
    retention had removed it from the store, where every other replica said 404."""
    with TestClient(create_app(settings(api_token=TOKEN, data_dir=str(tmp_path), execution_max_count=1,
                                        retention_sweep_s=0.2))) as c:
        st = c.app.state.store
        ids = []
        for _ in range(2):
            here = c.get("/v1/controller").json()["sections"]
            r = c.post("/v1/plans", json={**GOAL_PLAN, "start": {"sections": here},
                                          "goal": {"tip": [0.15 - 0.3 * len(ids), 0.0, 1.0], "tolerance": 0.002}})
            assert r.status_code == 200, r.text
            r = c.post("/v1/executions", json={"plan_id": r.json()["id"]}, headers=AUTH)
            assert r.status_code == 202, r.text
            ids.append(r.json()["id"])
            deadline = time.monotonic() + 30
            while c.get(f"/v1/executions/{ids[-1]}").json()["status"] in ("PENDING", "RUNNING"):
                assert time.monotonic() < deadline
                time.sleep(0.05)
        deadline = time.monotonic() + 20
        while True:  # the background sweep keeps the newest one
            try:
                st.get_execution(ids[0])
            except Exception:
                break
            assert time.monotonic() < deadline, "retention did not remove the older execution"
            time.sleep(0.1)
        assert c.get(f"/v1/executions/{ids[0]}").status_code == 404
        assert c.get(f"/v1/executions/{ids[1]}").status_code == 200
