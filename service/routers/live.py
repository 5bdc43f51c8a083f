"""``WebSocket /v1/live``: a live session on the service's controller, fed obstacle poses by a tracker.

Messages are JSON objects with a ``type`` (README, "Live mode"):

client → server: ``start`` ``{scene, query, time_limit?, scripted?}`` (first; a ``mode: live``
query of a catalog scene), ``obstacle`` ``{name, position: [x, y, z]}`` (any rate, e.g. 30 Hz),
``stop``.
server → client: ``started`` ``{scene, query, obstacles, tip}``, ``status`` (about 10 Hz:
``state``, ``t``, ``replans``, ``decision``, ``predicted_clearance``, ``detail``), ``final``
``{result}`` (the ``trunkplan live --json`` document), ``error`` ``{code, detail, field}``.

The bearer token (when the service has one) goes in the ``Authorization`` header, as for
executions; without it the socket is closed with code 1008 before anything runs. The session
starts from the controller's measured posture (the query's ``start`` is not used) and takes the
controller for its duration: executions are refused meanwhile (409), and a live session is
refused while an execution runs.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from trunkplan.formats import robot_hash, robot_label
from trunkplan.formats.common import MAX_COORD
from trunkplan.kinematics import Section, forward

from ..deps import CatalogDep, LinkDep, SettingsDep, StoreDep, get_streaming_gate
from ..errors import MAX_DETAIL, MAX_FIELD, Problem, clip
from ..security import check_operator

router = APIRouter(tags=["live"])
#: Messages a second a live client may send, sustained and at once: a tracker reports at tens of
#: Hz; a flood would hold the event loop (JSON parsing) and delay everything, its own stop too
MAX_REPORTS_PER_S = 1000
log = logging.getLogger("trunkplan.service")


async def _refuse(ws: WebSocket, code: str, detail: str, field: str | None = None) -> None:
    """An ``error`` message (a bad report is answered so, then skipped)."""
    await ws.send_json({"type": "error", "code": code, "detail": clip(detail, MAX_DETAIL),
                        "field": None if field is None else clip(field, MAX_FIELD)})


async def _error(ws: WebSocket, code: str, detail: str, field: str | None = None, close: int = 1008) -> None:
    """An ``error`` message, then the socket closed."""
    await _refuse(ws, code, detail, field)
    await ws.close(code=close)


#: characters of one client message, at most (a start or an obstacle report is well under 1 KiB)
MAX_MESSAGE = 64 * 1024
#: the fields of each client message
_START = {"type", "scene", "query", "time_limit", "scripted"}
_OBSTACLE = {"type", "name", "position"}


async def _message(ws: WebSocket) -> tuple[dict | None, str | None]:
    """The next client message as a JSON object, or ``(None, why)``; raises
    :class:`WebSocketDisconnect` when the client has gone."""
    m = await ws.receive()
    if m["type"] == "websocket.disconnect":
        raise WebSocketDisconnect(m.get("code", 1000))
    text = m.get("text")
    if text is None:
        return None, "expected a text frame holding a JSON object, got a binary frame"
    if len(text) > MAX_MESSAGE:
        return None, f"a message is at most {MAX_MESSAGE} characters"
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError):
        return None, "expected a JSON object (the message is not JSON, or is nested too deeply)"
    if not isinstance(doc, dict):
        return None, "expected a JSON object"
    return doc, None


def _unknown(msg: dict, allowed: set[str]) -> str | None:
    """The first field of ``msg`` that is not ``allowed`` (a client's text, cut to 40 characters)."""
    extra = sorted(str(k) for k in msg if k not in allowed)
    return clip(extra[0], 40) if extra else None


def _coordinates(pos) -> bool:
    """``pos`` is 3 finite numbers within ±MAX_COORD (an int of any size is compared exactly:
    ``math.isfinite`` would raise for one too large for a float)."""
    return isinstance(pos, list) and len(pos) == 3 and all(
        isinstance(v, int | float) and not isinstance(v, bool) and abs(v) <= MAX_COORD for v in pos)


@router.websocket("/v1/live")
async def live(ws: WebSocket, settings: SettingsDep, link: LinkDep, catalog: CatalogDep, store: StoreDep) -> None:
    # accepted first, so that a refusal is a message and close code 1008 (before the accept, a
    # server can only answer the handshake 403); the token is checked as for executions: the same
    # back-off, and a log line for each refusal
    await ws.accept()
    try:
        check_operator(ws, "command hardware")
    except Problem as p:
        await _error(ws, p.code, p.detail, p.field)
        return
    try:
        msg, why = await _message(ws)
    except WebSocketDisconnect:
        return
    if msg is None:
        await _error(ws, "INVALID_MESSAGE", why)
        return
    if msg.get("type") != "start":
        await _error(ws, "INVALID_MESSAGE", "type: the first message must be {\"type\": \"start\", ...}", "type")
        return
    if (extra := _unknown(msg, _START)) is not None:
        await _error(ws, "INVALID_MESSAGE", f"{extra}: not a field of a start message", extra)
        return
    for key in ("scene", "query"):
        if not isinstance(msg.get(key, ""), str):
            await _error(ws, "INVALID_MESSAGE", f"{key}: expected a name (a string)", key)
            return
    if not isinstance(msg.get("scripted", False), bool):
        await _error(ws, "INVALID_MESSAGE", "scripted: expected true or false", "scripted")
        return
    name = str(msg.get("scene", ""))
    try:
        # checked on its outline (no mesh or cloud opened); built below, off the event loop, once
        # the controller is this session's
        outline, rev = catalog.stored_outline(store, name, field="scene")
        try:
            query = outline.query(str(msg.get("query", "")))
        except KeyError as exc:
            raise Problem(404, "NOT_FOUND", f"query: {exc.args[0]}", field="query") from None
        if query.mode != "live":
            raise Problem(422, "INVALID_QUERY", f"query: {query.name!r} has mode {query.mode}, not live", field="query")
        limit = msg.get("time_limit", query.time_limit)
        if isinstance(limit, bool) or not isinstance(limit, int | float) or not 0 < limit <= 3600:  # MAX_LIVE_S
            raise Problem(422, "INVALID_MESSAGE", "time_limit: expected 0 < seconds <= 3600", field="time_limit")
        if robot_hash(outline.robot) != link.robot_hash:  # by hash: a robot of the same name may differ
            raise Problem(409, "ROBOT_MISMATCH", f"scene: {clip(outline.name, 40)!r} is for robot "
                          f"{robot_label(outline.robot)}, the controller drives {robot_label(link.robot)}",
                          field="scene")
    except Problem as p:
        await _error(ws, p.code, p.detail, p.field)
        return
    try:
        if not link.owned:  # another service process holds the controller's lease
            link._refuse_not_owner("controller")
        link.refuse_if_stopping()
        with link._lock:
            busy = (link.current is not None and not link.current.done) or link.live_session is not None
            if not busy:
                link._ensure_connected()
                link.live_session = True
    except Problem as p:  # the controller cannot be reached
        await _error(ws, p.code, p.detail, p.field, close=1011)
        return
    if busy:
        await _error(ws, "CONTROLLER_BUSY", "the controller is running an execution or another live session")
        return
    try:
        # live_session is set: a large body arriving now waits; those being parsed are done first
        await asyncio.to_thread(get_streaming_gate(ws).wait_quiet)
        try:
            scene, _ = await asyncio.to_thread(catalog.stored_scene, store, name, rev.revision, "scene")
        except Problem as p:  # a mesh or cloud that does not load: 422 naming its field
            await _error(ws, p.code, p.detail, p.field)
            return
        await _session(ws, link, scene, scene.query(query.name), float(limit), msg.get("scripted", False))
    finally:
        link.live_session = None


async def _session(ws: WebSocket, link, scene, query, limit: float, scripted: bool) -> None:
    from ..live import FRESH_FEEDBACK_S, LiveSession

    ctl = link.controller
    fb = ctl.wait_feedback(time.monotonic() - FRESH_FEEDBACK_S, 1.0)  # fresh: where the trunk is now
    if fb is None:
        await _error(ws, "CONTROLLER_UNAVAILABLE", f"no feedback from {link.url}", close=1011)
        return
    start = tuple(Section(*map(float, r)) for r in fb.sections)
    goal = query.goal
    if query.hold == "tip":
        goal = dataclasses.replace(goal, tip=tuple(float(v) for v in forward(start, scene.robot.dead_lengths).tip))
    query = dataclasses.replace(query, start=start, goal=goal)
    loop = asyncio.get_running_loop()
    events: asyncio.Queue = asyncio.Queue()
    # building the engine samples its escape library (about a second): not on the event loop
    session = await loop.run_in_executor(None, lambda: LiveSession(scene, query, ctl, scripted=scripted,
                                                                   time_limit=limit))
    try:
        await ws.send_json({"type": "started", "scene": scene.name, "query": query.name,
                            "obstacles": [o.name for o in scene.obstacles],
                            "tip": list(map(float, session.planner.tip0))})
    except (WebSocketDisconnect, RuntimeError):  # gone before it started: nothing was streamed
        return
    link.live_session = session  # (a lost lease stops it, and so does a stop signal)
    if link.stopping:
        session.stop(f"stopped: {link.stopping}")
    runner = loop.run_in_executor(None, lambda: session.run(
        on_status=lambda ev: loop.call_soon_threadsafe(events.put_nowait, ev)))

    async def receive() -> None:
        try:
            await _receive()
        except Exception:  # a bug here must not leave a session that no stop can end
            log.exception("live session: reading the client's messages failed; stopping the session")
            session.stop()

    async def _receive() -> None:
        budget, last = float(MAX_REPORTS_PER_S), time.monotonic()  # a token bucket of a second's reports
        while True:
            try:
                m, why = await _message(ws)
            except WebSocketDisconnect:
                session.stop()
                return
            now = time.monotonic()
            budget, last = min(float(MAX_REPORTS_PER_S), budget + (now - last) * MAX_REPORTS_PER_S) - 1.0, now
            if budget < 0:  # parsing a flood holds the event loop: the API and the stop itself would wait
                session.stop(f"stopped: the client sent more than {MAX_REPORTS_PER_S} messages a second")
                return
            if m is None:
                await _refuse(ws, "INVALID_MESSAGE", why, None)
                continue
            kind = m.get("type")
            if kind == "stop":
                session.stop()
                return
            if kind != "obstacle":
                await _refuse(ws, "INVALID_MESSAGE", f"type: expected obstacle or stop, got {clip(repr(kind), 40)}",
                              "type")
                continue
            if (extra := _unknown(m, _OBSTACLE)) is not None:
                await _refuse(ws, "INVALID_MESSAGE", f"{extra}: not a field of an obstacle message", extra)
                continue
            pos, name = m.get("position"), m.get("name")
            if not _coordinates(pos):
                await _refuse(ws, "INVALID_MESSAGE",
                              f"position: expected 3 finite numbers [m], each within ±{MAX_COORD:g}", "position")
                continue
            if not isinstance(name, str):
                await _refuse(ws, "INVALID_MESSAGE", "name: expected an obstacle's name (a string)", "name")
                continue
            try:
                session.report(name, pos)
            except KeyError as exc:
                await _refuse(ws, "NOT_FOUND", f"name: {exc.args[0]}", "name")

    receiver = asyncio.create_task(receive())
    gone = False
    try:
        while not runner.done():
            try:
                ev = await asyncio.wait_for(events.get(), 0.2)
            except TimeoutError:
                continue
            try:
                await ws.send_json(ev)
            except (WebSocketDisconnect, RuntimeError):  # the client left: stop, and say nothing more
                gone = True
                session.stop("stopped: the client disconnected")
        result = await runner
    finally:
        session.stop()
        receiver.cancel()
        # the controller is free only once the streamer has stopped and told the trunk to hold
        with contextlib.suppress(Exception):  # (its own failure, if any, is already being raised)
            await asyncio.shield(runner)
    if gone:
        return
    try:
        await ws.send_json({"type": "final", "result": result})
        await ws.close()
    except (WebSocketDisconnect, RuntimeError):
        pass
