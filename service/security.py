"""Bearer tokens (README "Threat model"): who may write, plan and command hardware.

* ``TRUNKPLAN_API_TOKEN`` (the operator token) is needed for every write: executions and their
  cancel, scene PUT and DELETE, anything that changes stored state.
* ``TRUNKPLAN_PLAN_TOKEN`` (optional, read/plan-only) is accepted for planning, never for writes.
* Planning (``POST /v1/plans``) and reads stay open when the service listens on loopback and no
  plan token is set (rate limited per client); on any other address, or once a plan token is
  set, planning needs one of the two tokens.

Tokens are compared in constant time (:func:`hmac.compare_digest`). A client that presents
:data:`MAX_FAILURES` wrong or missing tokens within :data:`WINDOW_S` is answered 429 with
Retry-After, without any comparison, until its back-off has passed; failures are logged.
"""

from __future__ import annotations

import functools
import hmac
import ipaddress
import logging
import re
import threading
import time
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from .deps import get_app_settings, get_auth_failures, get_plan_limiter
from .errors import Problem, problem_response, route_methods
from .settings import Settings

log = logging.getLogger("trunkplan.service")
bearer = HTTPBearer(auto_error=False, description="the operator token (TRUNKPLAN_API_TOKEN) for writes; the plan "
                    "token (TRUNKPLAN_PLAN_TOKEN) or the operator token for planning when planning is guarded")

MAX_FAILURES = 5  #: wrong or missing tokens from one client within WINDOW_S before back-off (default)
WINDOW_S = 60.0
BACKOFF_S = 30.0  #: the first back-off; it doubles with each further failure, up to MAX_BACKOFF_S
MAX_BACKOFF_S = 600.0
MAX_CLIENTS = 10000  #: clients the back-off remembers at most (those blocked are kept until their back-off ends)


class FailureTracker:
    """Per-client count of authentication failures, and the back-off they earn."""

    def __init__(self, max_failures: int = MAX_FAILURES) -> None:
        self.max_failures = max_failures
        self._lock = threading.Lock()
        self._fails: dict[str, list[float]] = {}
        self._blocked: dict[str, float] = {}

    def blocked_for(self, client: str, now: float) -> float:
        with self._lock:
            until = self._blocked.get(client, 0.0)
            return max(0.0, until - now)

    def fail(self, client: str, now: float) -> None:
        with self._lock:
            recent = [t for t in self._fails.get(client, []) if now - t < WINDOW_S] + [now]
            self._fails[client] = recent
            if len(recent) >= self.max_failures:
                backoff = min(MAX_BACKOFF_S, BACKOFF_S * 2 ** min(10, len(recent) - self.max_failures))
                self._blocked[client] = now + backoff
            if len(self._fails) > MAX_CLIENTS:
                self._forget(now, keep=client)

    def _forget(self, now: float, keep: str) -> None:
        """Bounded memory, down to half the bound (so the scans are rare): forget clients whose
        failures have aged out and who are not blocked; then the oldest of the unblocked; then, if
        the blocked alone are too many, those whose back-off ends first. A blocked client goes
        last (else failing from many addresses would clear one's block), and never ``keep``, the
        client that just failed."""
        target = MAX_CLIENTS // 2
        for k in [k for k, ts in self._fails.items() if now - ts[-1] >= WINDOW_S and self._blocked.get(k, 0) <= now]:
            del self._fails[k]
            self._blocked.pop(k, None)
        unblocked = [k for k in self._fails if self._blocked.get(k, 0.0) <= now and k != keep]
        blocked = sorted((k for k in self._fails if self._blocked.get(k, 0.0) > now and k != keep),
                         key=lambda k: self._blocked[k])
        for k in (unblocked + blocked)[:max(0, len(self._fails) - target)]:
            del self._fails[k]
            self._blocked.pop(k, None)

    def succeed(self, client: str) -> None:
        with self._lock:
            self._fails.pop(client, None)
            self._blocked.pop(client, None)


