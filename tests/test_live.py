"""Live mode: real-time runs against the simulated controller with a scripted obstacle.

Clearance and tip error are recomputed here from each run's ``log`` independently of the
engine: a new trunk checker per log row with the obstacles at their logged positions (no
``move_obstacle``), and forward kinematics for the tip.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect
from tests._stream_helpers import streaming as command_streaming
from trunkplan.formats import InputError
from trunkplan.hardware.controller import controller_from_url
from trunkplan.hardware.sim import SimulatorThread
from trunkplan.kinematics import Section, forward
from trunkplan.planner.collision import TrunkChecker
from trunkplan.planner.scene import load_scene, scene_from_mapping
from trunkplan.service.app import create_app
from trunkplan.service.live import LiveSession
from trunkplan.service.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
STRAIGHT = [{"s": 0.38, "kappa": 0.0, "phi": 0.0}, {"s": 0.35, "kappa": 0.0, "phi": 0.0},
            {"s": 0.33, "kappa": 0.0, "phi": 0.0}]


def recompute(scene, log):
    """(min clearance, tips (k, 3)) of a log, from scratch."""
    clear, tips = math.inf, []
    for row in log:
        obs = [dataclasses.replace(o, position=np.array(row["obstacles"][o.name], dtype=float))
               if o.name in row["obstacles"] else o for o in scene.obstacles]
        secs = [Section(x["s"], x["kappa"], x["phi"]) for x in row["sections"]]
        clear = min(clear, TrunkChecker(scene.robot, obs).check(secs).min_clearance)
        tips.append(forward(secs, scene.robot.dead_lengths).tip)
    return clear, np.array(tips)


def run(scene, query, speed=None):
    start = [[s.s, s.kappa, s.phi] for s in query.start]
    with SimulatorThread(scene.robot, start, realtime_priority=10) as sim, \
            controller_from_url(sim.url, scene.robot) as ctl:
        return LiveSession(scene, query, ctl, speed=speed).run()


def check_log_rate(doc):
    # the log records every 4th setpoint: 25 Hz at 100 Hz. A loaded 2-core machine misses periods
    # (one clean-clone run: 79 Hz of setpoints, a log at 19.8 Hz, during a full collection), which is
    # the grid skipping, not a stall; half the rate and no gap of 0.2 s are what a stalled streamer fails
    t = np.array([row["t"] for row in doc["log"]])
    assert len(t) > 20
    assert (len(t) - 1) / (t[-1] - t[0]) >= 12.5
    assert np.diff(t).max() < 0.2  # no long gap: the streamer kept going


def test_schema_names_fields():
    base = {"format": "trunkplan-scene/1", "name": "s", "robot": "octarm-vi",
            "obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.05, "position": [0.3, 0, 0.5]}]}

    def query(**kw):
        q = {"name": "q", "mode": "live", "hold": "tip", "start": {"sections": STRAIGHT},
             "moving": [{"obstacle": "ball", "waypoints": [[0, 0, 0.5]], "speed": 0.1}]}
        q.update(kw)
        return {**base, "queries": [{k: v for k, v in q.items() if v is not None}]}

    assert scene_from_mapping(query()).queries[0].moving[0].speed == 0.1
    cases = [
        (query(moving=[{"obstacle": "drone", "waypoints": [[0, 0, 1]], "speed": 0.1}]), "queries[0].moving[0].obstacle",
         "no obstacle 'drone'"),
        (query(moving=[{"obstacle": "ball", "waypoints": [[0, 0, 1]], "speed": 9.0}]), "queries[0].moving[0].speed",
         "less than or equal to 2"),
        (query(moving=[{"obstacle": "ball", "waypoints": [[0, float("nan"), 1]], "speed": 0.1}]),
         "queries[0].moving[0].waypoints[0][1]", "finite"),
        (query(moving=[{"obstacle": "ball", "waypoints": [], "speed": 0.1}]), "queries[0].moving[0].waypoints",
         "at least 1"),
        (query(goal={"tip": [0, 0, 1]}), "queries[0].goal", "not both"),
        (query(hold=None), "queries[0].hold", "not both or neither"),
        (query(start=None), "queries[0].start", "needs a start"),
        ({**base, "queries": [{"name": "q", "mode": "goal", "hold": "tip", "start": {"sections": STRAIGHT},
                               "goal": {"tip": [0, 0, 1]}}]}, "queries[0].hold", "only a live query"),
    ]
    for doc, field, text in cases:
        with pytest.raises(InputError) as err:
            scene_from_mapping(doc)
        assert err.value.field == field, (err.value.field, str(err.value))
        assert text in err.value.problem, err.value.problem


def test_planner_refuses_a_live_query():
    from trunkplan.planner.plan import plan

    scene = load_scene(ROOT / "scenes" / "fig1-hold-tip.yaml")
    with pytest.raises(InputError, match="live query runs against a controller"):
        plan(scene, scene.query("live-ball-crossing"))


def test_course_distances_are_exact():
    """The engine's segment–segment distances (numpy and compiled) against a dense sampling."""
    from trunkplan.planner.live import _course_clearance, _seg_seg_distance

    rng = np.random.default_rng(3)
    a0, a1 = rng.normal(size=(2, 40, 3))
    b0, b1 = rng.normal(size=(2, 3, 3))
    a1[:5] = a0[:5]  # points
    b1[1] = b0[1]
    a1[5:10] = a0[5:10] + 1e-3 * (b1[0] - b0[0])  # nearly parallel to course 0
    d = _seg_seg_distance(a0, a1, b0, b1)
    u = np.linspace(0.0, 1.0, 801)
    for i in range(40):
        for j in range(3):
            P = a0[i] + u[:, None] * (a1[i] - a0[i])
            Q = b0[j] + u[:, None] * (b1[j] - b0[j])
            brute = np.linalg.norm(P[:, None] - Q[None], axis=-1).min()
            assert brute - 5e-3 <= d[i, j] <= brute + 1e-12
    radius, r = rng.uniform(0, 0.1, (40, 1)), rng.uniform(0, 0.1, 3)
    out = np.empty(40)
    _course_clearance(a0[:, None], a1[:, None], radius, b0, b1, r, out)
    np.testing.assert_allclose(out, (d - radius - r).min(axis=1), atol=1e-12)


