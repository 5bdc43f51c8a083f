"""Large request bodies and hardware streaming do not overlap (README, "Hardware first").

Parsing a JSON body holds the interpreter lock for the whole call (0.2 s for 3 MB of numbers), and
the executor streams from a thread of the service's process: before the gate, a client posting a
few megabytes to the open planning route during an execution made the controller's 100 ms
watchdog hold the trunk (WATCHDOG, or "no feedback ... controller stall"), every time.
"""

from __future__ import annotations

import json
import shutil
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from _serve_helpers import Serve
from fastapi.testclient import TestClient
from trunkplan.service.app import create_app
from trunkplan.service.limits import StreamingGate
from trunkplan.service.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
#: 3 MB of numbers in a planning request: refused (422) once parsed, but parsed first
JUNK = json.dumps({"scene": "fig1-hold-tip", "query": "hold-tip-bend-section-2", "junk": [1.5] * 600_000}).encode()


def _post_raw(base: str, path: str, data: bytes, timeout: float = 60.0) -> int:
    req = urllib.request.Request(base + path, data=data, method="POST", headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code


@pytest.mark.slow
def test_an_execution_streams_through_clients_posting_megabytes(tmp_path):
    # no per-client plan rate limit in the way (a fast machine posts more than its burst of 30)
    serve = Serve(env={"TRUNKPLAN_DATA_DIR": str(tmp_path / "data"), "TRUNKPLAN_PLAN_RATE_PER_S": "1000",
                       "TRUNKPLAN_PLAN_BURST": "100000"}).start()
    try:
        status, plan = serve.request("POST", "/v1/plans", {"scene": "fig1-hold-tip", "query": "hold-tip-bend-section-2",
                                                            "start": "current", "seed": 1})
        assert status == 200 and plan["status"] == "SUCCESS", plan
        stop, answers = threading.Event(), []

        def spam():  # as fast as the server answers: 3 MB bodies, one after another
            while not stop.is_set():
                sent = time.monotonic()
                answers.append((sent, _post_raw(serve.base, "/v1/plans", JUNK), time.monotonic()))

        spammers = [threading.Thread(target=spam, daemon=True) for _ in range(2)]
        for th in spammers:
            th.start()
        time.sleep(0.5)  # bodies are being parsed when the execution starts
        started = time.monotonic()
        status, ex = serve.request("POST", "/v1/executions", {"plan_id": plan["id"], "rate_hz": 100})
        assert status == 202, ex
        while True:
            _, rec = serve.get(f"/v1/executions/{ex['id']}")
            if rec["status"] not in ("PENDING", "RUNNING"):
                break
            time.sleep(0.05)
        ended = time.monotonic()
        time.sleep(0.3)
        stop.set()
        for th in spammers:
            th.join(timeout=60)
    finally:
        serve.stop()
    assert (rec["status"], rec["code"]) == ("SUCCEEDED", "OK"), rec["detail"]
    assert rec["max_tracking_error"] < 0.01
    # the clients were posting all along: some of their bodies arrived while it streamed, and every
    # one was answered as the route answers it (422: the junk field), none lost or 5xx
    overlapping = [a for a in answers if a[0] < ended and a[2] > started]
    assert overlapping, answers
    assert {code for _, code, _ in answers} == {422}, answers


@pytest.fixture
def gated(tmp_path):
    d = tmp_path / "scenes"
    shutil.copytree(ROOT / "scenes" / "robots", d / "robots")
    app = create_app(Settings(scenes_dir=d, data_dir=tmp_path / "data", streaming_body_bytes=4096))
    flag = threading.Event()
    gate = app.state.streaming_gate
    gate.streaming, gate.wait_s = flag.is_set, 0.3  # the link's "an execution is streaming", by hand
    with TestClient(app) as c:
        yield c, flag, gate


BIG = json.dumps({"tip": [0.1, 0.0, 0.8], "pad": [0] * 4000}).encode()  # over 4096 bytes, invalid (pad)
SMALL = json.dumps({"tip": [0.1, 0.0, 0.8], "pad": [0]}).encode()


def _post(c, data: bytes):
    return c.post("/v1/kinematics/endpoints", content=data, headers={"content-type": "application/json"})


def test_a_large_body_waits_for_the_streaming_then_is_refused_503_naming_the_body(gated):
    c, flag, gate = gated
    assert _post(c, BIG).status_code == 422  # not streaming: parsed and answered by the route
    flag.set()
    t = time.monotonic()
    r = _post(c, BIG)
    assert time.monotonic() - t >= 0.3  # it waited the gate's wait_s for the streaming to end
    assert r.status_code == 503 and r.headers["retry-after"] == "2"
    body = r.json()
    assert (body["code"], body["field"]) == ("BUSY_STREAMING", "body")
    assert "4096 bytes" in body["detail"] and "streaming" in body["detail"]
    assert _post(c, SMALL).status_code == 422  # a small body is parsed meanwhile
    assert gate.refused == 1 and gate.in_flight == 0


def test_a_large_body_goes_through_once_the_streaming_ends(gated):
    c, flag, gate = gated
    gate.wait_s = 5.0
    flag.set()
    t = time.monotonic()  # before the timer: the streaming ends at least 0.2 s after t
    threading.Timer(0.2, flag.clear).start()
    r = _post(c, BIG)
    assert r.status_code == 422 and r.json()["code"] == "INVALID_REQUEST"  # the route's own answer
    assert 0.2 <= time.monotonic() - t < 5.0
    assert gate.in_flight == 0


def test_streaming_waits_for_large_bodies_in_flight():
    gate = StreamingGate(lambda: False)
    gate.enter()
    t = time.monotonic()
    assert gate.wait_quiet(0.1) is False and time.monotonic() - t >= 0.1
    threading.Timer(0.1, gate.leave).start()
    assert gate.wait_quiet(5.0) is True
    assert gate.wait_quiet(0.0) is True
    scope = {"state": {"streaming_gate_counted": True}}
    gate.enter()
    gate.release(scope)  # a route's own parsed body no longer counts
    gate.release(scope)  # once
    assert gate.in_flight == 0
