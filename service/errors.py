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
        "detail": p.detail,
        "code": p.code,
    }
    if p.field is not None:
        body["field"] = p.field
    body.update(p.extra)
    return JSONResponse(body, status_code=p.status, media_type=PROBLEM, headers=p.headers)


def _loc(loc) -> str:
    parts = [str(x) for x in loc if x not in ("body", "query", "path")]
    return ".".join(parts) or "body"


def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = exc.errors()
    first = errors[0] if errors else {"loc": ("body",), "msg": "invalid request", "type": "value_error"}
    field = _loc(first.get("loc", ()))
    if first.get("type") == "json_invalid":
        detail = f"malformed JSON: {first.get('ctx', {}).get('error', first.get('msg'))}"
        code, field = "MALFORMED_JSON", "body"
    else:
        detail = f"{field}: {first.get('msg')}"
        code = "INVALID_REQUEST"
    extra = {"errors": [{"field": _loc(e.get("loc", ())), "message": e.get("msg")} for e in errors[:20]]}
    return problem_response(Problem(422, code, detail, field=field, extra=extra))


def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    codes = {400: "BAD_REQUEST", 404: "NOT_FOUND", 405: "METHOD_NOT_ALLOWED", 401: "UNAUTHORIZED",
             403: "FORBIDDEN", 413: "PAYLOAD_TOO_LARGE"}
    detail = exc.detail if isinstance(exc.detail, str) else HTTPStatus(exc.status_code).phrase
    headers = dict(getattr(exc, "headers", None) or {})
    if exc.status_code == 405:  # every method any route on this path takes, not just the first route's
        headers["Allow"] = ", ".join(sorted(_allowed(request)))
    return problem_response(Problem(exc.status_code, codes.get(exc.status_code, "HTTP_ERROR"), detail,
                                    headers=headers or None))


def _allowed(request: Request) -> set[str]:
    from starlette.routing import Match

    methods: set[str] = set()
    for route in request.app.routes:
        match, _ = route.matches({**request.scope, "method": "GET"})
        if match != Match.NONE and getattr(route, "methods", None):
            methods |= set(route.methods)
    return methods


def input_problem(exc: InputError, field_prefix: str = "", code: str = "INVALID_REQUEST") -> Problem:
    """The problem document of bad input: ``field`` is the error's field under ``field_prefix``
    (the request part it came in, e.g. ``scene``), ``source`` names where it was found."""
    from trunkplan.formats.errors import join_field

    field = join_field(field_prefix, exc.field) or None
    source, problem = scrub_paths(exc.source), scrub_paths(exc.problem)[:MAX_DETAIL]
    where = f"{source}: {exc.field}: " if exc.field else f"{source}: "
    return Problem(422, code, where + problem, field=field, extra={"source": source, "problem": problem})


MAX_DETAIL = 500  #: characters of a problem's text, at most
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
    log.exception("unhandled error on %s %s", request.method, request.url.path)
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
