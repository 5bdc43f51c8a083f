"""RFC 9457 problem details for every error the service returns.

Every response that is not a success is ``application/problem+json`` with ``type``,
``title``, ``status``, ``detail`` and a machine ``code`` (MoveIt-style names where
they fit), and, for validation errors, the offending ``field``. No traceback ever
reaches a client.

Bad input is a :class:`trunkplan.formats.InputError` (or a kinematics error) and is answered
422 from its attributes (``source``, ``field``, ``problem``); messages are never parsed. Any
other exception — a plain ``ValueError`` included — is a server bug: logged, answered 500.
"""

from __future__ import annotations

import contextlib
import logging
import re
from http import HTTPStatus
from typing import TYPE_CHECKING

from trunkplan import kinematics
from trunkplan.formats import InputError

if TYPE_CHECKING:  # FastAPI is imported where a response is made: planning workers import Problem only
    from fastapi import FastAPI, Request
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import JSONResponse
    from starlette.exceptions import HTTPException as StarletteHTTPException

PROBLEM = "application/problem+json"
log = logging.getLogger("trunkplan.service")


class Problem(Exception):
    """An error answered as a problem document."""

    def __init__(self, status: int, code: str, detail: str, *, field: str | None = None,
                 title: str | None = None, headers: dict[str, str] | None = None, extra: dict | None = None):
        super().__init__(detail)
        self.status, self.code, self.detail, self.field = status, code, detail, field
        self.title = title or HTTPStatus(status).phrase
        self.headers = headers
        self.extra = extra or {}


def problem_response(p: Problem) -> JSONResponse:
    from fastapi.responses import JSONResponse

    body = {
        "type": f"https://trunkplan.dev/problems/{p.code.lower().replace('_', '-')}",
        "title": p.title,
        "status": p.status,
        "detail": clip(p.detail, MAX_DETAIL),
        "code": p.code,
    }
    if p.field is not None:
        body["field"] = clip(p.field, MAX_FIELD)
    body.update(p.extra)
    return JSONResponse(body, status_code=p.status, media_type=PROBLEM, headers=p.headers)


#: a location part pydantic adds for the member of a union it tried (``str``, ``literal['current']``,
#: ``function-after[...]``): not a field of the request
_UNION_MEMBER = re.compile(r"^(?:str|int|float|bool|bytes|none|list|dict|[a-z][a-z0-9_-]*\[.*\])$")


def _loc(loc) -> str:
    parts = [str(x) for x in loc if x not in ("body", "query", "path")]
    parts = [x for x in parts if not _UNION_MEMBER.match(x)]
    return ".".join(parts) or "body"


def clip(text: str, n: int) -> str:
    """``text`` cut to ``n`` characters (a problem never echoes a client's megabytes back)."""
    return text if len(text) <= n else text[: n - 1] + "…"


QUOTED = 40  #: characters of a client's value a message quotes, at most (the file schemas' limit too)


def quoted(value) -> str:
    """A client's value in a message: its repr, cut to QUOTED characters."""
    return repr(clip(str(value), QUOTED))


def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = exc.errors()
    first = errors[0] if errors else {"loc": ("body",), "msg": "invalid request", "type": "value_error"}
    field = _loc(first.get("loc", ()))
    if first.get("type") == "json_invalid":  # its location is a character offset, not a field
        where = first.get("loc", ())[-1] if first.get("loc") else None
        at = f" at character {where}" if isinstance(where, int) else ""
        detail = f"malformed JSON{at}: {first.get('ctx', {}).get('error', first.get('msg'))}"
        code, field = "MALFORMED_JSON", "body"
        extra = {"errors": [{"field": "body", "message": detail}]}
    else:
        detail = f"{field}: {first.get('msg')}"
        code = "INVALID_REQUEST"
        extra = {"errors": [{"field": clip(_loc(e.get("loc", ())), MAX_FIELD), "message": clip(str(e.get("msg")), 200)}
                            for e in errors[:20]]}
    return problem_response(Problem(422, code, detail, field=field, extra=extra))


def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    codes = {400: "BAD_REQUEST", 404: "NOT_FOUND", 405: "METHOD_NOT_ALLOWED", 401: "UNAUTHORIZED",
             403: "FORBIDDEN", 413: "PAYLOAD_TOO_LARGE"}
    limit = (request.scope.get("state") or {}).get("body_too_large")
    if limit is not None:  # a body without Content-Length that grew past the limit (limits.BodyLimit)
        return problem_response(Problem(413, "PAYLOAD_TOO_LARGE", f"request body exceeds {limit} bytes",
                                        field="body"))
    if (request.scope.get("state") or {}).get("busy_streaming") is not None:  # limits.StreamingGate
        from .deps import get_streaming_gate
        from .limits import busy_streaming

        return problem_response(busy_streaming(get_streaming_gate(request)))
    if exc.status_code == 400 and exc.detail == "There was an error parsing the body":
        # FastAPI's answer to a body its JSON parser gave up on (nested too deeply, not UTF-8)
        return problem_response(Problem(422, "MALFORMED_JSON", "malformed JSON: the body could not be parsed "
                                        "(nested too deeply, not UTF-8 text, or an integer of over 4300 digits)",
                                        field="body"))
    detail = exc.detail if isinstance(exc.detail, str) else HTTPStatus(exc.status_code).phrase
    headers = dict(getattr(exc, "headers", None) or {})
    if exc.status_code == 405:  # every method any route on this path takes, not just the first route's
        allowed = _allowed(request)
        if allowed:
            headers["Allow"] = ", ".join(sorted(allowed))
    return problem_response(Problem(exc.status_code, codes.get(exc.status_code, "HTTP_ERROR"), detail,
                                    headers=headers or None))