def test_hold_tip_while_a_ball_crosses_fig1():
    # 0.3 m/s, the fastest benchmark speed: the straight trunk must get section 2 out of the ball's
    # way within about 1 s of the ball turning towards it
    scene = load_scene(ROOT / "scenes" / "fig1-hold-tip.yaml")
    query = scene.query("live-ball-crossing")
    doc = run(scene, query, speed=0.3)
    assert doc["status"] == "SUCCEEDED", doc["detail"]
    check_log_rate(doc)
    clear, tips = recompute(scene, doc["log"])
    tip0 = forward(query.start, scene.robot.dead_lengths).tip
    err = np.linalg.norm(tips - tip0, axis=1).max()
    assert clear > 0.0
    assert err <= query.goal.tolerance
    assert doc["min_clearance"] == pytest.approx(clear, abs=1e-9)
    assert doc["max_tip_error"] == pytest.approx(err, abs=1e-9)
    # the ball really crossed where the start posture was: the trunk had to move
    crossing = dataclasses.replace(scene.obstacle("ball"), position=np.array([0.0, 0.09, 0.60]))
    assert TrunkChecker(scene.robot, [crossing]).check(query.start).in_collision
    ends = [forward([Section(x["s"], x["kappa"], x["phi"]) for x in row["sections"]],
                    scene.robot.dead_lengths).boundaries[0] for row in doc["log"]]
    assert np.linalg.norm(np.array(ends) - ends[0], axis=1).max() > 0.03
    assert doc["replans"] >= 20 and doc["reaction_latency_p99"] is not None


