"""Routes get their resources through FastAPI dependencies: nothing in a route reads ``app.state``,
and swapping a resource with ``dependency_overrides`` is all a test or a deployment needs."""

from __future__ import annotations

import re
from pathlib import Path

from fastapi.testclient import TestClient
from tests.test_service_basic import ROOT, assert_problem
from tests.view_helpers import self_motion_plan
from trunkplan.formats import robot_hash
from trunkplan.service.app import create_app
from trunkplan.service.catalog import Catalog
from trunkplan.service.controller_link import ControllerLink
from trunkplan.service.deps import get_link, get_plan_store, get_store
from trunkplan.service.records import PlanEntries
from trunkplan.service.settings import Settings
from trunkplan.store import open_store

SERVICE = Path(__file__).resolve().parents[1] / "service"


def test_only_deps_and_app_touch_app_state():
    readers = sorted(p.relative_to(SERVICE).as_posix() for p in SERVICE.rglob("*.py")
                     if re.search(r"\bapp\.state\b", p.read_text(encoding="utf-8")))
    assert readers == ["app.py", "deps.py"]


def test_store_and_controller_link_are_overridable_dependencies(tmp_path):
    catalog = Catalog(ROOT / "scenes")
    robot = catalog.robot("octarm-vi")
    store = open_store(data_dir=tmp_path / "other")   # not the app's own store
    plan = self_motion_plan(robot)
    plan["id"] = "handmade"
    store.put_plan(request={}, result=plan, robot_hash=robot_hash(robot))
    link = ControllerLink(robot, "sim://", store)  # the in-process backend instead of the app's own simulator
    link.open()
    app = create_app(Settings(scenes_dir=ROOT / "scenes", pool_size=1, data_dir=tmp_path / "app"))
    app.dependency_overrides[get_store] = lambda: store
    app.dependency_overrides[get_plan_store] = lambda: PlanEntries(store)
    app.dependency_overrides[get_link] = lambda: link
    try:
        with TestClient(app) as client:
            r = client.get("/v1/plans/handmade/setpoints", params={"rate_hz": 20})
            assert r.status_code == 200, r.text
            rows = r.text.strip().split("\n")
            assert len(rows) == round(plan["metrics"]["duration"] * 20) + 1
            status = client.get("/v1/controller").json()
            assert status["url"] == "sim://" and status["connected"] and not status["embedded"]
            r = client.post("/v1/executions", json={"plan_id": "handmade", "rate_hz": 50})
            assert r.status_code == 202, r.text
            assert link.get(r.json()["id"]).plan_id == "handmade"  # the execution registry is the override's
            assert store.get_execution(r.json()["id"]).plan_id == "handmade"   # recorded in the override store
            assert_problem(client.get("/v1/executions/none"), 404, "NOT_FOUND", "execution_id")
    finally:
        link.close()
        store.close()


def test_an_executions_end_the_database_refused_is_stored_once_it_is_back():
    # a full disk (or PostgreSQL restarting) at the end of an execution kept it RUNNING in the
    # database for the process's life, and a restart then called the success a crash
    import time
    from types import SimpleNamespace

    from trunkplan.formats import load_robot
    from trunkplan.service.controller_link import ControllerLink, Execution

    class Refusing:
        def __init__(self):
            self.refusals, self.ended = 2, []

        def flush_log(self, timeout):
            return True

        def finish_execution(self, execution_id, **end):
            if self.refusals:
                self.refusals -= 1
                raise OSError("database or disk is full")
            self.ended.append((execution_id, end["status"]))
            return SimpleNamespace(status=end["status"], summary=end["summary"])

    store = Refusing()
    link = ControllerLink(load_robot("octarm-vi"), None, store)
    record = SimpleNamespace(status="SUCCEEDED", code="OK", detail="done", to_dict=lambda: {"setpoints_sent": 3})
    ex = Execution("e1", "p1", 100.0, executor=SimpleNamespace(record=record))
    link._on_event(ex, {"type": "final"})
    deadline = time.monotonic() + 10
    while not store.ended:
        assert time.monotonic() < deadline, "the end was not stored again"
        time.sleep(0.05)
    assert store.ended == [("e1", "SUCCEEDED")] and not link._unstored
    assert ex.events[-1]["type"] == "final"  # followers heard the end at once


def test_a_lease_the_database_cannot_renew_does_not_cancel_a_running_stream():
    # only a lease seen held by another process stops the stream (the controller refuses a second
    # client anyway); an outage of the database alone does not (README: "the stream goes on")
    from types import SimpleNamespace

    from trunkplan.formats import load_robot
    from trunkplan.service.controller_link import ControllerLink

    link = ControllerLink(load_robot("octarm-vi"), None, store=None)
    canceled = []
    link.current = SimpleNamespace(done=False, id="e1", executor=SimpleNamespace(
        cancel=lambda reason=None: canceled.append(reason), wait=lambda timeout=None: None))
    link.lease = SimpleNamespace(owner="me", lease=SimpleNamespace(owner="me"))
    link._lease_changed(False)
    assert canceled == []
    link.lease.lease = SimpleNamespace(owner="someone-else", address="http://elsewhere:8000")
    link._lease_changed(False)
    assert canceled == ["the controller's lease was taken by another trunkplan process"]