def route_methods(request, name: str, keep) -> list[tuple[re.Pattern, set[str]]]:
    """``(path pattern, methods)`` of the app's OpenAPI operations that ``keep(operation)`` selects,
    built once per app (the routers FastAPI includes lazily are not in ``app.routes`` one by one)."""
    from .deps import get_app_table

    def build(app) -> list:
        table = []
        for path, ops in app.openapi().get("paths", {}).items():
            methods = {m.upper() for m, op in ops.items()
                       if m.upper() in _METHODS and isinstance(op, dict) and keep(op)}
            if methods:
                pattern = re.compile("^" + re.sub(r"\\\{[^}]*\\\}", "[^/]+", re.escape(path)) + "$")
                table.append((pattern, methods))
        return table

    return get_app_table(request, name, build)


def _allowed(request: Request) -> set[str]:
    """Every method the routes of the request's path take (HEAD with GET, as Starlette serves it)."""
    path = request.url.path
    table = route_methods(request, "methods", lambda op: True)
    methods = {m for pattern, ms in table if pattern.match(path) for m in ms}
    return methods | ({"HEAD"} if "GET" in methods else set())


class _HeadSent(Exception):
    """A HEAD's headers are sent: the streamed GET behind it stops here (:class:`HeadAsGet`)."""


class HeadAsGet:
    """ASGI middleware: HEAD of every path that takes GET, answered as the GET with its body left out
    (RFC 9110 §9.3.2), so the 405's ``Allow`` (GET with HEAD) tells the truth: FastAPI's routes take
    only the methods they declare. A streamed GET (NDJSON, events) ends at its headers: its next
    chunk raises in the route, which closes the stream's generator."""

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] != "HEAD":
            return await self.app(scope, receive, send)
        started = False

        async def head_send(message):
            nonlocal started
            if message["type"] != "http.response.start":  # the GET's body is not sent
                if started and message.get("more_body"):
                    raise _HeadSent
                return
            started = True
            await send(message)
            await send({"type": "http.response.body", "body": b"", "more_body": False})

        with contextlib.suppress(_HeadSent):
            await self.app(dict(scope, method="GET"), receive, head_send)


_METHODS = {"GET", "PUT", "POST", "DELETE", "PATCH", "OPTIONS", "HEAD"}


def input_problem(exc: InputError, field_prefix: str = "", code: str = "INVALID_REQUEST") -> Problem:
    """The problem document of bad input: ``field`` is the error's field under ``field_prefix``
    (the request part it came in, e.g. ``scene``), ``source`` names where it was found."""
    from trunkplan.formats.errors import join_field

    field = join_field(field_prefix, exc.field) or None
    source, problem = scrub_paths(exc.source), scrub_paths(exc.problem)[:MAX_DETAIL]
    where = f"{source}: {exc.field}: " if exc.field else f"{source}: "
    return Problem(422, code, where + problem, field=field, extra={"source": source, "problem": problem})


MAX_DETAIL = 500  #: characters of a problem's text, at most
MAX_FIELD = 120  #: characters of a problem's field name, at most
_ABS_PATH = re.compile(r"(?<![\w.:/])/(?:[^/\s'\"]+/)+(?=[^/\s'\"]*)")


def scrub_paths(text: str) -> str:
    """Server paths never reach a client: ``/srv/x/scenes/ball.yaml`` -> ``ball.yaml``."""
    return _ABS_PATH.sub("", text)


def _input(request: Request, exc: InputError) -> JSONResponse:
    return problem_response(input_problem(exc))


def _kinematics(request: Request, exc: kinematics.KinematicsError) -> JSONResponse:
    # the error's field is the argument it is about ("tip", "links", "r1", "endpoints[2]"), which is
    # the request field of the same name
    code = "NO_IK_SOLUTION" if isinstance(exc, kinematics.UnreachableError) else "INVALID_GOAL"
    return problem_response(Problem(422, code, scrub_paths(str(exc))[:MAX_DETAIL], field=exc.field))


def _unexpected(request: Request, exc: Exception) -> JSONResponse:
    # (a handler runs after the exception was caught: it is passed to the log explicitly)
    log.error("unhandled error on %s %s", request.method, request.url.path,
              exc_info=(type(exc), exc, exc.__traceback__))
    return problem_response(Problem(500, "INTERNAL_ERROR", "the server hit an unexpected error; it has been logged"))


def install(app: FastAPI) -> None:
    from fastapi.exceptions import RequestValidationError
    from starlette.exceptions import HTTPException as StarletteHTTPException

    app.add_exception_handler(Problem, lambda r, e: problem_response(e))
    app.add_exception_handler(RequestValidationError, _validation)
    app.add_exception_handler(StarletteHTTPException, _http)
    app.add_exception_handler(InputError, _input)
    app.add_exception_handler(kinematics.KinematicsError, _kinematics)
    app.add_exception_handler(Exception, _unexpected)
