"""HTTP API: health, kinematics, robots, scenes, errors as problem+json."""

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from trunkplan import kinematics
from trunkplan.service.app import create_app
from trunkplan.service.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
GOAL = {"tip": [0.1, 0.05, 0.8], "links": [0.36, 0.31, 0.27], "r1": 0.626, "theta1": -3.0, "theta2": -3.0}


@pytest.fixture
def scenes_dir(tmp_path):
    d = tmp_path / "scenes"
    shutil.copytree(ROOT / "scenes" / "robots", d / "robots")
    return d


@pytest.fixture
def client(scenes_dir, tmp_path):
    with TestClient(create_app(Settings(scenes_dir=scenes_dir, data_dir=tmp_path / "data"))) as c:
        yield c


def assert_problem(r, status, code, field=None):
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    body = r.json()
    assert {"type", "title", "status", "detail", "code"} <= body.keys()
    assert body["status"] == status and body["code"] == code
    if field is not None:
        assert body.get("field") == field, body
    assert "Traceback" not in r.text
    return body


def test_health(client):
    r = client.get("/v1/health")
    assert r.status_code == 200 and r.json()["status"] == "ok"


def test_endpoints_route_matches_library(client):
    r = client.post("/v1/kinematics/endpoints", json=GOAL)
    assert r.status_code == 200
    body = r.json()
    ends = np.array(body["endpoints"])
    assert np.allclose(np.linalg.norm(np.diff(np.vstack([np.zeros(3), ends]), axis=0), axis=1), GOAL["links"])
    assert np.linalg.norm(ends[1]) == pytest.approx(GOAL["r1"])
    assert body["r1_bounds"] == pytest.approx(list(kinematics.r1_bounds(GOAL["tip"], GOAL["links"])))
    secs = [kinematics.Section(**s) for s in body["sections"]]
    assert np.allclose(kinematics.forward(secs).tip, GOAL["tip"])
    # written without a response model, the answer is still exactly the documented schema's
    from trunkplan.service.schemas import EndpointsResponse

    assert r.headers["content-type"] == "application/json"
    assert EndpointsResponse.model_validate(body).model_dump() == body


def test_forward_and_inverse_round_trip(client):
    secs = [{"s": 0.38, "kappa": 1.0, "phi": 0.3}, {"s": 0.33, "kappa": 2.0, "phi": 1.57}]
    f = client.post("/v1/kinematics/forward", json={"sections": secs, "dead_lengths": [0.03, 0.02]}).json()
    assert len(f["frames"]) == 2 and len(f["frames"][0]) == 4
    inv = client.post("/v1/kinematics/inverse",
                      json={"endpoints": f["boundaries"], "dead_lengths": [0.03, 0.02], "convention": "boundaries"})
    assert inv.status_code == 200
    for a, b in zip(secs, inv.json()["sections"], strict=True):
        assert b["s"] == pytest.approx(a["s"]) and b["kappa"] == pytest.approx(a["kappa"])
        assert math.isclose(b["phi"], a["phi"], abs_tol=1e-9)


@pytest.mark.parametrize(
    "body, field",
    [
        ({**GOAL, "tip": [float("nan"), 0, 1]}, "tip.0"),
        ({**GOAL, "tip": [0, 1]}, "tip"),
        ({**GOAL, "links": [0.3, -0.1, 0.2]}, "links.1"),
        ({**GOAL, "r1": "far"}, "r1"),
        ({k: v for k, v in GOAL.items() if k != "theta2"}, "theta2"),
        ({**GOAL, "extra": 1}, "extra"),
    ],
)
def test_bad_input_names_the_field(client, body, field):
    import json

    r = client.post("/v1/kinematics/endpoints", content=json.dumps(body), headers={"content-type": "application/json"})
    assert_problem(r, 422, "INVALID_REQUEST", field)


def test_unreachable_and_out_of_bounds(client):
    assert_problem(client.post("/v1/kinematics/endpoints", json={**GOAL, "tip": [0, 0, 5]}), 422, "NO_IK_SOLUTION",
                   "tip")
    assert_problem(client.post("/v1/kinematics/endpoints", json={**GOAL, "r1": 0.1}), 422, "INVALID_GOAL", "r1")
    assert_problem(client.post("/v1/kinematics/inverse", json={"endpoints": [[0, 0, -1]]}), 422, "NO_IK_SOLUTION",
                   "endpoints[0]")


def test_malformed_json_and_size_limit(scenes_dir):
    with TestClient(create_app(Settings(scenes_dir=scenes_dir, max_body_bytes=2048))) as c:
        r = c.post("/v1/kinematics/endpoints", content=b'{"tip": [', headers={"content-type": "application/json"})
        assert_problem(r, 422, "MALFORMED_JSON", "body")
        r = c.post("/v1/kinematics/forward", content=b" " * 4096, headers={"content-type": "application/json"})
        assert_problem(r, 413, "PAYLOAD_TOO_LARGE")


