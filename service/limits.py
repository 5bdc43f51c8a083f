"""Request bodies as pure ASGI middleware: 413 before a body is parsed, and large bodies kept
apart from hardware streaming (:class:`StreamingGate`).

Why the gate: the service parses a JSON body in its event loop, and ``json.loads`` and pydantic's
validation hold the interpreter lock for the whole call: 0.22 s for 3 MB of numbers here (about
8-40 MB/s, by content). The executor and a live session stream setpoints from threads of the same
process, and the controller holds the trunk after 100 ms without one (its watchdog). So any
client (planning needs no token on loopback) posting a few megabytes during an execution made it
fail (``WATCHDOG`` / ``COMMUNICATION_FAILURE``; ``tests/test_service_streaming_gate.py``).
"""

from __future__ import annotations

import asyncio
import json
import re
import threading
import time
from collections.abc import Callable

from starlette.requests import Request

from .errors import Problem, problem_response

#: Bodies up to this size are parsed while the controller streams [bytes]: at the slowest JSON
#: parsing measured (deeply nested lists, ~8 MB/s) about 8 ms with the lock held.
STREAMING_BODY_BYTES = 64 * 1024
#: How long a larger body waits for the streaming to end before it is answered 503 [s].
STREAMING_WAIT_S = 10.0
#: How long an execution or live session waits for large bodies being parsed to be done [s].
QUIET_WAIT_S = 2.0


class StreamingGate:
    """Large request bodies and hardware streaming do not overlap.

    A body over ``max_bytes`` that arrives while ``streaming()`` is true waits (asynchronously, the
    body already received) until it is false, for at most ``wait_s``; then it is parsed, or answered
    503 ``BUSY_STREAMING`` (``Retry-After``, nothing parsed or stored). From its last byte until its
    route has answered, it counts as *in flight*; before an execution or a live session sends its
    first setpoint, :meth:`wait_quiet` waits (at most ``QUIET_WAIT_S``) for the large bodies in
    flight to be done. ``streaming`` is set first, so no new one starts meanwhile.
    """

    def __init__(self, streaming: Callable[[], bool], max_bytes: int = STREAMING_BODY_BYTES,
                 wait_s: float = STREAMING_WAIT_S) -> None:
        self.streaming, self.max_bytes, self.wait_s = streaming, max_bytes, wait_s
        self._cond = threading.Condition()
        self._in_flight = 0
        #: large bodies answered 503 because the streaming went on past ``wait_s``
        self.refused = 0

    @property
    def in_flight(self) -> int:
        return self._in_flight

    async def admit(self) -> bool:
        """Wait while the controller streams (at most ``wait_s``); False: it still does."""
        if not self.streaming():
            return True
        deadline = time.monotonic() + self.wait_s
        while self.streaming():
            if time.monotonic() >= deadline:
                self.refused += 1
                return False
            await asyncio.sleep(0.02)
        return True

    def enter(self) -> None:
        with self._cond:
            self._in_flight += 1

    def leave(self) -> None:
        with self._cond:
            self._in_flight -= 1
            self._cond.notify_all()

    def wait_quiet(self, timeout: float = QUIET_WAIT_S) -> bool:
        """Block until no large body is in flight (any thread but the event loop's); False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self._in_flight == 0, timeout)

    def release(self, scope) -> None:
        """A route that itself starts streaming (an execution posted with its plan) no longer counts
        its own large body as in flight: it has been parsed."""
        state = scope.get("state") or {}
        if state.pop("streaming_gate_counted", False):
            self.leave()


class BodyLimit:
    """Reject bodies over ``max_bytes`` by Content-Length, or while streaming without one; with a
    ``gate``, a body over the gate's size waits for the hardware streaming to end (:class:`StreamingGate`)."""

    def __init__(self, app, max_bytes: int, gate: StreamingGate | None = None):
        self.app = app
        self.max_bytes = max_bytes
        self.gate = gate

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        limit = self.max_bytes
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    too_big = int(value) > limit
                except ValueError:
                    too_big = False
                if too_big:
                    return await self._reject(scope, receive, send)
        seen = 0
        gate = self.gate
        state = scope.setdefault("state", {})

        async def limited_receive():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    # FastAPI turns an error while it reads the body into a 400 of its own: the
                    # flag lets the error handler answer 413 (errors._http)
                    state["body_too_large"] = limit
                    raise _TooLarge
                if gate is not None and seen > gate.max_bytes and not message.get("more_body", False):
                    if not await gate.admit():  # errors._http answers 503 on this flag
                        state["busy_streaming"] = gate.wait_s
                        raise _TooLarge
                    gate.enter()
                    state["streaming_gate_counted"] = True
            return message

        try:
            await self.app(scope, limited_receive, send)
        except _TooLarge:
            await self._reject(scope, receive, send)
        finally:
            if state.pop("streaming_gate_counted", False):
                gate.leave()

    async def _reject(self, scope, receive, send):
        busy = (scope.get("state") or {}).get("busy_streaming")
        resp = problem_response(busy_streaming(self.gate) if busy is not None else
                                Problem(413, "PAYLOAD_TOO_LARGE", f"request body exceeds {self.max_bytes} bytes",
                                        field="body"))
        await resp(scope, receive, send)