def test_no_safe_posture_holds_and_says_so():
    # a straight trunk with fixed links has no self-motion: nothing can get out of the way
    doc = {"format": "trunkplan-scene/1", "name": "stuck", "robot": "octarm-vi",
           "obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.06, "position": [0.4, 0.0, 0.5]}],
           "queries": [{"name": "q", "mode": "live", "links": "fixed", "hold": "tip", "start": {"sections": STRAIGHT},
                        "moving": [{"obstacle": "ball", "waypoints": [[-0.4, 0.0, 0.5]], "speed": 0.4}],
                        "time_limit": 6.0}]}
    scene = scene_from_mapping(doc)
    doc = run(scene, scene.queries[0])
    # the ball went through the held trunk, and the log shows it: the status says so first, and
    # the detail why (it held with no safe posture)
    clear, tips = recompute(scene, doc["log"])
    assert clear < 0
    assert doc["status"] == "COLLISION", doc["detail"]
    assert doc["detail"].startswith("the measured trunk touched an obstacle")
    assert "NO_SAFE_POSTURE: held" in doc["detail"] and "no safe posture" in doc["detail"] and doc["holds"] >= 1
    first = np.array([[x["s"], x["kappa"]] for x in doc["log"][0]["sections"]])
    still = max(np.abs(np.array([[x["s"], x["kappa"]] for x in row["sections"]]) - first).max() for row in doc["log"])
    assert still < 1e-3  # it held: no motion at all


def test_a_time_limit_says_what_had_not_ended():
    # the detail said "before the trunk settled" also when the obstacles' scripts had not ended
    doc = {"format": "trunkplan-scene/1", "name": "slow", "robot": "octarm-vi",
           "obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.05, "position": [1.0, 0.0, 0.5]}],
           "queries": [{"name": "q", "mode": "live", "links": "free", "hold": "tip", "start": {"sections": STRAIGHT},
                        "moving": [{"obstacle": "ball", "waypoints": [[1.0, 1.0, 0.5]], "speed": 0.1}],
                        "time_limit": 1.0}]}
    scene = scene_from_mapping(doc)
    doc = run(scene, scene.queries[0])
    assert doc["status"] == "TIME_LIMIT"
    assert doc["detail"] == "time limit 1 s reached before the obstacles' scripts ended (at 10 s)", doc["detail"]


def test_cli_json(capsys):
    env = {**os.environ, "PYTHONPATH": os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-m", "trunkplan.cli", "live", "duo-reach", "--query",
                          "live-ball-crossing", "--speed", "0.3", "--json"], capture_output=True, text=True,
                         env=env, timeout=60)
    doc = json.loads(out.stdout)
    assert out.returncode == (0 if doc["status"] == "SUCCEEDED" else 1)
    for key in ("status", "replans", "replan_rate_hz", "reaction_latency_p50", "reaction_latency_p99",
                "min_clearance", "max_tip_error", "log"):
        assert key in doc
    assert doc["status"] == "SUCCEEDED", doc["detail"]
    scene = load_scene(ROOT / "scenes" / "duo-reach.yaml")
    clear, tips = recompute(scene, doc["log"])
    tip0 = forward(scene.query("live-ball-crossing").start, scene.robot.dead_lengths).tip
    assert clear > 0 and np.linalg.norm(tips - tip0, axis=1).max() <= 0.005
    from trunkplan.cli import main

    assert main(["live", "fig1-hold-tip", "--query", "reach-past-the-ball"]) == 2
    err = capsys.readouterr().err
    assert "runs mode live" in err and "Traceback" not in err


@pytest.fixture
def scenes_dir(tmp_path):
    d = tmp_path / "scenes"
    shutil.copytree(ROOT / "scenes" / "robots", d / "robots")
    shutil.copy(ROOT / "scenes" / "fig1-hold-tip.yaml", d)
    return d


def _refused(c, headers=None, send=None) -> dict:
    """The error message a live socket answers with before it closes with 1008."""
    with c.websocket_connect("/v1/live", headers=headers or {}) as ws:
        if send is not None:
            send(ws)
        msg = ws.receive_json()
        with pytest.raises(WebSocketDisconnect) as err:
            ws.receive_json()
    assert err.value.code == 1008 and msg["type"] == "error", msg
    return msg


