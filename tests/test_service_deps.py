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
