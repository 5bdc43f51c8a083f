"""Issue 11 ("safe to expose"): every numbered attack reproduced, and the fixed behaviour asserted.

In-process (TestClient) where no process boundary is involved; a real ``trunkplan serve``
subprocess, a real ``trunkplan controller-sim`` and raw sockets where one is (worker death,
orphans, reconnect, the simulator's client slot, token refusal at start).
"""

import http.client
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
import urllib.error
import urllib.request
import zlib
from pathlib import Path

import pytest
import yaml
from fastapi.testclient import TestClient
from trunkplan.formats import InputError, load_robot
from trunkplan.hardware import protocol as P
from trunkplan.hardware.controller import controller_from_url
from trunkplan.hardware.sim import SimulatorThread
from trunkplan.planner.scene import scene_from_mapping
from trunkplan.service.app import create_app
from trunkplan.service.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
TOKEN = "operator-token-0123456789"
PLAN_TOKEN = "plan-only-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
BALL = {"format": "trunkplan-scene/1", "name": "ball", "robot": "octarm-vi",
        "obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.05, "position": [0.3, 0.0, 0.6]}]}
START = {"sections": [{"s": 0.375, "kappa": 0.0, "phi": 0.0}, {"s": 0.35, "kappa": 0.0, "phi": 0.0},
                      {"s": 0.33, "kappa": 0.0, "phi": 0.0}]}
GOAL = {"mode": "goal", "start": START, "goal": {"tip": [0.15, 0.0, 1.0], "tolerance": 0.002}, "seed": 1,
        "time_limit": 5.0}
SECTION = {"length": [0.1, 0.3], "max_curvature": 2.0, "radius": 0.02}
ACTUATORS = {"angles_deg": [90, 210, 330], "ring_radius": [0.01], "pressure_kpa": [0, 800], "speed": 0.1,
             "acceleration": 0.5}


def _robot(**section):
    return {"format": "trunkplan-robot/1", "name": "r", "sections": [{**SECTION, **section}]}


def _scene(robot, **kw):
    return {"format": "trunkplan-scene/1", "name": "inline", "robot": robot, **kw}


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    d = tmp_path_factory.mktemp("scenes")
    shutil.copytree(ROOT / "scenes" / "robots", d / "robots")
    shutil.copytree(ROOT / "scenes" / "meshes", d / "meshes")
    (d / "ball.yaml").write_text(yaml.safe_dump(BALL))
    return d


@pytest.fixture(scope="module")
def client(scenes):
    # one app (and one planning worker) for every in-process test that does not need other settings;
    # capacity 2 (one running, one queued) so admission is quick to exercise; no warm-up of the
    # scenes folder: no test here measures a first plan's latency
    s = Settings(scenes_dir=scenes, pool_size=1, queue_size=1, api_token=TOKEN, plan_token=PLAN_TOKEN,
                 plan_burst=1000, warm_up=False)
    with TestClient(create_app(s)) as c:
        yield c


def _problem(r, status, code=None, field=None):
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    body = r.json()
    if code is not None:
        assert body["code"] == code, body
    if field is not None:
        assert body["field"] == field, body
    assert len(r.text) < 2000, "details are short"
    return body


# ---------------------------------------------------------------- 1: no file read via the robot
def test_1_robot_path_is_never_read(client, tmp_path):
    secret = tmp_path / "secret.yaml"
    secret.write_text("format: trunkplan-robot/1\nname: SECRET-value-42\nsections: []\n")
    bodies = []
    for robot in (str(secret), str(tmp_path / "missing.yaml"), str(tmp_path / "secret"), "../robots/octarm-vi",
                  "/proc/self/environ"):
        r = client.post("/v1/plans", json={"scene": _scene(robot), "mode": "posture",
                                           "goal": {"tip": [0.1, 0.0, 0.9]}}, headers=AUTH)
        body = _problem(r, 422, "INVALID_SCENE", "scene.robot")
        assert "SECRET" not in r.text and TOKEN not in r.text
        assert str(tmp_path) not in r.text, "no server path in a detail"
        bodies.append(body["problem"])
    # the answer does not depend on whether the file exists (nothing to learn from it)
    assert bodies[0] == bodies[1] == bodies[2]
    # the library (CLI) refuses a path for a robot too, with or without a robots folder
    for robots_dir in (None, ROOT / "scenes" / "robots"):
        with pytest.raises(InputError) as err:
            scene_from_mapping(_scene(str(tmp_path / "secret")), tmp_path, "s.yaml", robots_dir=robots_dir)
        assert err.value.field == "robot" and "SECRET" not in str(err.value)


def test_1_named_scene_detail_names_no_server_path(client, scenes):
    """A scene whose mesh file is missing, stored under a name: the 422 names the file as the
    client wrote it, never the server's scenes folder."""
    doc = {**BALL, "name": "broken", "obstacles": [{"name": "m", "shape": "mesh", "file": "meshes/nothing.stl"}]}
    r = client.put("/v1/scenes/broken", json=doc, headers=AUTH)
    _problem(r, 422, "INVALID_SCENE")
    assert "meshes/nothing.stl" in r.text
    assert str(scenes) not in r.text and "/" + scenes.name not in r.text
    assert client.get("/v1/scenes/broken").status_code == 404  # nothing stored


# ---------------------------------------------------------------- 2: every write needs the token
def test_2_scene_writes_need_the_operator_token(client):
    doc = {**BALL, "obstacles": []}
    _problem(client.put("/v1/scenes/ball", json=doc), 401, "UNAUTHORIZED", "Authorization")
    r = client.put("/v1/scenes/ball", json=doc, headers={"Authorization": f"Bearer {PLAN_TOKEN}"})
    assert "plan token cannot write" in _problem(r, 403, "FORBIDDEN")["detail"]
    assert client.get("/v1/scenes/ball").json()["obstacles"], "unchanged"


def test_2_execution_refuses_a_plan_whose_scene_changed(client):
    plan = client.post("/v1/plans", json={"scene": "ball", **GOAL}, headers=AUTH)
    assert plan.status_code == 200, plan.text
    plan = plan.json()
    assert plan["scene"]["name"] == "ball"
    moved = {**BALL, "obstacles": [{**BALL["obstacles"][0], "position": [0.2, 0.0, 0.9]}]}
    assert client.put("/v1/scenes/ball", json=moved, headers=AUTH).status_code == 200
    try:
        body = _problem(client.post("/v1/executions", json={"plan_id": plan["id"]}, headers=AUTH), 409,
                        "SCENE_CHANGED", "plan_id")
        assert body["plan_scene_hash"] == plan["scene"]["hash"] != body["scene_hash"]
        _problem(client.post("/v1/executions", json={"plan": plan}, headers=AUTH), 409, "SCENE_CHANGED", "plan")
    finally:
        assert client.put("/v1/scenes/ball", json=BALL, headers=AUTH).status_code == 200
    # the scene is back as it was: the same plan executes
    r = client.post("/v1/executions", json={"plan_id": plan["id"]}, headers=AUTH)
    assert r.status_code == 202, r.text
    client.post(f"/v1/executions/{r.json()['id']}/cancel", headers=AUTH)


def test_2_plan_token_plans_but_planning_is_guarded_when_set(client):
    r = client.post("/v1/plans", json={"scene": "ball", "mode": "posture", "goal": {"tip": [9.0, 0, 0]}})
    _problem(r, 401, "UNAUTHORIZED")
    r = client.post("/v1/plans", json={"scene": "ball", "mode": "posture", "goal": {"tip": [0.0, 0.0, 1.05]},
                                       "time_limit": 2.0}, headers={"Authorization": f"Bearer {PLAN_TOKEN}"})
    assert r.status_code in (200, 422) and r.json().get("code") != "FORBIDDEN", r.text
    assert client.get("/v1/scenes/ball").status_code == 200, "reads stay open"


# ---------------------------------------------------------------- 3: bounds before any work
@pytest.mark.parametrize(("robot", "field"), [
    (_robot(length=[1e-300, 1e300]), "scene.robot.sections[0].length[1]"),
    (_robot(length=[0.3, 1000.0]), "scene.robot.sections[0].length[1]"),
    (_robot(dead_length=1e300), "scene.robot.sections[0].dead_length"),
    (_robot(max_curvature=5000.0), "scene.robot.sections[0].max_curvature"),
    ({**_robot(), "actuators": {**ACTUATORS, "speed": 1e-300}}, "scene.robot.actuators.speed"),
    ({**_robot(), "actuators": {**ACTUATORS, "acceleration": 1e-300}}, "scene.robot.actuators.acceleration"),
    ({**_robot(), "name": "n" * 3000}, "scene.robot.name"),
    ({**_robot(), "sections": [SECTION] * 65}, "scene.robot.sections"),
    ("n" * 3000, "scene.robot"),
])
def test_3_robot_numbers_are_bounded(client, robot, field):
    t0 = time.monotonic()
    r = client.post("/v1/plans", json={"scene": _scene(robot), "mode": "posture", "goal": {"tip": [0.1, 0, 0.2]},
                                       "time_limit": 2.0}, headers=AUTH)
    _problem(r, 422, "INVALID_SCENE", field)
    assert time.monotonic() - t0 < 2.0


def test_3_scene_counts_are_bounded(client):
    meshes = [{"name": f"m{i}", "shape": "mesh", "file": "meshes/x.stl"} for i in range(33)]
    r = client.post("/v1/plans", json={"scene": _scene("octarm-vi", obstacles=meshes), "mode": "posture",
                                       "goal": {"tip": [0.1, 0, 0.9]}}, headers=AUTH)
    assert "33 mesh obstacles" in _problem(r, 422, "INVALID_SCENE", "scene.obstacles")["detail"]
    far = [{"name": "b", "shape": "sphere", "radius": 0.1, "position": [1e9, 0, 0]}]
    r = client.post("/v1/plans", json={"scene": _scene("octarm-vi", obstacles=far), "mode": "posture",
                                       "goal": {"tip": [0.1, 0, 0.9]}}, headers=AUTH)
    _problem(r, 422, "INVALID_SCENE", "scene.obstacles[0].position[0]")


# ---------------------------------------------------------------- 10: booleans, short details
def test_10_booleans_and_huge_numbers_are_refused_naming_the_field(client):
    r = client.post("/v1/plans", json={"scene": "ball", "mode": "posture", "goal": {"tip": [True, False, True]}},
                    headers=AUTH)
    _problem(r, 422, None, "goal.tip[0]")
    r = client.post("/v1/plans", json={"scene": "ball", "mode": "posture", "goal": {"tip": [1e308, 0, 0]}},
                    headers=AUTH)
    body = _problem(r, 422, None, "goal.tip[0]")
    assert "inf" not in body["detail"] and len(body["detail"]) < 200
    r = client.post("/v1/plans", json={"scene": "ball", "time_limit": True, **{k: GOAL[k] for k in ("mode", "goal")}},
                    headers=AUTH)
    body = _problem(r, 422, "INVALID_REQUEST", "time_limit")
    assert "errors.pydantic.dev" not in r.text


# ---------------------------------------------------------------- 7 and 8: flooding, admission first
def test_11_no_500_for_control_characters_huge_revisions_or_unparseable_bodies(client):
    """Inputs that used to reach an unhandled error (500): each is a 422 or 413 naming its field."""
    for file in ("meshes/boulder.ply\u0000.png", "\u0000", "meshes/\nboulder.ply"):
        scene = {**BALL, "obstacles": [{"name": "m", "shape": "mesh", "file": file, "position": [0, 0, 1]}]}
        r = client.post("/v1/plans", json={"scene": scene, "mode": "posture", "goal": {"tip": [0.1, 0.0, 0.9]}},
                        headers=AUTH)
        if "\u0000" in file:  # a NUL is refused in any string of a body, before its scene is looked at
            assert "NUL" in _problem(r, 422, "INVALID_REQUEST", "scene.obstacles[0].file")["detail"]
        else:
            assert "control character" in _problem(r, 422, "INVALID_SCENE", "scene.obstacles[0].file")["detail"]
        r = client.put("/v1/scenes/nul", json={**scene, "name": "nul"}, headers=AUTH)
        _problem(r, 422, "INVALID_REQUEST" if "\u0000" in file else "INVALID_SCENE", "obstacles[0].file")
    # an absolute path, even one inside the scenes folder, would confirm where the server is installed
    inside = str(ROOT / "scenes" / "meshes" / "boulder.ply")
    scene = {**BALL, "obstacles": [{"name": "m", "shape": "mesh", "file": inside, "position": [0, 0, 1]}]}
    r = client.post("/v1/plans", json={"scene": scene, "mode": "posture", "goal": {"tip": [0.1, 0.0, 0.9]}},
                    headers=AUTH)
    assert "relative" in _problem(r, 422, "INVALID_SCENE", "scene.obstacles[0].file")["detail"]
    assert str(ROOT) not in r.text
    _problem(client.get("/v1/scenes/ball?revision=99999999999999999999999"), 422, "INVALID_REQUEST", "revision")
    deep = ('{"sections":' + "[" * 5000 + "]" * 5000 + "}").encode()
    r = client.post("/v1/kinematics/forward", content=deep, headers={"Content-Type": "application/json"})
    _problem(r, 422, "MALFORMED_JSON", "body")

    def chunks():  # no Content-Length: the limit is found while the body streams in
        for _ in range(8):
            yield b" " * 1_000_000

    r = client.post("/v1/kinematics/forward", content=chunks(), headers={"Content-Type": "application/json"})
    _problem(r, 413, "PAYLOAD_TOO_LARGE", "body")


def test_11_a_nul_in_any_string_of_a_body_is_422_naming_where(client):
    """No name, id or value holds a NUL, and PostgreSQL refuses one in a string: a plan_id, a key
    or a value deep in a scene with one is 422 naming its place; the six characters ``\\u0000``
    (an escaped backslash) are no NUL."""
    cases = [("POST", "/v1/executions", {"plan_id": "a\u0000b"}, "plan_id"),
             ("POST", "/v1/plans", {"scene": {**BALL, "description": "x\u0000"}, "mode": "posture",
                                    "goal": {"tip": [0.1, 0.0, 0.9]}}, "scene.description"),
             ("POST", "/v1/plans", {"scene": "ball", "mode": "posture", "goal": {"tip": [0.1, 0.0, 0.9],
                                                                                  "k\u0000": 1}}, "goal.k?"),
             ("PUT", "/v1/scenes/nul", {**BALL, "name": "nul", "obstacles": [
                 {"name": "a", "shape": "sphere", "radius": 0.1, "position": [1, 1, 1]},
                 {"name": "b\u0000", "shape": "sphere", "radius": 0.1, "position": [2, 2, 2]}]}, "obstacles[1].name")]
    for method, path, body, field in cases:
        r = client.request(method, path, json=body, headers=AUTH)
        assert "a NUL character" in _problem(r, 422, "INVALID_REQUEST", field)["detail"], (path, r.text)
    # not JSON to FastAPI (another content type), or nested as deep as it parses: 422s, never a 500
    r = client.post("/v1/plans", content=b'{"scene": "a\\u0000', headers={**AUTH, "Content-Type": "text/plain"})
    assert r.status_code == 422, r.text
    deep = b'{"scene": ' + b"[" * 900 + b'"\\u0000"' + b"]" * 900 + b"}"
    r = client.post("/v1/plans", content=deep, headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 422, r.text
    # a backslash before u0000 is text, and reaches the usual checks (here: no such plan)
    assert client.post("/v1/executions", json={"plan_id": "a\\u0000b"}, headers=AUTH).status_code == 404
    assert client.post("/v1/executions", content=b'{"plan_id": "a\\\\\\u0000b"}',  # \\ then \u0000: a NUL
                       headers={**AUTH, "Content-Type": "application/json"}).status_code == 422


def test_11_problems_are_short_and_name_request_fields(client):
    r = client.post("/v1/plans", json={"scene": "a" * 200_000, "mode": "posture", "goal": {"tip": [0.1, 0.0, 0.9]}},
                    headers=AUTH)
    body = _problem(r, 422, None, "scene")  # _problem: under 2000 characters
    assert len(body["detail"]) <= 500
    r = client.post("/v1/plans", json={"scene": 123, **GOAL}, headers=AUTH)
    body = _problem(r, 422, "INVALID_REQUEST", "scene")
    assert {e["field"] for e in body["errors"]} == {"scene"}  # not pydantic's "scene.str" / "scene.dict[...]"
    r = client.post("/v1/plans", content=b'{"scene": [[[', headers={"Content-Type": "application/json", **AUTH})
    body = _problem(r, 422, "MALFORMED_JSON", "body")
    assert [e["field"] for e in body["errors"]] == ["body"] and "at character" in body["detail"]
    r = client.post("/v1/plans", content=b'{"scene": "ball", "seed": 1' + b"0" * 4400 + b"}",
                    headers={"Content-Type": "application/json", **AUTH})  # valid JSON, past Python's digits
    assert "an integer of over 4300 digits" in _problem(r, 422, "MALFORMED_JSON", "body")["detail"]
    body = _problem(client.get("/v1/scenes/nope"), 404, "NOT_FOUND", "name")
    assert body["detail"] == "name: no stored scene 'nope'"  # the field once, not "name: name: ..."
    body = _problem(client.post("/v1/plans", json={"scene": "nope", **GOAL}, headers=AUTH), 404, "NOT_FOUND", "scene")
    assert body["detail"] == "scene: no stored scene 'nope'"
    for method, path, allowed in (("DELETE", "/v1/plans", "GET, HEAD, POST"), ("POST", "/v1/health", "GET, HEAD"),
                                  ("GET", "/v1/executions/x/cancel", "POST")):
        r = client.request(method, path)
        _problem(r, 405, "METHOD_NOT_ALLOWED")
        assert r.headers["allow"] == allowed
    # what Allow says is served: HEAD is the GET's status and headers without its body
    get, head = client.get("/v1/health"), client.head("/v1/health")
    assert head.status_code == 200 and head.content == b"" and get.content
    assert head.headers["content-type"] == get.headers["content-type"] == "application/json"
    assert head.headers["content-length"] == get.headers["content-length"]
    head = client.head("/v1/scenes/nope")  # a GET's problem is the HEAD's too
    assert head.status_code == 404 and head.content == b""
    assert head.headers["content-type"] == "application/problem+json"
    r = client.head("/v1/executions/x/cancel")  # no GET there: no HEAD either
    assert r.status_code == 405 and r.headers["allow"] == "POST" and r.content == b""


@pytest.mark.parametrize("spec", ["2.3", "2.4"])  # uvicorn's; and the one where Starlette stops listening
def test_11_head_of_an_endless_stream_ends_at_its_headers(spec):
    """HEAD of a streamed GET (a running execution's events) answers its headers and ends the stream's
    generator: nothing streams on for a body that is never sent."""
    import asyncio

    from fastapi import FastAPI
    from fastapi.responses import StreamingResponse
    from trunkplan.service.errors import HeadAsGet

    app = FastAPI()
    ended = []

    @app.get("/forever")
    async def forever():
        async def events():
            try:
                while True:
                    yield b"data: {}\n\n"
                    await asyncio.sleep(0.01)
            finally:
                ended.append(True)
        return StreamingResponse(events(), media_type="text/event-stream")

    sent = []

    async def run():
        async def receive():
            await asyncio.sleep(3600)  # the client sends nothing more, and does not leave
        async def send(message):
            sent.append(message)
        scope = {"type": "http", "method": "HEAD", "path": "/forever", "raw_path": b"/forever", "root_path": "",
                 "query_string": b"", "headers": [], "scheme": "http", "server": ("127.0.0.1", 80),
                 "client": ("127.0.0.1", 1), "http_version": "1.1", "asgi": {"version": "3.0", "spec_version": spec}}
        await asyncio.wait_for(HeadAsGet(app)(scope, receive, send), 10)

    asyncio.run(run())
    assert sent[0]["type"] == "http.response.start" and sent[0]["status"] == 200
    assert [m.get("body") for m in sent[1:]] == [b""] and sent[-1]["more_body"] is False
    assert ended == [True]


def test_11_a_write_checks_its_token_before_its_body(scenes):
    """A write without the token is 401 and counts for the back-off, whatever its body: FastAPI
    parses a body before a route's dependencies run, so a malformed one used to be a 422 first."""
    with TestClient(create_app(Settings(scenes_dir=scenes, pool_size=1, api_token=TOKEN, warm_up=False))) as c:
        r = c.post("/v1/executions", content=b"{", headers={"Content-Type": "application/json", **AUTH})
        _problem(r, 422, "MALFORMED_JSON")  # with the token, the body's own error
        writes = (("POST", "/v1/executions"), ("PUT", "/v1/scenes/%00"), ("POST", "/v1/executions/x/cancel"))
        for method, path in writes:
            r = c.request(method, path, content=b'{"plan_id": [[[', headers={"Content-Type": "application/json"})
            _problem(r, 401, "UNAUTHORIZED", "Authorization")
        r = c.post("/v1/executions", content=b"{", headers={"Content-Type": "application/json",
                                                              "Authorization": "Bearer " + "w" * 20})
        _problem(r, 403, "FORBIDDEN", "Authorization")
        r = c.post("/v1/executions", json={"plan_id": "p"}, headers={"Authorization": "Bearer " + "w" * 20})
        _problem(r, 403)
        # the fifth failure: the right token waits too, as after five wrong tokens with good bodies
        _problem(c.post("/v1/executions", json={"plan_id": "p"}, headers=AUTH), 429, "TOO_MANY_FAILURES")
        # but stopping the trunk is never refused to the operator: every local process shares 127.0.0.1,
        # and any of them could otherwise lock the cancel out with five bad tokens
        _problem(c.post("/v1/executions/x/cancel", headers=AUTH), 404, "NOT_FOUND")  # past the token: no such run
        _problem(c.post("/v1/executions/x/cancel", headers={"Authorization": "Bearer " + "w" * 20}), 429,
                 "TOO_MANY_FAILURES")
        _problem(c.post("/v1/executions/x/cancel"), 429, "TOO_MANY_FAILURES")
        _problem(c.put("/v1/scenes/ball", json={}, headers=AUTH), 429, "TOO_MANY_FAILURES")  # other writes wait
        # reads and planning are not writes: no token asked, nothing counted
        assert c.post("/v1/kinematics/forward", content=b"{", headers={"Content-Type": "application/json"}
                      ).status_code == 422


def test_7_plans_are_rate_limited_per_client(scenes):
    with TestClient(create_app(Settings(scenes_dir=scenes, pool_size=1, plan_burst=5, plan_rate_per_s=0.5,
                                        warm_up=False))) as c:
        bad = {"scene": "nowhere", "mode": "posture", "goal": {"tip": [0.1, 0, 0.9]}}
        codes = [c.post("/v1/plans", json=bad) for _ in range(8)]
        assert [r.status_code for r in codes[:5]] == [404] * 5
        limited = _problem(codes[5], 429, "TOO_MANY_REQUESTS")
        assert int(codes[5].headers["retry-after"]) >= 1 and "retry in" in limited["detail"]
        assert all(r.status_code == 429 for r in codes[5:])
        assert c.get("/v1/scenes/ball").status_code == 200, "reads are not rate limited"


def _meshy(n: int = 32, name: str = "inline", file: str = "meshes/boulder.ply") -> dict:
    """A scene of ``n`` mesh obstacles (32 is the schema's limit) far from the trunk: parsing its
    meshes costs a quarter of a second or more; its outline (schema, robot, mesh paths) milliseconds."""
    obstacles = [{"name": f"m{i}", "shape": "mesh", "file": file, "position": [5.0 + i, 5.0, 5.0]} for i in range(n)]
    return _scene("octarm-vi", name=name, obstacles=obstacles)


def _concurrently(c, body: dict, n: int = 16):
    """``n`` POST /v1/plans at once: the responses and when each arrived [s after the first was sent]."""
    import concurrent.futures

    t0 = time.perf_counter()

    def post(_):
        r = c.post("/v1/plans", json=body, headers=AUTH)
        return r, time.perf_counter() - t0

    with concurrent.futures.ThreadPoolExecutor(n) as ex:
        out = list(ex.map(post, range(n)))
    return [r for r, _ in out], [s for _, s in out]


def test_8_a_full_pool_answers_before_parsing(client, scenes):
    heavy = _meshy()
    t = time.perf_counter()
    scene_from_mapping(heavy, scenes)  # what the server process used to pay per request
    parse_s = time.perf_counter() - t
    pool = client.app.state.pool
    held = [pool.reserve() for _ in range(pool.capacity)]  # the places running and queued plans take
    try:
        # this scene is invalid (no such mesh): a 503, not a 422, proves it was never looked at
        broken = _scene("octarm-vi", obstacles=[{"name": "m", "shape": "mesh", "file": "meshes/none.stl"}])
        r = client.post("/v1/plans", json={"scene": broken, "mode": "posture", "goal": {"tip": [0.1, 0, 0.9]}},
                        headers=AUTH)
        _problem(r, 503, "SERVER_BUSY")
        assert r.headers["retry-after"]
        # issue case 8: 16 requests of heavy inline scenes get their 503s at once
        rs, when = _concurrently(client, {"scene": heavy, "mode": "posture", "goal": {"tip": [0.1, 0.0, 0.9]}})
        assert [r.status_code for r in rs] == [503] * 16
        assert max(when) < min(1.0 + parse_s, 16 * parse_s)  # the old way: 16 parses in the server first
    finally:
        for slot in held:
            slot.release()
    assert pool.pending == 0


def test_8_sixteen_concurrent_heavy_plans_take_two_places_and_the_rest_503_at_once(client, scenes):
    """Admission holds its place from the check on: concurrent requests cannot all pass it and parse."""
    heavy = _meshy()
    t = time.perf_counter()
    scene_from_mapping(heavy, scenes)  # what each request cost the server process when it parsed first
    parse_s = time.perf_counter() - t
    body = {"scene": heavy, "mode": "posture", "goal": {"tip": [0.1, 0.0, 0.9]}, "time_limit": 1.0}
    rs, when = _concurrently(client, body)
    busy = [i for i, r in enumerate(rs) if r.status_code == 503]
    assert len(busy) == 14, [r.status_code for r in rs]  # capacity 2: one running, one queued
    for i in busy:
        _problem(rs[i], 503, "SERVER_BUSY")
    assert max(when[i] for i in busy) < min(1.0 + parse_s, 14 * parse_s)  # the old way: 14 parses first
    admitted = [r for r in rs if r.status_code != 503]
    assert all(r.status_code == 200 for r in admitted), [r.text for r in admitted]


def test_8_meshes_are_parsed_in_the_worker_and_bad_ones_named(client, scenes):
    (scenes / "meshes" / "garbage.stl").write_bytes(b"solid x\nthis is not a mesh\n")
    post = {"mode": "posture", "goal": {"tip": [0.1, 0.0, 0.9]}, "time_limit": 1.0}
    # the outline (in the server) refuses a missing file at once
    r = client.post("/v1/plans", json={"scene": _meshy(1, file="meshes/none.stl"), **post}, headers=AUTH)
    assert "none.stl" in _problem(r, 422, "INVALID_SCENE", "scene.obstacles[0].file")["detail"]
    # a file that exists but is no mesh is found by the worker's parse: the same 422, naming the field
    r = client.post("/v1/plans", json={"scene": _meshy(1, file="meshes/garbage.stl"), **post}, headers=AUTH)
    body = _problem(r, 422, "INVALID_SCENE", "scene.obstacles[0].file")
    assert str(scenes) not in body["detail"]
    # a stored scene with meshes plans by name (the worker builds it), recording the full scene hash
    assert client.put("/v1/scenes/meshy", json=_meshy(2, name="meshy"), headers=AUTH).status_code == 201
    r = client.post("/v1/plans", json={"scene": "meshy", **post}, headers=AUTH)
    assert r.status_code == 200, r.text
    full = scene_from_mapping(_meshy(2, name="meshy"), scenes).hash
    assert r.json()["scene"]["hash"] == full
    assert client.get("/v1/scenes/meshy").headers["scene-hash"] == full  # the same hash, no mesh parsed for it
    # an upload whose mesh does not load changes nothing (the worker builds it)
    r = client.put("/v1/scenes/meshy", json=_meshy(1, name="meshy", file="meshes/garbage.stl"), headers=AUTH)
    _problem(r, 422, "INVALID_SCENE", "obstacles[0].file")
    assert client.get("/v1/scenes/meshy").headers["scene-revision"] == "1"


def test_8_uploads_of_meshy_scenes_do_not_slow_the_listing(client, scenes):
    mesh = scenes / "meshes" / "listed.ply"
    shutil.copyfile(scenes / "meshes" / "boulder.ply", mesh)
    assert client.get("/v1/scenes").status_code == 200
    for i in range(10):
        r = client.put(f"/v1/scenes/meshy-{i}", json=_meshy(32, f"meshy-{i}", "meshes/listed.ply"), headers=AUTH)
        assert r.status_code in (200, 201), r.text
    mesh.write_bytes(b"ply\nnot a mesh any more\n")  # listing never opens a mesh: it lists them all even now
    import trimesh

    opened = []
    real_load = trimesh.load

    def load(*args, **kwargs):  # the service's process (an in-process client) must not load one
        opened.append(args[:1])
        return real_load(*args, **kwargs)

    trimesh.load = load
    try:
        listed = client.get("/v1/scenes")
        assert listed.status_code == 200
        assert {f"meshy-{i}" for i in range(10)} <= {s["name"] for s in listed.json()}
        assert next(s for s in listed.json() if s["name"] == "meshy-3")["obstacles"] == 32
        # nor do a scene's document and its revisions (their hashes hash the files' bytes)
        assert client.get("/v1/scenes/meshy-3").status_code == 200
        assert client.get("/v1/scenes/meshy-3/revisions").status_code == 200
    finally:
        trimesh.load = real_load
    assert opened == [], "a listing or a scene's document loaded a mesh"


# ---------------------------------------------------------------- 6: the simulator's client slot
def _frame(mtype: int, payload: bytes, seq: int = 1) -> bytes:
    body = struct.pack(">BBIq", P.VERSION, mtype, seq, 0) + payload
    body += struct.pack(">I", zlib.crc32(body))
    return b"TP" + struct.pack(">I", len(body)) + body


def _read_faults(sock: socket.socket, timeout: float) -> tuple[list[int], float]:
    """Read until the peer closes; the FAULT codes seen and the seconds it took."""
    t0 = time.monotonic()
    sock.settimeout(timeout)
    data = b""
    try:
        while chunk := sock.recv(65536):
            data += chunk
    except TimeoutError:
        pytest.fail(f"the simulator kept the connection open for {timeout} s")
    except ConnectionResetError:
        pass
    frames = P.FrameDecoder().feed(data) if data else []
    return [f.msg.code for f in frames if isinstance(f.msg, P.Fault)], time.monotonic() - t0


def test_6_silent_and_half_clients_are_dropped_and_the_adapter_connects():
    robot = load_robot("octarm-vi")
    with SimulatorThread(robot) as sim:
        host, port = sim.server.host, sim.server.port
        with socket.create_connection((host, port)) as s:  # sends nothing
            codes, took = _read_faults(s, 5.0)
        assert codes == [P.FaultCode.HANDSHAKE] and took < 1.8
        with socket.create_connection((host, port)) as s:  # half a header
            s.sendall(b"TP\x00")
            codes, took = _read_faults(s, 5.0)
        assert P.FaultCode.BAD_FRAME in codes and took < 1.8
        ctl = controller_from_url(sim.url, robot).open()  # the slot is free again
        try:
            assert ctl.wait_feedback(0.0, 2.0) is not None
        finally:
            ctl.close()


def test_6_truncated_frame_is_bad_frame_and_fault_text_is_limited():
    robot = load_robot("octarm-vi")
    from trunkplan.formats import robot_hash
    from trunkplan.hardware.model import OctArmModel

    m = OctArmModel(robot)
    hello = P.encode(P.Hello(robot.name, m.n, m.m, 100.0, 0.0, robot_hash(robot)), 1, 0)
    with SimulatorThread(robot) as sim:
        with socket.create_connection((sim.server.host, sim.server.port)) as s:
            s.sendall(hello + hello[:9])
            s.shutdown(socket.SHUT_WR)
            codes, _ = _read_faults(s, 5.0)
        assert P.FaultCode.BAD_FRAME in codes
        with socket.create_connection((sim.server.host, sim.server.port)) as s:
            text = b"x" * 1200
            s.sendall(hello + _frame(int(P.MsgType.FAULT), struct.pack(">HH", 6, len(text)) + text, seq=2))
            codes, _ = _read_faults(s, 5.0)
        assert P.FaultCode.BAD_PAYLOAD in codes


# ---------------------------------------------------------------- 9: token hygiene
@pytest.mark.parametrize("token", ["", "x", "\t ", "fifteen-chars!!", " padded-token-0123456789 "])
def test_9_weak_tokens_are_refused_by_the_settings(token):
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="16 characters"):
        Settings(api_token=token)
    with pytest.raises(ValidationError, match="16 characters"):
        Settings(plan_token=token)


@pytest.mark.parametrize("token", ["   ", "fifteen-chars!!"])
def test_9_serve_refuses_weak_tokens(token):
    env = {**os.environ, "TRUNKPLAN_API_TOKEN": token}
    proc = subprocess.run([sys.executable, "-m", "trunkplan.cli", "serve", "--host", "0.0.0.0", "--port", "1"],
                          capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2
    assert "TRUNKPLAN_API_TOKEN" in proc.stderr and "16 characters" in proc.stderr
    assert "Traceback" not in proc.stderr and "pydantic.dev" not in proc.stderr
    if token.strip():
        assert token not in proc.stderr


def test_9_repeated_wrong_tokens_back_off(scenes):
    with TestClient(create_app(Settings(scenes_dir=scenes, pool_size=1, api_token=TOKEN, warm_up=False))) as c:
        wrong = {"Authorization": "Bearer " + "w" * 20}
        codes = [c.put("/v1/scenes/ball", json=BALL, headers=wrong).status_code for _ in range(5)]
        assert codes == [403] * 5
        r = c.put("/v1/scenes/ball", json=BALL, headers=AUTH)  # even the right token waits now
        _problem(r, 429, "TOO_MANY_FAILURES")
        assert int(r.headers["retry-after"]) >= 20


def test_9_every_loopback_address_is_one_client_and_an_ipv6_host_its_64():
    from trunkplan.service.security import client_key

    assert {client_key(h) for h in ("127.0.0.1", "127.3.0.7", "127.255.255.254", "::1", "::ffff:127.0.0.9")} \
        == {"loopback"}
    assert client_key("2001:db8:1:2:aaaa::1") == client_key("2001:db8:1:2:ffff::9") == "2001:db8:1:2::/64"
    assert client_key("2001:db8:1:3::1") != client_key("2001:db8:1:2::1")
    assert client_key("10.0.0.5") == "10.0.0.5" and client_key("::ffff:10.0.0.5") == "10.0.0.5"
    assert client_key(None) == "unknown" and client_key("testclient") == "testclient"


def test_9_failing_from_many_addresses_does_not_clear_a_block():
    """The tracker's memory is bounded, but a blocked client is kept until its back-off ends:
    failures from 10 000 other addresses do not unblock it; once they have aged out, they go."""
    from trunkplan.service.security import MAX_CLIENTS, WINDOW_S, FailureTracker

    t = FailureTracker(max_failures=2)
    for _ in range(2):
        t.fail("10.0.0.1", 0.0)
    assert t.blocked_for("10.0.0.1", 1.0) > 0
    for i in range(MAX_CLIENTS + 5):
        t.fail(f"10.1.{i // 250}.{i % 250}", 2.0)
    assert t.blocked_for("10.0.0.1", 3.0) > 0, "the flood unblocked the client"
    assert len(t._fails) <= MAX_CLIENTS // 2 + 10  # trimmed to half once over the bound
    t.fail("10.2.0.1", 2.0 + WINDOW_S + 600.0)  # long after: the flood and the old block have aged out
    for i in range(MAX_CLIENTS):
        t.fail(f"10.3.{i // 250}.{i % 250}", 3.0 + WINDOW_S + 600.0)
    assert t.blocked_for("10.0.0.1", 3.0 + WINDOW_S + 600.0) == 0 and len(t._fails) <= MAX_CLIENTS
    # all of them blocked (one failure blocks here): still bounded, and the client failing now is kept
    t = FailureTracker(max_failures=1)
    for i in range(2 * MAX_CLIENTS):
        t.fail(f"10.4.{i // 250}.{i % 250}", 1.0 + i * 1e-6)
        assert len(t._fails) <= MAX_CLIENTS + 1
    last = f"10.4.{(2 * MAX_CLIENTS - 1) // 250}.{(2 * MAX_CLIENTS - 1) % 250}"
    assert t.blocked_for(last, 2.0) > 0


# ---------------------------------------------------------------- 4 and 5: a real service
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str, timeout: float = 5.0):
    try:
        with urllib.request.urlopen(url, timeout=timeout) as r:
            return r.status, json.loads(r.read()), {k.lower(): v for k, v in r.headers.items()}
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read()), {k.lower(): v for k, v in e.headers.items()}


