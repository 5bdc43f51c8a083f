"""deploy/nginx.conf as the tests run it: the shipped file with only its addresses replaced.

The compose deployment's balancer reaches the replicas as ``api1:8000``/``api2:8000`` and listens on
``8080``; on loopback the replicas are ``127.0.0.1`` ports. :func:`render_nginx_conf` replaces exactly
those three lines (each must occur once, else it raises: a changed file cannot silently go
untested), so the configuration nginx runs in tests/test_cluster_service.py, and checks with
``nginx -t`` in tests/test_deploy.py, is the shipped one.
"""

from __future__ import annotations

from pathlib import Path

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"
NGINX_CONF = DEPLOY / "nginx.conf"
SHIPPED = {"api1": "server api1:8000", "api2": "server api2:8000", "listen": "listen 8080;"}


def render_nginx_conf(api1: str, api2: str, listen: str, text: str | None = None) -> str:
    """The shipped nginx.conf with the replicas at ``api1``/``api2`` (HOST:PORT) and listening on ``listen``."""
    text = NGINX_CONF.read_text() if text is None else text
    for key, new in (("api1", f"server {api1}"), ("api2", f"server {api2}"), ("listen", f"listen {listen};")):
        old = SHIPPED[key]
        if text.count(old) != 1:
            raise ValueError(f"deploy/nginx.conf has {text.count(old)} occurrences of {old!r}, expected one")
        text = text.replace(old, new)
    return text