def test_not_found_is_a_problem(client):
    assert_problem(client.get("/v1/nothing"), 404, "NOT_FOUND")


def test_robots(client):
    names = [r["name"] for r in client.get("/v1/robots").json()]
    assert "octarm-vi" in names
    doc = client.get("/v1/robots/octarm-vi").json()
    assert doc["format"] == "trunkplan-robot/1" and len(doc["sections"]) == 3
    assert_problem(client.get("/v1/robots/nope"), 404, "NOT_FOUND", "name")
    assert_problem(client.get("/v1/robots/bad%20name"), 422, "INVALID_NAME", "name")


SCENE = {
    "format": "trunkplan-scene/1",
    "name": "ball",
    "robot": "octarm-vi",
    "obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.05, "position": [0.3, 0.0, 0.6]}],
}


def test_put_scene_makes_revisions_and_rejects_invalid(client, scenes_dir):
    r = client.put("/v1/scenes/ball", json=SCENE)
    assert r.status_code == 201, r.text
    first = r.json()
    assert first["created"] is True and first["new_revision"] is True and first["revision"] == 1
    again = client.put("/v1/scenes/ball", json=SCENE)  # the same upload again (a CI job's): nothing new
    assert again.status_code == 200 and again.json() == {**first, "created": False, "new_revision": False}
    got = client.get("/v1/scenes/ball")
    assert got.json()["obstacles"][0]["radius"] == 0.05
    assert got.headers["scene-revision"] == "1" and got.headers["scene-hash"] == first["hash"]
    assert [s["name"] for s in client.get("/v1/scenes").json()] == ["ball"]
    assert not list(scenes_dir.glob("*.yaml"))   # scenes live in the store, not in the folder
    # an invalid upload changes nothing
    bad = {**SCENE, "obstacles": [{"name": "ball", "shape": "sphere", "radius": -1, "position": [0, 0, 1]}]}
    body = assert_problem(client.put("/v1/scenes/ball", json=bad), 422, "INVALID_SCENE")
    assert "radius" in body["detail"]
    assert [r["revision"] for r in client.get("/v1/scenes/ball/revisions").json()] == [1]
    # a new upload is revision 2 (200); revision 1 stays readable, with its own hash
    bigger = {**SCENE, "obstacles": [{**SCENE["obstacles"][0], "radius": 0.08}]}
    r2 = client.put("/v1/scenes/ball", json=bigger)
    assert r2.status_code == 200 and r2.json()["revision"] == 2 and r2.json()["hash"] != first["hash"]
    assert r2.json()["new_revision"] is True and r2.json()["created"] is False
    assert client.get("/v1/scenes/ball").json()["obstacles"][0]["radius"] == 0.08
    old = client.get("/v1/scenes/ball", params={"revision": 1})
    assert old.json()["obstacles"][0]["radius"] == 0.05 and old.headers["scene-hash"] == first["hash"]
    body = assert_problem(client.get("/v1/scenes/ball", params={"revision": 3}), 404, "NOT_FOUND", "revision")
    assert body["detail"] == "revision: scene 'ball' has no revision 3 (the latest is 2)"
    revs = client.get("/v1/scenes/ball/revisions").json()
    assert [(r["revision"], r["hash"], r["source"]) for r in revs] == [(1, first["hash"], "api"),
                                                                       (2, r2.json()["hash"], "api")]
    assert_problem(client.put("/v1/scenes/other", json=SCENE), 422, "INVALID_SCENE", "name")
    # a file's name is not a scene's: "ball.yaml" would be a scene other than "ball"
    body = assert_problem(client.put("/v1/scenes/ball.yaml", json={**SCENE, "name": "ball.yaml"}), 422,
                          "INVALID_NAME", "name")
    assert body["detail"] == "name: 'ball.yaml' ends in .yaml: a scene's name is its file's name without it ('ball')"
    body = assert_problem(client.get("/v1/scenes/ball.yaml"), 404, "NOT_FOUND", "name")
    assert body["detail"] == "name: no stored scene 'ball.yaml' (a scene's name has no .yaml: 'ball')"
    assert [s["name"] for s in client.get("/v1/scenes").json()] == ["ball"]


@pytest.mark.parametrize("name", ["..", "a..b", ".hidden", "a%2Fb", "a b"])
def test_scene_names_cannot_escape(client, scenes_dir, name):
    r = client.put(f"/v1/scenes/{name}", json=SCENE)
    assert r.status_code in (404, 422)
    assert r.headers["content-type"].startswith("application/problem+json")
    assert list(scenes_dir.parent.glob("*.yaml")) == []
    assert client.get("/v1/scenes").json() == []


