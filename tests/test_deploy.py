"""The shipped deployment (deploy/): the compose topology and the balancer's configuration.

The compose deployment is never run here (this machine has the docker client but no Docker engine);
the same topology runs as processes in tests/test_cluster_service.py, with this nginx.conf (only its
addresses replaced). These tests check what that one cannot: the compose file against the Compose
Specification's JSON schema (tests/data/compose-spec.json: schema/compose-spec.json of the
compose-spec/compose-spec repository, commit 170098ba, Apache-2.0), its wiring, and, where the docker
client has its compose plugin, ``docker compose config`` (which needs no daemon); ``nginx -t`` on the
shipped nginx.conf.
"""

from __future__ import annotations

import json
import os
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


def _compose_plugin() -> str | None:
    """Why ``docker compose`` cannot be run here, or None when it can."""
    if shutil.which("docker") is None:
        return "the docker client is not installed"
    r = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True, timeout=60)
    if r.returncode != 0:
        return f"the docker client has no compose plugin ({(r.stderr or r.stdout).strip().splitlines()[0]})"
    return None


@pytest.fixture
def deploy_copy(tmp_path):
    """deploy/ copied with throwaway secrets (`config` reads the compose file and the secret paths, no daemon)."""
    why = _compose_plugin()
    if why:
        pytest.skip(f"{why}: `docker compose config` SKIPPED (the schema test above still checks the file)")
    folder = tmp_path / "deploy"
    shutil.copytree(DEPLOY, folder, ignore=shutil.ignore_patterns("secrets"))
    (folder / "secrets").mkdir()
    for name in ("ray_token", "postgres_password"):
        (folder / "secrets" / name).write_text("not-a-real-secret\n")
    return folder


def test_docker_compose_config_accepts_the_file(deploy_copy):
    env = {**os.environ, "TRUNKPLAN_API_TOKEN": "t" * 16}  # the user's HOME: the plugin may live in ~/.docker
    r = subprocess.run(["docker", "compose", "-f", str(deploy_copy / "compose.yaml"), "config", "--format", "json"],
                       capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    model = json.loads(r.stdout)
    services = model["services"]
    assert set(services) == {"postgres", "ray-head", "ray-worker", "api1", "api2", "nginx", "migrate"}
    # `$$` is a literal `$` for the container's shell; the token came from the environment
    assert "$(cat /run/secrets/postgres_password)" in " ".join(services["api1"]["command"])
    assert services["api2"]["environment"]["TRUNKPLAN_API_TOKEN"] == "t" * 16
    assert [p["published"] for p in services["nginx"]["ports"]] == ["8080"]
    assert model["secrets"]["ray_token"]["file"] == str(deploy_copy / "secrets" / "ray_token")
    # without the API token the file refuses to render, naming the variable
    del env["TRUNKPLAN_API_TOKEN"]
    r = subprocess.run(["docker", "compose", "-f", str(deploy_copy / "compose.yaml"), "config"],
                       capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode != 0 and "TRUNKPLAN_API_TOKEN" in r.stderr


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