def test_websocket_token_required(scenes_dir, caplog):
    token = "s3cret-s3cret-s3cret"
    with TestClient(create_app(Settings(scenes_dir=scenes_dir, api_token=token))) as c:
        msg = _refused(c)  # an error message first, then close code 1008 (a real server could only 403 before)
        assert (msg["code"], msg["field"]) == ("UNAUTHORIZED", "Authorization")
        with c.websocket_connect("/v1/live", headers={"Authorization": f"Bearer {token}"}) as ws:  # resets the count
            ws.send_json({"type": "start", "scene": "fig1-hold-tip", "query": "reach-past-the-ball"})
            msg = ws.receive_json()
            assert msg["type"] == "error" and msg["field"] == "query" and "not live" in msg["detail"]
        for headers in ({"Authorization": "Bearer wrong"}, {"Authorization": "Basic abc"}, {}, {},
                        {"Authorization": f"Bearer {token}x"}):
            assert _refused(c, headers)["code"] in ("FORBIDDEN", "UNAUTHORIZED")
        assert sum("auth: WEBSOCKET /v1/live" in r.getMessage() for r in caplog.records) == 6  # each refusal logged
        # the fifth failure: the socket's refusals count for the back-off as the routes' do
        r = c.post("/v1/executions", json={"plan_id": "p"}, headers={"Authorization": f"Bearer {token}"})
        assert r.status_code == 429 and r.json()["code"] == "TOO_MANY_FAILURES"
        assert _refused(c, {"Authorization": f"Bearer {token}"})["code"] == "TOO_MANY_FAILURES"


def test_websocket_bad_first_messages_are_answered_and_closed(scenes_dir):
    start = {"type": "start", "scene": "fig1-hold-tip", "query": "live-ball-crossing"}
    bad = [
        (lambda ws: ws.send_bytes(b"\x00\x01"), "binary frame", None),
        (lambda ws: ws.send_text("hello"), "not JSON", None),
        (lambda ws: ws.send_text("[" * 30_000 + "]" * 30_000), "nested too deeply", None),
        (lambda ws: ws.send_text(json.dumps({**start, "scene": "x" * 70_000})), "at most", None),
        (lambda ws: ws.send_json([start]), "a JSON object", None),
        (lambda ws: ws.send_json({**start, "zzz": 1}), "not a field", "zzz"),
        (lambda ws: ws.send_json({**start, "scripted": "false"}), "true or false", "scripted"),
        (lambda ws: ws.send_json({**start, "scene": ["fig1-hold-tip"]}), "a string", "scene"),
    ]
    with TestClient(create_app(Settings(scenes_dir=scenes_dir))) as c:
        for send, words, field in bad:
            msg = _refused(c, send=send)
            assert msg["code"] == "INVALID_MESSAGE" and words in msg["detail"] and msg["field"] == field, msg
            assert len(msg["detail"]) <= 500
        with c.websocket_connect("/v1/live") as ws:  # nothing of it broke the route: a session starts
            ws.send_json(start)
            assert ws.receive_json()["type"] == "started"
            reports = (("[1, 2]", None),
                       (json.dumps({"type": "obstacle", "name": "ball", "position": [1e9, 0, 0]}), "position"),
                       (json.dumps({"type": "obstacle", "name": 5, "position": [0, 0, 0]}), "name"),
                       (json.dumps({"type": "obstacle", "name": "ball", "position": [0, 0, 1], "x": 1}), "x"))
            for m, field in reports:
                ws.send_text(m)  # a bad report is answered and skipped
                err = ws.receive_json()
                while err["type"] != "error":
                    err = ws.receive_json()
                assert err["code"] == "INVALID_MESSAGE" and err["field"] == field, err
            ws.send_bytes(b"\x00")
            err = ws.receive_json()
            while err["type"] != "error":
                err = ws.receive_json()
            assert "binary" in err["detail"]
            ws.send_json({"type": "stop"})
            final = ws.receive_json()
            while final["type"] != "final":
                final = ws.receive_json()


