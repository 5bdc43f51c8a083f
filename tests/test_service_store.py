"""The service on its store, with real `trunkplan serve` processes: what was planned, executed and
logged survives a restart, a kill -9 mid-execution leaves a FAILED/INTERRUPTED execution with its log,
and two processes sharing one PostgreSQL see the same plans while exactly one owns the controller."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request

import pytest
from tests._serve_helpers import Serve, controller_sim_process, free_port, ndjson, wait_status
from tests.test_service_plans import GOAL_PLAN, SCENE, START, TOKEN
from tests.test_service_plans import slowed as _slow

BALL_REQ = {"scene": "ball", "mode": "goal", "start": START, "goal": {"tip": [0.15, 0.0, 1.0], "tolerance": 0.002},
            "seed": 1, "time_limit": 5.0}




def test_plans_executions_logs_and_scene_revisions_survive_a_restart(tmp_path):
    data = str(tmp_path / "data")
    a = Serve("--data-dir", data).start()
    try:
        status, rev1 = a.request("PUT", "/v1/scenes/ball", SCENE)
        assert status == 201 and rev1["revision"] == 1
        moved = {**SCENE, "obstacles": [{**SCENE["obstacles"][0], "position": [0.3, 0.1, 0.6]}]}
        status, rev2 = a.request("PUT", "/v1/scenes/ball", moved)
        assert status == 200 and rev2["revision"] == 2 and rev2["hash"] != rev1["hash"]
        # planning by name uses the latest revision, and the plan records it
        status, plan = a.request("POST", "/v1/plans", BALL_REQ)
        assert status == 200, plan
        assert plan["scene"] == {"name": "ball", "revision": 2, "hash": rev2["hash"]}
        status, ex = a.request("POST", "/v1/executions", {"plan_id": plan["id"], "rate_hz": 100})
        assert status == 202, ex
        done = wait_status(a, ex["id"], {"SUCCEEDED", "FAILED", "CANCELED"})
        # (on a starved machine the embedded simulator's watchdog can end it early: what was recorded
        # must survive all the same)
        _, log_before = a.get(f"/v1/executions/{ex['id']}/log")
        _, csv_before = a.get(f"/v1/executions/{ex['id']}/log?format=csv")
        _, listed = a.get("/v1/plans?scene=ball")
    finally:
        err = a.stop()
    assert "Traceback" not in err

    rows = ndjson(log_before)
    sent = [r for r in rows if r["kind"] == "setpoint"]
    fed = [r for r in rows if r["kind"] == "feedback"]
    # every setpoint sent is logged, in order, with its section parameters, lengths and pressures
    assert len(sent) == done["setpoints_sent"] > 0
    assert [r["seq"] for r in sent] == sorted(r["seq"] for r in sent)
    assert all(len(r["sections"]) == 3 and len(r["lengths"]) == 9 and len(r["pressures"]) == 9 for r in sent)
    assert all(len(r["sections"]) == 3 and len(r["lengths"]) == 9 for r in fed) and fed
    if done["status"] == "SUCCEEDED":
        assert len(sent) > 10 and len(fed) > 10
        # the record's worst error is over the feedback its streaming loop sampled (each period), the
        # log has every frame: the log's worst is the record's or above (they differed by 50 % in a run)
        logged = max(r["tracking_error"] for r in fed if r["tracking_error"] is not None)
        assert logged >= done["max_tracking_error"] - 1e-12 and done["max_tracking_error"] > 0, (logged, done)
    # the first setpoint is the plan's start posture
    assert sent[0]["sections"][0][0] == pytest.approx(START["sections"][0]["s"], abs=1e-6)
    assert listed["items"][0]["id"] == plan["id"] and listed["items"][0]["scene"]["revision"] == 2

    b = Serve("--data-dir", data).start()
    try:
        assert b.get(f"/v1/plans/{plan['id']}") == (200, plan)
        status, again = b.get(f"/v1/executions/{ex['id']}")
        assert status == 200 and (again["status"], again["code"]) == (done["status"], done["code"])
        assert again["setpoints_sent"] == done["setpoints_sent"]
        assert b.get(f"/v1/executions/{ex['id']}/log")[1] == log_before
        assert b.get(f"/v1/executions/{ex['id']}/log?format=csv")[1] == csv_before
        assert b.get("/v1/scenes/ball?revision=1")[1]["obstacles"][0]["position"] == [0.3, 0.0, 0.6]
        assert b.get("/v1/scenes/ball")[1]["obstacles"][0]["position"] == [0.3, 0.1, 0.6]
        _, revs = b.get("/v1/scenes/ball/revisions")
        assert [r["hash"] for r in revs] == [rev1["hash"], rev2["hash"]]
        _, page = b.get(f"/v1/executions?plan_id={plan['id']}")
        assert [e["id"] for e in page["items"]] == [ex["id"]] and page["next_cursor"] is None
    finally:
        b.stop()
    # the CLI reads the same log from the store, no service needed
    cli = subprocess.run([sys.executable, "-m", "trunkplan.cli", "executions", "log", ex["id"], "--data-dir", data],
                         capture_output=True, text=True, timeout=60)
    assert cli.returncode == 0, cli.stderr
    assert cli.stdout == log_before
    cli = subprocess.run([sys.executable, "-m", "trunkplan.cli", "executions", "log", ex["id"], "--format", "csv",
                          "--data-dir", data], capture_output=True, text=True, timeout=60)
    assert cli.stdout == csv_before and cli.stdout.startswith("kind,t,seq,s1,kappa1,phi1,")
    cli = subprocess.run([sys.executable, "-m", "trunkplan.cli", "executions", "list", "--data-dir", data],
                         capture_output=True, text=True, timeout=60)
    listed = [json.loads(line) for line in cli.stdout.splitlines()]
    assert [(e["id"], e["status"], e["plan_id"]) for e in listed] == [(ex["id"], done["status"], plan["id"])]
    cli = subprocess.run([sys.executable, "-m", "trunkplan.cli", "executions", "log", "nope", "--data-dir", data],
                         capture_output=True, text=True, timeout=60)
    assert cli.returncode == 2 and "nope" in cli.stderr and data not in cli.stderr


def test_kill_9_mid_execution_leaves_it_interrupted_with_its_log(tmp_path):
    data = str(tmp_path / "data")
    a = Serve("--data-dir", data).start()
    try:
        status, plan = a.request("POST", "/v1/plans", {**GOAL_PLAN})
        assert status == 200, plan
        slow = _slow(plan, 8.0, "slow-" + plan["id"][:20])
        assert slow["metrics"]["duration"] > 2.0
        status, ex = a.request("POST", "/v1/executions", {"plan": slow, "rate_hz": 100})
        assert status == 202, ex
        running = wait_status(a, ex["id"], {"RUNNING"}, timeout=10)
        time.sleep(1.0)
        now = a.get(f"/v1/executions/{ex['id']}")[1]
        assert now["status"] == "RUNNING", now   # (a stall of the embedded simulator on a starved machine ends it)
        killed_at = a.kill9()
    finally:
        a.stop()
    b = Serve("--data-dir", data).start()
    try:
        status, after = b.get(f"/v1/executions/{ex['id']}")
        assert status == 200
        assert (after["status"], after["code"]) == ("FAILED", "INTERRUPTED"), after
        _, page = b.get("/v1/executions?status=RUNNING")
        assert page["items"] == []
        rows = ndjson(b.get(f"/v1/executions/{ex['id']}/log")[1])
        t0 = running["streaming_started_at"] or after["streaming_started_at"]
        assert t0 is not None
        last = max(r["t"] for r in rows)
        crash = killed_at - t0
        # the log reaches at most 100 ms before the crash (the streaming origin is taken a little before
        # the first setpoint, so this bound is slightly stricter than the requirement)
        assert crash - 0.1 <= last <= crash + 0.05, (crash, last)
        assert sum(r["kind"] == "setpoint" for r in rows) > 50
        # the record says what the log shows: what was sent, and the worst tracking error measured
        assert after["setpoints_sent"] == sum(r["kind"] == "setpoint" for r in rows)
        errors = [r["tracking_error"] for r in rows if r.get("tracking_error") is not None]
        assert errors and after["max_tracking_error"] == pytest.approx(max(errors)) and max(errors) > 0
        # the plan of an execution stays stored
        assert b.get(f"/v1/plans/{slow['id']}")[0] == 200
    finally:
        b.stop()


@pytest.fixture(scope="module")
def pg():
    from trunkplan.store.testing import ThrowawayPostgres, unavailable_reason

    reason = unavailable_reason()
    if reason:
        pytest.skip(f"POSTGRESQL SERVICE TESTS SKIPPED: {reason}")
    with ThrowawayPostgres() as cluster:
        yield cluster


def test_two_serve_processes_share_postgresql_and_one_owns_the_controller(pg, tmp_path):
    url = pg.create_database()
    # an outdated (here: empty) schema: serve refuses to start and says the command
    port = free_port()
    refused = subprocess.run([sys.executable, "-m", "trunkplan.cli", "serve", "--port", str(port), "--database-url",
                              url], capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2
    assert "trunkplan db upgrade --database-url" in refused.stderr and pg.password not in refused.stderr
    up = subprocess.run([sys.executable, "-m", "trunkplan.cli", "db", "upgrade", "--database-url", url],
                        capture_output=True, text=True, timeout=120)
    assert up.returncode == 0, up.stderr

    env = {"TRUNKPLAN_LEASE_TTL_S": "1.5", "TRUNKPLAN_API_TOKEN": TOKEN}  # (an external controller needs one)
    with controller_sim_process() as controller, \
            Serve("--database-url", url, "--controller", controller, env=env) as a, \
            Serve("--database-url", url, "--controller", controller, env=env) as b:
        _, ca = a.get("/v1/controller")
        _, cb = b.get("/v1/controller")
        assert ca["owned"] and ca["connected"] and not cb["owned"] and not cb["connected"]
        assert cb["owner"] == a.base
        # a plan made on one is visible from the other
        status, plan = a.request("POST", "/v1/plans", GOAL_PLAN)
        assert status == 200, plan
        assert b.get(f"/v1/plans/{plan['id']}") == (200, plan)
        assert b.get("/v1/plans")[1]["items"][0]["id"] == plan["id"]
        # a NUL in a cursor or in a body's string is 422 naming it: PostgreSQL refuses it in a string
        # (it was a 500 there)
        from trunkplan.store.base import encode_cursor

        for listing in ("plans", "executions"):
            status, body = b.get(f"/v1/{listing}?cursor=" + encode_cursor([1.0, "a\u0000b"], listing))
            assert (status, body["code"], body["field"]) == (422, "INVALID_REQUEST", "cursor"), body
        status, body = b.request("POST", "/v1/executions", {"plan_id": "a\u0000b"})
        assert (status, body["code"], body["field"]) == (422, "INVALID_REQUEST", "plan_id"), body
        # an execution posted to the other is refused with the owner's address
        status, body = b.request("POST", "/v1/executions", {"plan_id": plan["id"]})
        assert status == 409 and body["code"] == "CONTROLLER_OWNED_ELSEWHERE" and body["owner"] == a.base, body
        status, ex = a.request("POST", "/v1/executions", {"plan_id": plan["id"]})
        assert status == 202, ex
        # followed from the other process: its events come from the stored record
        events = []
        with urllib.request.urlopen(f"{b.base}/v1/executions/{ex['id']}/events", timeout=30) as stream:
            for raw in stream:
                line = raw.decode().strip()
                if line.startswith("event: "):
                    events.append(line[7:])
                if line.startswith("data: ") and events[-1] == "final":
                    final = json.loads(line[6:])
                    break
        assert events[0] == "status" and events[-1] == "final" and final["record"]["status"] == "SUCCEEDED", final
        done = wait_status(b, ex["id"], {"SUCCEEDED", "FAILED", "CANCELED"})
        assert done["status"] == "SUCCEEDED", done
        assert len(ndjson(b.get(f"/v1/executions/{ex['id']}/log")[1])) > done["setpoints_sent"]
        # the owner stops: the other takes the lease over and executes
        a.stop()
        deadline = time.monotonic() + 10
        while not b.get("/v1/controller")[1]["owned"]:
            assert time.monotonic() < deadline, "the lease was not taken over"
            time.sleep(0.2)
        back = _slow(plan, 1.0, "back-" + plan["id"][:20])   # the same path backwards, from where it ended
        end = plan["trajectory"][-1]["t"]
        back["trajectory"] = [{**w, "t": end - w["t"]} for w in reversed(plan["trajectory"])]
        status, ex2 = b.request("POST", "/v1/executions", {"plan": back})
        assert status == 202, ex2
        assert wait_status(b, ex2["id"], {"SUCCEEDED", "FAILED", "CANCELED"})["status"] == "SUCCEEDED"


def test_two_writers_plan_at_once_into_one_sqlite_store(tmp_path):
    """Two processes on one SQLite file (WAL, BEGIN IMMEDIATE): concurrent plans are all stored."""
    data = str(tmp_path / "data")
    a, b = Serve("--data-dir", data).start(), Serve("--data-dir", data).start()
    try:
        ids: list[str] = []

        def burst(s):
            for k in range(3):
                status, p = s.request("POST", "/v1/plans", {**GOAL_PLAN, "seed": k + 10 * (s is b)})
                assert status == 200, p
                ids.append(p["id"])

        threads = [threading.Thread(target=burst, args=(s,)) for s in (a, b)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        _, page = a.get("/v1/plans?limit=4")
        _, rest = a.get(f"/v1/plans?limit=4&cursor={page['next_cursor']}")
        assert sorted(p["id"] for p in page["items"] + rest["items"]) == sorted(ids) and rest["next_cursor"] is None
    finally:
        a.stop()
        b.stop()


def test_retention_expires_plans_with_410_but_keeps_executed_ones(tmp_path):
    from fastapi.testclient import TestClient
    from tests.test_service_plans import settings
    from trunkplan.service.app import create_app

    with TestClient(create_app(settings(data_dir=tmp_path, plan_max_count=1, retention_sweep_s=0))) as c:
        p1 = c.post("/v1/plans", json=GOAL_PLAN).json()
        ex = c.post("/v1/executions", json={"plan_id": p1["id"]}).json()
        p2 = c.post("/v1/plans", json={**GOAL_PLAN, "seed": 2}).json()
        p3 = c.post("/v1/plans", json={**GOAL_PLAN, "seed": 3}).json()
        assert c.app.state.store.wait_for_sweep(20)  # retention runs beside the requests, not in them
        r = c.get(f"/v1/plans/{p2['id']}")
        assert r.status_code == 410 and r.headers["content-type"].startswith("application/problem+json")
        body = r.json()
        assert body["code"] == "PLAN_EXPIRED" and body["field"] == "plan_id" and body["expired_at"] in body["detail"]
        assert c.get(f"/v1/plans/{p2['id']}/setpoints").status_code == 410
        assert c.post("/v1/executions", json={"plan_id": p2["id"]}).status_code == 410
        assert c.get(f"/v1/plans/{p1['id']}").status_code == 200      # an execution refers to it
        assert c.get(f"/v1/plans/{p3['id']}").status_code == 200      # the newest
        assert {p["id"] for p in c.get("/v1/plans").json()["items"]} == {p1["id"], p3["id"]}
        assert c.get("/v1/plans", params={"status": "NO_IK_SOLUTION"}).json()["items"] == []
        bad = c.get("/v1/plans", params={"cursor": "not-a-cursor"})
        assert bad.status_code == 422 and bad.json()["field"] == "cursor"
        c.post(f"/v1/executions/{ex['id']}/cancel")


def test_a_stop_signal_stops_the_trunk_first_even_while_a_client_follows_the_events(tmp_path):
    """SIGTERM to serve's process group (as systemd and `timeout` send it) while an execution
    streams and a client follows its events: the execution is CANCELED at once, naming the signal
    (the controller holds); the follower gets its final event and serve exits, long before the
    plan would have ended; no planning worker is replaced meanwhile; a restart reads CANCELED.
    (It ran to its end before, held open by the follower: the drain waited for the stream.)"""
    data = str(tmp_path / "data")
    a = Serve("--data-dir", data, env={"TRUNKPLAN_API_TOKEN": TOKEN}).start(new_session=True)
    try:
        status, plan = a.request("POST", "/v1/plans", GOAL_PLAN)
        assert status == 200, plan
        long = _slow(plan, 40.0, "long-" + plan["id"][:20])
        assert long["metrics"]["duration"] > 40
        status, ex = a.request("POST", "/v1/executions", {"plan": long})
        assert status == 202, ex
        final: dict = {}

        def follow() -> None:
            event = None
            with urllib.request.urlopen(f"{a.base}/v1/executions/{ex['id']}/events", timeout=90) as stream:
                for raw in stream:
                    line = raw.decode().strip()
                    if line.startswith("event: "):
                        event = line[7:]
                    elif line.startswith("data: ") and event == "final":
                        final.update(json.loads(line[6:]))
                        return

        follower = threading.Thread(target=follow, daemon=True)
        follower.start()
        deadline = time.monotonic() + 30
        while a.get(f"/v1/executions/{ex['id']}")[1].get("setpoints_sent", 0) < 20:
            assert time.monotonic() < deadline, "the execution did not stream"
            time.sleep(0.1)
        t0 = time.monotonic()
        os.killpg(a.proc.pid, signal.SIGTERM)
        follower.join(30)
        assert final, "the follower got no final event"
        record = final["record"]
        assert record["status"] == "CANCELED" and "the service is stopping: SIGTERM" in record["detail"], record
        _, err = a.proc.communicate(timeout=60)
        took = time.monotonic() - t0
        assert a.proc.returncode in (0, -signal.SIGTERM) and took < 25, (a.proc.returncode, took, err[-2000:])
        assert "replacing it" not in err, err[-2000:]
    finally:
        if a.proc.poll() is None:
            a.proc.kill()
            a.proc.wait(10)
    b = Serve("--data-dir", data).start()
    try:
        status, stored = b.get(f"/v1/executions/{ex['id']}")
        assert status == 200 and stored["status"] == "CANCELED" and "SIGTERM" in stored["detail"], stored
    finally:
        b.stop()


def test_an_owner_frozen_past_its_lease_lets_go_of_the_controller(tmp_path):
    """Two service processes share a store and a controller; the owner is paused (SIGSTOP) past
    its lease, and the other takes the lease over. When the first resumes, it closes its
    connection (the controller takes one client at a time) and does not reconnect; the new owner
    connects and executes. Before, the resumed process kept its link and heartbeat: the new owner
    was refused by the controller (BUSY) and the old one by the lease, and nothing could execute."""
    data = str(tmp_path / "data")
    env = {"TRUNKPLAN_LEASE_TTL_S": "1.5", "TRUNKPLAN_API_TOKEN": TOKEN, "TRUNKPLAN_WARM_UP": "0"}
    with controller_sim_process() as controller, \
            Serve("--data-dir", data, "--controller", controller, env=env) as a, \
            Serve("--data-dir", data, "--controller", controller, env=env) as b:
        assert a.get("/v1/controller")[1]["connected"] and not b.get("/v1/controller")[1]["owned"]
        status, plan = b.request("POST", "/v1/plans", GOAL_PLAN)
        assert status == 200, plan
        os.kill(a.proc.pid, signal.SIGSTOP)
        try:
            deadline = time.monotonic() + 15
            while not b.get("/v1/controller")[1]["owned"]:
                assert time.monotonic() < deadline, "the lease was not taken over"
                time.sleep(0.2)
            time.sleep(1.0)
        finally:
            os.kill(a.proc.pid, signal.SIGCONT)
        deadline = time.monotonic() + 20
        while not (b.get("/v1/controller")[1]["connected"] and not a.get("/v1/controller")[1]["connected"]):
            assert time.monotonic() < deadline, json.dumps([a.get("/v1/controller")[1], b.get("/v1/controller")[1]])
            time.sleep(0.2)
        status, ex = b.request("POST", "/v1/executions", {"plan_id": plan["id"]})
        assert status == 202, ex
        assert wait_status(b, ex["id"], {"SUCCEEDED", "FAILED", "CANCELED"})["status"] == "SUCCEEDED"
        status, body = a.request("POST", "/v1/executions", {"plan_id": plan["id"]})
        assert status == 409 and body["code"] == "CONTROLLER_OWNED_ELSEWHERE" and body["owner"] == b.base, body
        time.sleep(1.0)  # the old owner stays off the controller: no reconnect while it does not own it
        assert not a.get("/v1/controller")[1]["connected"] and b.get("/v1/controller")[1]["connected"]


def test_a_stop_signal_sends_a_live_client_its_final_message(tmp_path):
    """SIGTERM to serve during a live session: the client gets `final` (STOPPED, naming the
    signal) before the connection closes; it got a bare 1012 close before."""
    from websockets.sync.client import connect

    a = Serve("--data-dir", str(tmp_path / "data"), env={"TRUNKPLAN_API_TOKEN": TOKEN}).start()
    try:
        with connect(f"ws://127.0.0.1:{a.port}/v1/live", additional_headers={"Authorization": f"Bearer {TOKEN}"},
                     open_timeout=30) as ws:
            ws.send(json.dumps({"type": "start", "scene": "fig1-hold-tip", "query": "live-ball-crossing",
                                "scripted": True}))
            while json.loads(ws.recv(timeout=60))["type"] != "started":
                pass
            time.sleep(0.5)
            a.proc.send_signal(signal.SIGTERM)
            messages = []
            with contextlib.suppress(Exception):  # (the connection closes after the final message)
                while True:
                    messages.append(json.loads(ws.recv(timeout=20)))
        finals = [m for m in messages if m["type"] == "final"]
        assert finals, [m["type"] for m in messages]
        result = finals[0]["result"]
        assert result["status"] == "STOPPED" and result["detail"] == "stopped: the service is stopping: SIGTERM", result
        a.proc.wait(30)
    finally:
        if a.proc.poll() is None:
            a.proc.kill()
            a.proc.wait(10)