def _bodies():
    """Request bodies of POST /v1/kinematics/endpoints, valid and not, with their content types."""
    json_ct = {"content-type": "application/json"}
    ok = json.dumps(GOAL)
    cases = [
        (ok, json_ct), (json.dumps({**GOAL, "dead_lengths": [0.03, 0.025, 0.02]}), json_ct),
        (json.dumps({**GOAL, "dead_lengths": None}), json_ct),
        ('{"tip": [0.1, 0.05, 0.8], "links": [0.36, 0.31, 0.27], "r1": 0.626, "theta1": -3, "theta2": -3}', json_ct),
        ('{"tip": [1e-1, 5E-2, 0.80000000000000004], "links": [0.36, 0.31, 0.27], "r1": 0.6260000000000001, '
         '"theta1": -3.0, "theta2": -3.0}', json_ct),
        (ok.replace('"r1": 0.626', '"r1": 0.5, "r1": 0.626'), json_ct),  # a repeated key: the last one
        ('  \n' + ok + '\n ', json_ct), (ok.replace('"tip"', '"\\u0074ip"'), json_ct),
        (ok.replace("0.626", "NaN"), json_ct), (ok.replace("0.626", "Infinity"), json_ct),
        (ok.replace("0.626", "1e400"), json_ct), (ok.replace("0.626", '"0.626"'), json_ct),
        (ok.replace("0.626", "true"), json_ct), (ok.replace("0.626", "null"), json_ct),
        (ok.replace("0.626", "2e6"), json_ct), (ok.replace('"links": [0.36', '"links": [-0.36'), json_ct),
        (ok.replace("[0.1, 0.05, 0.8]", "[0.1, 0.05]"), json_ct), (ok.replace("}", ', "extra": 1}'), json_ct),
        (json.dumps({k: v for k, v in GOAL.items() if k != "theta2"}), json_ct), ("[1, 2, 3]", json_ct),
        ('{"tip": [', json_ct), ("", json_ct), ("null", json_ct), (ok + "x", json_ct), (ok, {}),
        (ok, {"content-type": "text/plain"}), (ok, {"content-type": "application/json; charset=utf-8"}),
        (ok, {"content-type": "application/vnd.trunkplan+json"}),
        (json.dumps({**GOAL, "tip": [0, 0, 5]}), json_ct), (json.dumps({**GOAL, "r1": 0.1}), json_ct),
        (json.dumps({**GOAL, "tip": [0, 0, 0]}), json_ct),
    ]
    rng = np.random.default_rng(3)
    for _ in range(40):  # many-digit numbers: the two JSON parsers must give the same floats
        goal = {"tip": (rng.normal([0.1, 0.0, 0.8], 0.2)).tolist(), "links": rng.uniform(0.2, 0.4, 3).tolist(),
                "r1": float(rng.uniform(0.2, 0.8)), "theta1": float(rng.uniform(-3, 3)),
                "theta2": float(rng.uniform(-3, 3))}
        cases.append((json.dumps(goal), json_ct))
    return cases


def test_endpoints_validated_from_json_answers_as_fastapis_standard_route(scenes_dir, tmp_path, monkeypatch):
    # the hot route validates JSON bytes with pydantic-core; the reference app has the standard APIRoute
    # (json.loads, then validation): every answer, success or problem document, must be the same
    from fastapi.routing import APIRoute
    from trunkplan.service.routers import kinematics as kin

    fast_app = create_app(Settings(scenes_dir=scenes_dir, data_dir=tmp_path / "fast"))
    hot = kin.add_hot_routes
    monkeypatch.setattr(kin, "add_hot_routes", lambda app: hot(app, route_class=APIRoute))
    ref_app = create_app(Settings(scenes_dir=scenes_dir, data_dir=tmp_path / "ref"))
    assert any(isinstance(r, kin.ValidatedFromJSON) for r in fast_app.router.routes)
    assert not any(isinstance(r, kin.ValidatedFromJSON) for r in ref_app.router.routes)
    with TestClient(fast_app) as fast, TestClient(ref_app) as ref:
        statuses = set()
        for content, headers in _bodies():
            a = fast.post("/v1/kinematics/endpoints", content=content, headers=headers)
            b = ref.post("/v1/kinematics/endpoints", content=content, headers=headers)
            assert (a.status_code, a.headers["content-type"], a.content) == \
                (b.status_code, b.headers["content-type"], b.content), (content, headers)
            statuses.add(a.status_code)
        assert statuses == {200, 422}  # successes and errors were both compared
        assert fast_app.openapi()["paths"] == ref_app.openapi()["paths"]


def test_a_nul_in_the_url_is_a_422_on_every_backend(client):
    # PostgreSQL refuses a NUL in a string: these were 500s with a logged traceback there
    for path in ("/v1/plans/abc%00def", "/v1/executions/abc%00def", "/v1/executions/abc%00def/log",
                 "/v1/plans/abc%00def/setpoints", "/v1/executions?controller=a%00b", "/v1/plans?scene=abc%00def"):
        body = assert_problem(client.get(path), 422, "INVALID_REQUEST", "url")
        assert "NUL" in body["detail"]
    assert client.get("/v1/plans?scene=abc").status_code == 200