def test_websocket_a_stored_scene_whose_mesh_no_longer_loads_is_refused_and_frees_the_controller(scenes_dir):
    # the server checks the outline (no mesh opened), takes the controller, then builds the scene
    # off its event loop: a mesh that does not load is a 422 naming it, and the controller is free again
    import yaml

    (scenes_dir / "meshes").mkdir()
    shutil.copy(ROOT / "scenes" / "meshes" / "boulder.ply", scenes_dir / "meshes" / "rock.ply")
    doc = yaml.safe_load((scenes_dir / "fig1-hold-tip.yaml").read_text())
    doc["name"] = "with-a-mesh"
    doc["obstacles"].append({"name": "rock", "shape": "mesh", "file": "meshes/rock.ply", "position": [5.0, 5.0, 5.0]})
    import asyncio

    app = create_app(Settings(scenes_dir=scenes_dir))
    built_on_loop = []
    build = app.state.catalog.stored_scene

    def stored_scene(*a, **k):
        try:
            asyncio.get_running_loop()
            built_on_loop.append(True)
        except RuntimeError:
            built_on_loop.append(False)
        return build(*a, **k)

    app.state.catalog.stored_scene = stored_scene
    with TestClient(app) as c:
        r = c.put("/v1/scenes/with-a-mesh", json=doc)
        assert r.status_code == 201, r.text
        (scenes_dir / "meshes" / "rock.ply").write_bytes(b"ply\nthis is no longer a mesh\n")
        with c.websocket_connect("/v1/live") as ws:
            ws.send_json({"type": "start", "scene": "with-a-mesh", "query": "live-ball-crossing"})
            msg = ws.receive_json()
        assert msg["type"] == "error" and msg["code"] == "INVALID_SCENE", msg
        assert msg["field"].endswith("obstacles[2].file") and str(scenes_dir) not in msg["detail"], msg
        with c.websocket_connect("/v1/live") as ws:  # the controller was given back
            ws.send_json({"type": "start", "scene": "fig1-hold-tip", "query": "live-ball-crossing"})
            assert ws.receive_json()["type"] == "started"
            ws.send_json({"type": "stop"})
            final = ws.receive_json()
            while final["type"] != "final":
                final = ws.receive_json()
        r = final["result"]  # stopped; or, on a starved machine, failed past the watchdog (as below)
        assert r["status"] == "STOPPED" or (r["status"] == "FAILED" and "WATCHDOG" in r["detail"]), r["detail"]
    assert built_on_loop == [False, False]  # both sessions' scenes were built in a worker thread


def test_websocket_tracker_updates(scenes_dir):
    scene = load_scene(scenes_dir / "fig1-hold-tip.yaml")
    with TestClient(create_app(Settings(scenes_dir=scenes_dir))) as c, c.websocket_connect("/v1/live") as ws:
        ws.send_json({"type": "start", "scene": "fig1-hold-tip", "query": "live-ball-crossing", "time_limit": 20})
        started = ws.receive_json()
        assert started["type"] == "started" and "ball" in started["obstacles"]
        tip0 = np.array(started["tip"])
        ws.send_json({"type": "obstacle", "name": "nope", "position": [0, 0, 0]})
        ws.send_json({"type": "obstacle", "name": "ball", "position": [0, "x", 0]})
        # an integer too large for a float (JSON has no limit on digits) once ended the task that
        # reads the client's messages, silently: no stop was honoured after it
        ws.send_text('{"type": "obstacle", "name": "ball", "position": [1' + "0" * 400 + ', 0, 0]}')
        ws.send_json({"type": "obstacle", "name": "ball", "position": [float("nan"), 0, 0]})
        ws.send_json({"type": "obstacle", "name": "ball", "x" * 5000: 1})  # its name is echoed, cut
        stop = threading.Event()
        statuses, errors, sent = [], [], []

        def tracker():  # 30 Hz: the ball comes past the trunk at 0.15 m/s, 15 cm off its axis (the protocol
            # is under test here; avoidance is tested above)
            t0 = time.monotonic()
            while not stop.is_set():
                t = time.monotonic() - t0
                ws.send_json({"type": "obstacle", "name": "ball", "position": [0.45 - 0.15 * t, 0.15, 0.6]})
                sent.append(t)
                if t > 3.0:
                    ws.send_json({"type": "stop"})
                    return
                time.sleep(1 / 30)

        th = threading.Thread(target=tracker)
        th.start()
        while True:
            msg = ws.receive_json()
            if msg["type"] == "final":
                break
            (statuses if msg["type"] == "status" else errors).append(msg)
        stop.set()
        th.join()
    assert [e["field"] for e in errors] == ["name", "position", "position", "position", "x" * 39 + "…"], errors
    assert statuses and statuses[0]["state"] in ("RUNNING", "HOLDING")
    result = msg["result"]
    # On an oversubscribed machine the service's threads (event loop, embedded simulator) can starve
    # the streamer past the controller watchdog more often than the stream recovers (3 times): then
    # the session ends FAILED and says why; everything it logged must still be right.
    assert result["status"] == "STOPPED" or (result["status"] == "FAILED" and "WATCHDOG" in result["detail"]), \
        result["detail"]
    if result["status"] == "STOPPED":
        # every report arrives (as many as the tracker thread sent: a loaded machine sends fewer than
        # 30 a second); replans keep up with as many as the shared machine allows (the rate target,
        # >= 20 Hz, is measured by `trunkplan bench live`, not asserted here)
        assert result["obstacle_updates"] == len(sent) and len(sent) >= 20 and result["replans"] >= 15
    clear, tips = recompute(scene, result["log"])
    assert clear > 0
    assert np.linalg.norm(tips - tip0, axis=1).max() <= 0.005


