"""The shipped deployment (deploy/): the compose topology and the balancer's configuration.

The compose deployment is never run here (this machine has the docker client but no Docker engine);
the same topology runs as processes in tests/test_cluster_service.py, with this nginx.conf (only its
addresses replaced). These tests check what that one cannot: the compose file against the Compose
Specification's JSON schema (tests/data/compose-spec.json: schema/compose-spec.json of the
compose-spec/compose-spec repository, commit 170098ba, Apache-2.0), its wiring, and ``nginx -t`` on the
shipped nginx.conf. (``docker compose config`` is not tested: this machine's docker client has no
compose plugin, so such a test could never run here.)
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml
from _deploy_conf import DEPLOY, NGINX_CONF, render_nginx_conf

SCHEMA = Path(__file__).parent / "data" / "compose-spec.json"


@pytest.fixture(scope="module")
def compose():
    return yaml.safe_load((DEPLOY / "compose.yaml").read_text())


def test_compose_file_matches_the_compose_specification_schema(compose):
    jsonschema = pytest.importorskip("jsonschema")
    validator = jsonschema.Draft7Validator(json.loads(SCHEMA.read_text()))
    errors = [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in validator.iter_errors(compose)]
    assert errors == []
    # the schema is not a rubber stamp: a misspelt key and a wrong type are refused
    bad = {**compose, "services": {**compose["services"], "nginx": {**compose["services"]["nginx"], "portz": []}}}
    assert any("'portz'" in e.message for e in validator.iter_errors(bad))
    bad = {**compose, "services": {**compose["services"], "api1": {**compose["services"]["api1"], "depends_on": 3}}}
    assert list(validator.iter_errors(bad))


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


def test_nginx_accepts_the_shipped_conf(tmp_path):
    """``nginx -t`` on deploy/nginx.conf with only its addresses replaced (api1/api2 resolve in compose only)."""
    conf = NGINX_CONF.read_text()
    assert "server api1:8000" in conf and "server api2:8000" in conf
    if shutil.which("nginx") is None:
        pytest.skip("nginx is not installed (.ci/run installs it): its syntax check SKIPPED")
    (tmp_path / "nginx.conf").write_text(render_nginx_conf("127.0.0.1:1", "127.0.0.1:2", "127.0.0.1:3"))
    r = subprocess.run(["nginx", "-t", "-p", str(tmp_path), "-c", str(tmp_path / "nginx.conf"),
                        "-g", f"pid {tmp_path / 'nginx.pid'};"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "syntax is ok" in r.stderr and "test is successful" in r.stderr
    # and nginx -t is not a rubber stamp: a broken copy is refused
    (tmp_path / "broken.conf").write_text((tmp_path / "nginx.conf").read_text().replace("upstream trunkplan_api {",
                                                                                         "upstream trunkplan_api"))
    r = subprocess.run(["nginx", "-t", "-p", str(tmp_path), "-c", str(tmp_path / "broken.conf"),
                        "-g", f"pid {tmp_path / 'nginx.pid'};"], capture_output=True, text=True, timeout=60)
    assert r.returncode != 0


def test_render_replaces_exactly_the_address_lines():
    shipped = NGINX_CONF.read_text()
    out = render_nginx_conf("10.0.0.1:1", "10.0.0.2:2", "127.0.0.1:9")
    diff = [(a, b) for a, b in zip(shipped.splitlines(), out.splitlines(), strict=True) if a != b]
    assert len(diff) == 3
    with pytest.raises(ValueError, match="listen 8080"):
        render_nginx_conf("a:1", "b:2", "c:3", text=shipped.replace("listen 8080;", "listen 8081;"))


def test_the_image_build_context_leaves_out_secrets_and_the_checkout_state():
    """deploy/Dockerfile copies the repository root (``COPY . /src/trunkplan``) and then ``pip install``s it,
    as README's install does; .dockerignore keeps the secrets (a COPY layer outlives a later ``rm``),
    .git and a CI virtual environment out of the image."""
    dockerfile = (DEPLOY / "Dockerfile").read_text()
    assert "COPY . /src/trunkplan" in dockerfile and 'pip install "/src/trunkplan[ray]"' in dockerfile
    ignored = (DEPLOY.parent / ".dockerignore").read_text().split()
    assert {"deploy/secrets", ".git", ".ci-venv", "**/__pycache__"} <= set(ignored)
    # what the install needs stays in the context
    for needed in ("pyproject.toml", "README.md", "__init__.py", "scenes", "service", "cluster"):
        assert needed not in ignored and (DEPLOY.parent / needed).exists()