def busy_streaming(gate: StreamingGate) -> Problem:
    """The 503 of a large body that waited ``wait_s`` for a streaming that went on."""
    return Problem(503, "BUSY_STREAMING", f"body: the controller is streaming to the trunk; a body over "
                   f"{gate.max_bytes} bytes is not parsed meanwhile (parsing it would stall the stream), and the "
                   f"stream went on for the {gate.wait_s:g} s it waited", field="body",
                   headers={"Retry-After": "2"})


class _TooLarge(Exception):
    pass


class NoNul:
    """A URL whose path or query holds a NUL (``%00``) is 422 naming the URL: no name or id has one,
    and PostgreSQL refuses it in a string (it was a 500 there, a 404 on SQLite)."""

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] in ("http", "websocket") and ("\x00" in scope.get("path", "")
                                                       or b"%00" in scope.get("query_string", b"")):
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 1008})
                return
            await problem_response(Problem(422, "INVALID_REQUEST", "url: a NUL character (%00) is in no name or id",
                                           field="url"))(scope, receive, send)
            return
        await self.app(scope, receive, send)


#: ``\u0000`` in JSON text, not preceded by an escaping backslash (``\\u0000`` is the six characters)
_NUL_ESCAPE = re.compile(rb"(?<!\\)(?:\\\\)*\\u0000")


async def no_nul_in_body(request: Request) -> None:
    """Dependency of the routes that take a JSON body: a string with a NUL character (``\\u0000``)
    anywhere in it is 422 naming where. No name, id or value needs one, and PostgreSQL refuses it
    in a string (a plan_id with one was a 500 there). The body is already read and parsed when
    route dependencies run; the scan is a byte search, the path is found only when there is one."""
    body = await request.body()
    if b"\\u0000" not in body or not _NUL_ESCAPE.search(body):
        return
    try:  # (FastAPI parsed it only for a JSON content type: anything else is its own 422)
        doc = json.loads(body)
    except (ValueError, RecursionError):
        where = None
    else:
        where = _nul_path(doc)
    raise Problem(422, "INVALID_REQUEST", f"{where or 'body'}: a NUL character (\\u0000) is in no name or value",
                  field=where or "body")


def _nul_path(doc) -> str | None:
    """Where the first string or key holding a NUL is (a field path), walked without recursion."""
    stack = [(doc, "")]
    while stack:
        value, path = stack.pop()
        if isinstance(value, str):
            if "\x00" in value:
                return path
        elif isinstance(value, dict):
            for k in value:
                if "\x00" in k:
                    return (f"{path}.{k}" if path else str(k)).replace("\x00", "?")[:120]
            stack.extend((v, f"{path}.{k}" if path else str(k)) for k, v in reversed(list(value.items())))
        elif isinstance(value, list):
            stack.extend((v, f"{path}[{i}]") for i, v in reversed(list(enumerate(value))))
    return None