def test_websocket_refuses_a_robot_of_the_same_name_with_other_numbers(scenes_dir):
    # the robot is its hash (README, "Files"): a scene whose inline robot is called octarm-vi but has
    # thinner tubes and looser limits must not plan for the trunk the controller drives
    import yaml

    robot = yaml.safe_load((scenes_dir / "robots" / "octarm-vi.yaml").read_text())
    robot["sections"][0]["radius"] = 0.04
    robot["sections"][0]["max_curvature"] = 7.0
    doc = yaml.safe_load((scenes_dir / "fig1-hold-tip.yaml").read_text())
    doc.update(name="impostor", robot=robot)
    (scenes_dir / "impostor.yaml").write_text(yaml.safe_dump(doc))
    with TestClient(create_app(Settings(scenes_dir=scenes_dir))) as c:
        msg = _refused(c, send=lambda ws: ws.send_json({"type": "start", "scene": "impostor",
                                                        "query": "live-ball-crossing", "scripted": True}))
        assert (msg["code"], msg["field"]) == ("ROBOT_MISMATCH", "scene"), msg
        assert "robot hash" in msg["detail"], msg["detail"]
        assert c.get("/v1/controller").json()["execution"] is None


def test_a_session_away_from_the_query_start_does_not_start():
    # from anywhere else the engine's first move (to the query's held tip) would be a transit no
    # check covers: `live --controller` against a trunk that is not at the start moved its tip 180 mm
    scene = load_scene(ROOT / "scenes" / "fig1-hold-tip.yaml")
    query = scene.query("live-ball-crossing")
    bent = [[s.s, 0.3, 0.0] for s in query.start]
    with SimulatorThread(scene.robot, bent, realtime_priority=10) as sim, \
            controller_from_url(sim.url, scene.robot) as ctl:
        doc = LiveSession(scene, query, ctl).run()
        received = sim.core.stats.setpoints_received
    assert doc["status"] == "START_STATE_MISMATCH", doc["detail"]
    assert "mm from the query's start" in doc["detail"] and doc["setpoints_sent"] == 0 and received == 0


def test_the_streamer_refuses_a_target_beyond_a_section_limit():
    from trunkplan.hardware.errors import LimitViolation
    from trunkplan.hardware.stream import Streamer

    scene = load_scene(ROOT / "scenes" / "fig1-hold-tip.yaml")
    start = np.array([[s.s, s.kappa, s.phi] for s in scene.query("live-ball-crossing").start])
    bent = start.copy()
    bent[0, 1] = scene.robot.sections[0].limits.kappa_max * 1.3  # its actuator lengths are in range
    with SimulatorThread(scene.robot, start.tolist(), realtime_priority=10) as sim, \
            controller_from_url(sim.url, scene.robot) as ctl:
        streamer = Streamer(ctl, 100.0)
        with pytest.raises(LimitViolation, match="section 1: kappa"):
            streamer.set_path(np.stack([start, bent]), 1)