def client_of(request: Request) -> str:
    """The client the back-off, the plan rate limit and the log lines count: the peer's address,
    with every loopback address one client ("loopback": a local process can bind any of
    127.0.0.0/8) and an IPv6 address its /64 (what one host is given)."""
    return client_key(request.client.host if request.client is not None else None)


@functools.lru_cache(maxsize=4096)
def client_key(host: str | None) -> str:
    if not host:
        return "unknown"
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        return host[:64]  # not an address (a test client's name)
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    if ip.is_loopback:
        return "loopback"
    if ip.version == 6:
        return str(ipaddress.ip_network(f"{ip}/64", strict=False))
    return str(ip)


def _matches(given: str, secret) -> bool:
    return secret is not None and hmac.compare_digest(given.encode(), secret.get_secret_value().encode())


def _method(conn) -> str:
    return conn.scope.get("method") or "WEBSOCKET"


def _path(conn) -> str:
    """The request's path for a log line: control characters (a %0a of the URL) cannot forge lines."""
    return re.sub(r"[\x00-\x1f\x7f]", "?", conn.url.path)[:200]


def _check(request: Request, settings: Settings, credentials, *, plan_ok: bool, what: str) -> None:
    tracker, client, now = get_auth_failures(request), client_of(request), time.monotonic()
    wait = tracker.blocked_for(client, now)
    if wait > 0 and _stop_with_the_token(request, settings, credentials):
        return  # stopping the trunk is never refused to the operator (other clients on loopback share an address)
    if wait > 0:
        raise Problem(429, "TOO_MANY_FAILURES", f"Authorization: too many failed attempts from {client}; retry in "
                      f"{wait:.0f} s", field="Authorization", headers={"Retry-After": str(max(1, round(wait)))})
    if credentials is None or credentials.scheme.lower() != "bearer":
        tracker.fail(client, now)
        log.warning("auth: %s %s from %s: no bearer token", _method(request), _path(request), client)
        raise Problem(401, "UNAUTHORIZED", f"Authorization: a bearer token is required to {what}",
                      field="Authorization", headers={"WWW-Authenticate": "Bearer"})
    given = credentials.credentials
    ok = _matches(given, settings.api_token) or (plan_ok and _matches(given, settings.plan_token))
    if not ok:
        tracker.fail(client, now)
        log.warning("auth: %s %s from %s: token refused", _method(request), _path(request), client)
        extra = "" if plan_ok or not _matches(given, settings.plan_token) else " (the plan token cannot write)"
        raise Problem(403, "FORBIDDEN", f"Authorization: the bearer token is not valid to {what}{extra}",
                      field="Authorization")
    tracker.succeed(client)


#: The requests that stop motion: an execution's cancel.
_STOP = re.compile(r"^/v1/executions/[^/]+/cancel$")


def _stop_with_the_token(request, settings: Settings, credentials) -> bool:
    """A cancel carrying the operator token. The back-off blocks a client address, and every
    process on a machine shares 127.0.0.1: five bad tokens from any of them would otherwise refuse
    the operator's cancel while the trunk moves. Without the token a cancel gets the 429 as before."""
    return (getattr(request, "method", None) == "POST" and bool(_STOP.match(request.url.path))
            and credentials is not None and credentials.scheme.lower() == "bearer"
            and _matches(credentials.credentials, settings.api_token))


def _credentials(header: str) -> HTTPAuthorizationCredentials | None:
    """The bearer credentials of an ``Authorization`` header, as :data:`bearer` reads them."""
    from fastapi.security.utils import get_authorization_scheme_param

    scheme, given = get_authorization_scheme_param(header)
    if not (header and scheme and given):
        return None
    return HTTPAuthorizationCredentials(scheme=scheme, credentials=given)


