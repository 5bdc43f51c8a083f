"""The shipped deployment (deploy/): the compose topology and the balancer's configuration.

Docker is not run here; the same topology runs as processes in tests/test_cluster_service.py (with this
nginx.conf). These tests check what that one cannot: the compose file's wiring.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

DEPLOY = Path(__file__).parent.parent / "deploy"


@pytest.fixture(scope="module")
def compose():
    return yaml.safe_load((DEPLOY / "compose.yaml").read_text())


def test_compose_has_the_issue_topology(compose):
    services = compose["services"]
    assert {"postgres", "ray-head", "ray-worker", "api1", "api2", "nginx", "migrate"} == set(services)
    for name in ("api1", "api2"):
        api = services[name]
        assert "--planner ray --ray-address ray-head:6379" in api["command"]
        assert "TRUNKPLAN_DATABASE_URL=" in api["command"] and "@postgres:5432/" in api["command"]
        assert api["depends_on"]["migrate"] == {"condition": "service_completed_successfully"}
    head = services["ray-head"]["command"]
    assert "--head" in head and "--include-dashboard false" in head
    assert "--address ray-head:6379" in services["ray-worker"]["command"]
    # token authentication on every Ray node and client
    for name in ("ray-head", "ray-worker", "api1", "api2"):
        env = services[name]["environment"]
        assert env["RAY_AUTH_MODE"] == "token" and env["RAY_AUTH_TOKEN_PATH"] == "/run/secrets/ray_token"
    # only the balancer publishes a port
    assert [n for n, s in services.items() if "ports" in s] == ["nginx"]
    assert services["nginx"]["volumes"] == ["./nginx.conf:/etc/nginx/nginx.conf:ro"]
    assert (DEPLOY / compose["services"]["api1"]["build"]["dockerfile"].removeprefix("deploy/")).is_file()


def test_nginx_conf_balances_both_replicas(tmp_path):
    conf = (DEPLOY / "nginx.conf").read_text()
    assert "server api1:8000" in conf and "server api2:8000" in conf
    if shutil.which("nginx") is None:
        pytest.skip("nginx is not installed: its syntax check SKIPPED")
    local = conf.replace("api1:8000", "127.0.0.1:1").replace("api2:8000", "127.0.0.1:2")
    (tmp_path / "nginx.conf").write_text(local.replace("listen 8080;", "listen 127.0.0.1:1;"))
    r = subprocess.run(["nginx", "-t", "-p", str(tmp_path), "-c", str(tmp_path / "nginx.conf"),
                        "-g", f"pid {tmp_path / 'nginx.pid'};"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