def test_the_result_says_what_the_log_shows():
    # a result is SUCCEEDED only when its log meets the query: a tip that strayed from where it had
    # to be is TIP_TOLERANCE_VIOLATED, and a touch is COLLISION whatever ended the session
    from types import SimpleNamespace

    scene = load_scene(ROOT / "scenes" / "fig1-hold-tip.yaml")
    query = scene.query("live-ball-crossing")
    session = LiveSession(scene, query, SimpleNamespace(url="sim://"))
    start = [[x.s, x.kappa, x.phi] for x in query.start]
    moved = [row[:] for row in start]
    moved[2][1] = 0.4  # the tip section bends: the tip moves a few cm

    def row(t, sections, ball):
        return {"t": t, "sections": [dict(zip(("s", "kappa", "phi"), q, strict=True)) for q in sections],
                "obstacles": {"ball": ball}}

    def document(status, rows):
        streamer = SimpleNamespace(log=rows, first_sent={}, sent=0, missed=0, faults=[], refused=0, last_refusal=None)
        return session._document(status, "as it ended", streamer, [])

    far = [1.5, 1.5, 1.5]
    tip0 = forward(query.start, scene.robot.dead_lengths).tip
    strayed = np.linalg.norm(forward([Section(*q) for q in moved], scene.robot.dead_lengths).tip - tip0)
    assert strayed > 2 * query.goal.tolerance
    doc = document("SUCCEEDED", [row(0.0, start, far), row(0.1, moved, far)])
    assert doc["status"] == "TIP_TOLERANCE_VIOLATED", doc["detail"]
    assert f"{strayed * 1e3:.1f} mm from the held tip (tolerance {query.goal.tolerance * 1e3:.1f} mm)" in doc["detail"]
    assert document("SUCCEEDED", [row(0.0, start, far), row(0.1, start, far)])["status"] == "SUCCEEDED"
    on_trunk = [0.0, 0.0, 0.5]
    for ended in ("SUCCEEDED", "STOPPED", "TIME_LIMIT", "NO_SAFE_POSTURE"):
        doc = document(ended, [row(0.0, start, far), row(0.1, start, on_trunk)])
        assert doc["status"] == "COLLISION" and doc["detail"].endswith(f"{ended}: as it ended"), doc
    assert document("FAILED", [row(0.0, start, on_trunk)])["status"] == "FAILED"  # a lost link says more


def test_plans_route_refuses_a_live_query(scenes_dir):
    with TestClient(create_app(Settings(scenes_dir=scenes_dir))) as c:
        r = c.post("/v1/plans", json={"scene": "fig1-hold-tip", "query": "live-ball-crossing"})
        assert r.status_code == 422 and r.json()["field"] == "query" and "/v1/live" in r.json()["detail"]


def test_goal_mode_works_towards_the_tip():
    goal = [0.15, 0.05, 1.0]
    doc = {"format": "trunkplan-scene/1", "name": "towards", "robot": "octarm-vi",
           "obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.06, "position": [0.4, 0.0, 0.5]}],
           "queries": [{"name": "q", "mode": "live", "links": "free", "start": {"sections": STRAIGHT},
                        "goal": {"tip": goal, "tolerance": 0.005},
                        "moving": [{"obstacle": "ball", "waypoints": [[0.4, 0.3, 0.5]], "speed": 0.2}],
                        "time_limit": 12.0}]}
    scene = scene_from_mapping(doc)
    result = run(scene, scene.queries[0])
    assert result["status"] == "SUCCEEDED", result["detail"]
    clear, tips = recompute(scene, result["log"])
    assert clear > 0
    assert np.linalg.norm(tips[0] - goal) > 0.1  # it started far from the goal
    assert np.linalg.norm(tips[-1] - goal) <= 0.005
    assert result["max_tip_error"] == pytest.approx(np.linalg.norm(tips[-1] - goal), abs=1e-9)


