"""Choosing the planner backend: settings, serve flags, and what health says (no cluster needed)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from fastapi.testclient import TestClient
from trunkplan.service.app import create_app
from trunkplan.service.settings import Settings


def test_health_reports_the_local_planner_and_its_state():
    with TestClient(create_app(Settings(pool_size=1, queue_size=3))) as client:
        body = client.get("/v1/health").json()
    assert body["planner"] == {**body["planner"], "kind": "local", "state": "running", "workers": 1,
                               "capacity": 4, "pending": 0}


@pytest.mark.parametrize("address", ["auto", "10.0.0.5:6379", "ray://head.lab:10001", "[::1]:6379"])
def test_ray_addresses_accepted(address):
    assert Settings(planner="ray", ray_address=address).ray_address == address


@pytest.mark.parametrize("address", ["head", "http://head:6379", "head:port", "a b:1"])
def test_bad_ray_address_names_the_field(address):
    with pytest.raises(ValueError, match="ray_address"):
        Settings(ray_address=address)


def _serve(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "trunkplan.cli", "serve", *args], capture_output=True, text=True,
                          timeout=60)


def test_serve_with_an_unreachable_ray_cluster_exits_with_one_sentence():
    r = _serve("--planner", "ray", "--ray-address", "127.0.0.1:1", "--port", "1")
    assert r.returncode == 2
    assert "cannot connect to the Ray cluster at 127.0.0.1:1 (--ray-address)" in r.stderr
    assert "Traceback" not in r.stderr


def test_serve_rejects_an_unknown_planner():
    r = _serve("--planner", "celery")
    assert r.returncode == 2 and "--planner" in r.stderr and "Traceback" not in r.stderr