def _post(url: str, body: dict, timeout: float = 60.0):
    req = urllib.request.Request(url, json.dumps(body).encode(), {"Content-Type": "application/json", **AUTH})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, json.loads(r.read()), {k.lower(): v for k, v in r.headers.items()}
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read()), {k.lower(): v for k, v in e.headers.items()}


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _until(check, timeout: float, step: float = 0.1):
    deadline = time.monotonic() + timeout
    while True:
        value = check()
        if value or time.monotonic() > deadline:
            return value
        time.sleep(step)


def _controller_sim(port: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "trunkplan.cli", "controller-sim", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.stdout.readline()  # it prints its URL once listening
    return proc


@pytest.fixture(scope="module")
def service(scenes):
    ctl_port, port = _free_port(), _free_port()
    sim = _controller_sim(ctl_port)
    # no scenes warm-up: the worker-death test waits for a replacement, which then only imports
    env = {**os.environ, "TRUNKPLAN_API_TOKEN": TOKEN, "TRUNKPLAN_WARM_UP": "0"}
    proc = subprocess.Popen([sys.executable, "-m", "trunkplan.cli", "serve", "--port", str(port), "--workers", "1",
                             "--scenes-dir", str(scenes), "--controller", f"tcp://127.0.0.1:{ctl_port}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    base = f"http://127.0.0.1:{port}"
    state = {"base": base, "proc": proc, "sim": sim, "ctl_port": ctl_port}
    try:
        assert _until(lambda: _up(base), 60, 0.2), "server did not start"
        yield state
    finally:
        for p in (proc, sim, state["sim"]):  # test 5 restarts the controller: state["sim"] is the new one
            if p.poll() is None:
                p.kill()
            p.wait(10)


def _up(base: str) -> bool:
    try:
        return _get(base + "/v1/health", 1)[0] == 200
    except OSError:
        return False


def _worker_pids(pid: int) -> list[int]:
    return [c for c in _children(pid) if "resource_tracker" not in _cmdline(c) and "multiprocessing" in _cmdline(c)]


def test_11_x_forwarded_for_is_not_believed_from_a_direct_client(scenes):
    """uvicorn believes X-Forwarded-For from 127.0.0.1 unless told otherwise: any local caller could
    then pick the address the back-off counts and the log names. ``serve`` believes it from no one
    by default (a server of its own: the test locks 127.0.0.1 out)."""
    port = _free_port()
    env = {**os.environ, "TRUNKPLAN_API_TOKEN": TOKEN, "TRUNKPLAN_WARM_UP": "0", "TRUNKPLAN_SIMULATOR": "thread"}
    proc = subprocess.Popen([sys.executable, "-m", "trunkplan.cli", "serve", "--port", str(port), "--workers", "1",
                             "--scenes-dir", str(scenes), "--data-dir", str(scenes.parent / "xff-data")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    base = f"http://127.0.0.1:{port}"
    wrong = {"Content-Type": "application/json", "Authorization": "Bearer " + "w" * 20}
    try:
        assert _until(lambda: _up(base), 60, 0.2), "server did not start"
        codes = []
        for i in range(6):
            req = urllib.request.Request(base + "/v1/executions", b'{"plan_id": "p"}',
                                         {**wrong, "X-Forwarded-For": f"10.9.9.{i}"})
            try:
                urllib.request.urlopen(req, timeout=30)
            except urllib.error.HTTPError as e:
                codes.append(e.code)
                last = json.loads(e.read())
        assert codes == [403] * 5 + [429], codes  # the five failures were all 127.0.0.1's
        assert "from loopback;" in last["detail"], last
        # nor does another loopback source address (any local process can bind 127.3.0.7) escape it
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30, source_address=("127.3.0.7", 0))
        try:
            conn.request("POST", "/v1/executions", b'{"plan_id": "p"}', wrong)
            r = conn.getresponse()
            assert r.status == 429 and "from loopback;" in json.loads(r.read())["detail"]
        finally:
            conn.close()
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=20)
    assert "token refused" in err and "10.9.9." not in err  # the log names the peer, not the header


def test_4_a_killed_worker_is_replaced_and_health_says_degraded_meanwhile(service):
    base, proc = service["base"], service["proc"]
    workers = _until(lambda: _worker_pids(proc.pid), 30)
    assert len(workers) == 1
    assert _post(base + "/v1/plans", {"scene": "ball", **GOAL})[0] == 200
    os.kill(workers[0], signal.SIGKILL)
    assert _until(lambda: _get(base + "/v1/health")[1]["status"] == "degraded", 3, 0.05)
    # the next plan succeeds (on the replacement, once it is warm), and health heals
    status, body, _ = _post(base + "/v1/plans", {"scene": "ball", **GOAL})
    assert status == 200, body
    assert _until(lambda: _get(base + "/v1/health")[1]["status"] == "ok", 30)
    assert _worker_pids(proc.pid) and workers[0] not in _worker_pids(proc.pid)


def test_5_controller_restart_is_seen_without_anyone_posting(service):
    base = service["base"]
    assert _until(lambda: _get(base + "/v1/controller")[1]["connected"], 10)
    ctl = _get(base + "/v1/controller")[1]
    assert ctl["state"] is not None and ctl["sections"] is not None
    sim = service["sim"]
    sim.kill()
    sim.wait(10)
    down = _until(lambda: (lambda c: c if not c["connected"] else None)(_get(base + "/v1/controller")[1]), 5, 0.05)
    assert down, "the lost link is reported"
    assert down["state"] is None and down["sections"] is None, "no stale state"
    assert down["fault"] and down["fault"].count("cannot connect") <= 1
    # controller unavailable is one answer across routes: 503 with Retry-After
    status, body, headers = _post(base + "/v1/plans", {"scene": "ball", "start": "current", "mode": "goal",
                                                       "goal": {"tip": [0.15, 0.0, 1.0]}})
    assert (status, body["code"]) == (503, "CONTROLLER_UNAVAILABLE") and headers.get("retry-after")
    service["sim"] = _controller_sim(service["ctl_port"])
    t0 = time.monotonic()
    assert _until(lambda: _get(base + "/v1/controller")[1]["connected"], 8, 0.1), "reconnected in the background"
    assert time.monotonic() - t0 < 8
    up = _until(lambda: (lambda c: c if c["state"] else None)(_get(base + "/v1/controller")[1]), 3)
    assert up and up["feedback_age_s"] < 1.0


def test_4_workers_exit_when_the_service_is_killed(service):
    proc = service["proc"]
    family = _children(proc.pid)
    assert _worker_pids(proc.pid)
    proc.kill()
    proc.wait(10)
    _until(lambda: not [p for p in family if _alive(p)], 6)
    assert [p for p in family if _alive(p)] == [], [_cmdline(p) for p in family if _alive(p)]


def test_3_4_a_plan_past_its_bound_is_killed_and_memory_is_bounded():
    """The pool itself: a job past its timeout is killed with its worker (which is replaced), and a
    job that needs more than the worker's address-space bound fails cleanly (RLIMIT_AS)."""
    import asyncio

    from trunkplan.service.errors import Problem
    from trunkplan.service.jobs import PlanPool

    async def run() -> None:
        pool = PlanPool(1, 0, 1, memory_mb=4096)
        pool.start()
        try:
            assert await pool.submit(len, "abc", timeout=120) == 3  # waits for the warm worker
            before = pool.pids()
            t0 = time.monotonic()
            with pytest.raises(Problem) as err:
                await pool.submit(time.sleep, 60, timeout=1.0)
            assert err.value.code == "TIMED_OUT" and time.monotonic() - t0 < 3.0
            assert not _alive(before[0]), "the stuck worker was killed"
            with pytest.raises(Problem) as err:
                await pool.submit(bytearray, 8 << 30, timeout=60)  # 8 GiB > 4 GiB
            assert err.value.code == "OUT_OF_MEMORY"
            assert await pool.submit(len, "abcd", timeout=120) == 4  # a fresh worker took over
            assert before[0] not in pool.pids()
        finally:
            pool.shutdown()

    asyncio.run(run())