def test_a_full_collection_during_a_session_does_not_stall_the_streamer():
    # a large heap (as in a long test run or a busy service): a full collection of it holds the
    # interpreter lock for ~0.3 s here; during a session it must scan only the session's objects
    import gc

    from tests._gc_helpers import collect_after, large_heap

    heap, unfrozen = large_heap()
    scene = load_scene(ROOT / "scenes" / "fig1-hold-tip.yaml")
    # the ball moves away from the trunk and past it at a distance (0.2 m/s, about 3 s): the outcome
    # depends on the streamer and the planner keeping going, not on how fast a loaded machine lets
    # the trunk dodge (the dodge: test_hold_tip_while_a_ball_crosses_fig1; in one CI run the dodge
    # at 0.2 m/s, with the collection 1 s in, touched the ball: -3 mm)
    crossing = scene.query("live-ball-crossing")
    query = dataclasses.replace(crossing, moving=(
        dataclasses.replace(crossing.moving[0], waypoints=((0.5, 0.0, 0.75), (0.5, 0.3, 0.75))),))
    took = collect_after(1.0)
    doc = run(scene, query, speed=0.2)
    assert gc.get_freeze_count() == 0  # unfrozen again after the session
    del heap
    assert took and took[0] < max(0.1, unfrozen / 3), (took, unfrozen)
    assert doc["status"] == "SUCCEEDED", doc["detail"]
    assert doc["replans"] >= 20  # the planner kept going too
    check_log_rate(doc)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_trunkplan_live_and_its_document_is_printed(sig):
    """Ctrl-C or SIGTERM during `trunkplan live`: the session stops as a client's stop does (the
    trunk holds), the --json document says STOPPED by the signal, exit 130 / 143. SIGTERM killed
    it at once before (no hold, no document), SIGINT printed no document."""
    from trunkplan.hardware.sim import SimulatorThread
    from trunkplan.planner.scene import load_scene

    scene = load_scene(ROOT / "scenes" / "fig1-hold-tip.yaml")
    q = scene.query("live-ball-crossing")
    start = [[s.s, s.kappa, s.phi] for s in q.start]
    with SimulatorThread(scene.robot, start) as sim:
        argv = ["live", "fig1-hold-tip", "--controller", sim.url, "--speed", "0.05", "--json"]
        with command_streaming(argv, sim) as proc:
            proc.send_signal(sig)
            out, err = proc.communicate(timeout=30)
        assert sim.core.stats.holds, "the controller was told to hold"
    assert proc.returncode == 128 + sig, err
    doc = json.loads(out)
    assert doc["status"] == "STOPPED" and doc["detail"] == f"stopped by {signal.Signals(sig).name}", doc
    assert doc["log"] and "Traceback" not in err


def test_a_flood_of_reports_stops_the_session_and_log_rows_keep_25_hz(scenes_dir, monkeypatch):
    """More than MAX_REPORTS_PER_S messages a second: parsing them held the event loop (the stop
    arrived 11 s late, the API stalled); the session stops at once, saying why, the trunk holding.
    (The limit is lowered here: the in-process test client delivers fewer than 1000 a second.)"""
    from trunkplan.service.live import log_every
    from trunkplan.service.routers import live as route

    monkeypatch.setattr(route, "MAX_REPORTS_PER_S", 5)  # (a loaded machine still delivers far more a second)
    MAX_REPORTS_PER_S = 5
    assert (log_every(20), log_every(100), log_every(1000)) == (1, 4, 40)  # 20, 25, 25 Hz of log rows
    with TestClient(create_app(Settings(scenes_dir=scenes_dir))) as c, c.websocket_connect("/v1/live") as ws:
        ws.send_json({"type": "start", "scene": "fig1-hold-tip", "query": "live-ball-crossing", "time_limit": 20})
        assert ws.receive_json()["type"] == "started"
        report = json.dumps({"type": "obstacle", "name": "ball", "position": [0.45, 0.15, 0.6]})
        t0 = time.monotonic()
        for _ in range(40 * MAX_REPORTS_PER_S):
            ws.send_text(report)
        while (msg := ws.receive_json())["type"] != "final":
            pass
        assert time.monotonic() - t0 < 10
    result = msg["result"]
    assert result["status"] == "STOPPED", result
    assert result["detail"] == f"stopped: the client sent more than {MAX_REPORTS_PER_S} messages a second"
    assert result["max_tip_error"] is None or math.isfinite(result["max_tip_error"])
