"""Request body limit as pure ASGI middleware: 413 before the body is parsed."""

from __future__ import annotations

from .errors import Problem, problem_response


class BodyLimit:
    """Reject bodies over ``max_bytes`` by Content-Length, or while streaming without one."""

    def __init__(self, app, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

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

        async def limited_receive():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    # FastAPI turns an error while it reads the body into a 400 of its own: the
                    # flag lets the error handler answer 413 (errors._http)
                    scope.setdefault("state", {})["body_too_large"] = limit
                    raise _TooLarge
            return message

        try:
            await self.app(scope, limited_receive, send)
        except _TooLarge:
            await self._reject(scope, receive, send)

    async def _reject(self, scope, receive, send):
        resp = problem_response(Problem(413, "PAYLOAD_TOO_LARGE", f"request body exceeds {self.max_bytes} bytes",
                                        field="body"))
        await resp(scope, receive, send)


class _TooLarge(Exception):
    pass