def check_operator(conn, what: str) -> None:
    """The operator token of a connection that is not a route's request (the live WebSocket, the
    :class:`TokenFirst` middleware): the same back-off, log lines and problems as :func:`require_token`."""
    settings = get_app_settings(conn)
    if settings.api_token is None:
        return
    _check(conn, settings, _credentials(conn.headers.get("authorization", "")), plan_ok=False, what=what)


class TokenFirst:
    """ASGI middleware: a write's token is checked before its body is read or parsed.

    The routes that need the operator token declare it (:func:`require_token`), but FastAPI reads
    and parses a body before it runs a route's dependencies: without this, a write without a token
    and with malformed JSON would be answered 422, and neither logged nor counted for the back-off.
    The writes are the operations whose OpenAPI entry names the bearer scheme.
    """

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope["method"] not in ("GET", "HEAD", "OPTIONS"):
            request = Request(scope)
            if get_app_settings(request).api_token is not None and _guarded(request):
                try:
                    check_operator(request, "change stored state or command hardware")
                except Problem as p:
                    return await problem_response(p)(scope, receive, send)
        return await self.app(scope, receive, send)


def _guarded(request: Request) -> bool:
    """Whether the request's method and path are a write that needs the operator token (its
    OpenAPI operation names the bearer scheme)."""
    path, method = request.url.path, request.method
    return any(method in methods and pattern.match(path)
               for pattern, methods in route_methods(request, "guarded writes", lambda op: bool(op.get("security"))))


def require_token(
    request: Request,
    settings: Annotated[Settings, Depends(get_app_settings)],
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> None:
    """Writes: the operator token (when one is set)."""
    if settings.api_token is None:
        return
    _check(request, settings, credentials, plan_ok=False, what="change stored state or command hardware")


def require_plan_token(request: Request, settings: Annotated[Settings, Depends(get_app_settings)]) -> None:
    """Planning: open on loopback without a plan token; otherwise the plan or the operator token.

    The header is read here rather than declared as a security scheme: whether planning needs a
    token depends on how the service runs, and the OpenAPI document must not claim it always does.
    """
    if not settings.planning_guarded:
        return
    _check(request, settings, _credentials(request.headers.get("authorization", "")), plan_ok=True, what="plan")


class RateLimiter:
    """Token bucket per client: ``rate`` requests a second sustained, ``burst`` at once.

    Used for ``POST /v1/plans`` (README "Threat model"): beyond it, 429 with Retry-After.
    """

    def __init__(self, rate: float, burst: int) -> None:
        self.rate, self.burst = float(rate), float(burst)
        self._lock = threading.Lock()
        self._buckets: dict[str, tuple[float, float]] = {}  # client -> (tokens, last time)

    def take(self, client: str, now: float) -> float:
        """0 when admitted, else the seconds until a request would be."""
        with self._lock:
            tokens, last = self._buckets.get(client, (self.burst, now))
            tokens = min(self.burst, tokens + (now - last) * self.rate)
            if tokens >= 1.0:
                self._buckets[client] = (tokens - 1.0, now)
                return 0.0
            self._buckets[client] = (tokens, now)
            if len(self._buckets) > 10000:
                full = [k for k, (t, ts) in self._buckets.items() if t + (now - ts) * self.rate >= self.burst]
                for k in full:
                    self._buckets.pop(k, None)
            return (1.0 - tokens) / self.rate


def limit_plans(request: Request) -> None:
    """Dependency of ``POST /v1/plans``: the per-client rate limit, checked before anything else."""
    limiter: RateLimiter = get_plan_limiter(request)
    wait = limiter.take(client_of(request), time.monotonic())
    if wait > 0:
        raise Problem(429, "TOO_MANY_REQUESTS", f"more than {limiter.burst:g} plans at once or {limiter.rate:g} a "
                      f"second from {client_of(request)}; retry in {wait:.1f} s",
                      headers={"Retry-After": str(max(1, int(wait + 0.999)))})
