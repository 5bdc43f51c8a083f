"""Executions: stream a stored plan to the controller, follow it (SSE), cancel it, list them, read their logs.

Executions and their logs are kept in the store; the log holds every setpoint sent and every
feedback frame received (``GET /v1/executions/{id}/log``, NDJSON or ``?format=csv``).
"""

from __future__ import annotations

import asyncio
import json
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import StreamingResponse
from trunkplan.formats import InputError, plan_from_dict
from trunkplan.formats.common import PLAN_ID_MAX
from trunkplan.store import Conflict

from ..controller_link import Execution
from ..deps import CatalogDep, ExecutionDep, GateDep, LinkDep, PlanStoreDep, StoreDep
from ..errors import Problem, input_problem, quoted
from ..limits import no_nul_in_body
from ..schemas import ExecutionModel, ExecutionPage, ExecutionRequest
from ..security import require_token

router = APIRouter(prefix="/v1/executions", tags=["executions"])
GUARDED = {401: {"description": "bearer token missing"}, 403: {"description": "bearer token wrong"},
           422: {"description": "invalid request or plan document (problem+json naming the field)"},
           404: {"description": "unknown plan"}, 409: {"description": "controller busy, robot mismatch, or no "
                                                                          "trajectory"}}


@router.post("", status_code=202, response_model=ExecutionModel, responses=GUARDED,
             dependencies=[Depends(require_token), Depends(no_nul_in_body)])
def create_execution(req: ExecutionRequest, plans: PlanStoreDep, store: StoreDep, link: LinkDep,
                     catalog: CatalogDep, gate: GateDep, request: Request) -> dict:
    """Start streaming a stored plan (``plan_id``) or a posted plan document (``plan``, stored first);
    202 with the execution.

    409 ``ROBOT_MISMATCH`` when the plan's robot hash is not the controller's robot's; 409
    ``SCENE_CHANGED`` when the stored scene the plan was made in has changed since; 409
    ``CONTROLLER_OWNED_ELSEWHERE`` (with ``owner``, that process's address) when another service
    process sharing the database holds the controller's lease; 410 when the plan expired.
    """
    gate.release(request.scope)  # its own body is parsed: not a stall to wait for
    if (req.plan_id is None) == (req.plan is None):
        raise Problem(422, "INVALID_REQUEST", "plan_id: give either plan_id or plan (a plan document), not "
                      f"{'both' if req.plan is not None else 'neither'}", field="plan_id")
    if req.plan is not None:
        try:
            doc = plan_from_dict(req.plan, "plan")
        except InputError as exc:
            raise input_problem(exc, "plan", "INVALID_PLAN") from None
        link.check(doc, field="plan", rate_hz=req.rate_hz)   # nothing is stored for a plan that would be refused
        _same_scene(doc.to_dict().get("scene"), catalog, store, "plan")
        body = doc.to_dict()
        sref = body.get("scene") or {}
        try:
            store.put_plan(request={"plan": "posted"}, result=body, robot_hash=doc.robot_hash,
                           scene_hash=sref.get("hash"), plan_id=doc.id,
                           client=request.client.host if request.client is not None else None)
        except Conflict:
            if plans.get(doc.id)["plan"] != body:
                raise Problem(409, "CONFLICT", f"plan.id: another plan with id {quoted(doc.id)} is stored; give the "
                              "posted plan a new id", field="plan.id") from None
        ex = link.start(doc, req.rate_hz, field="plan")
        return ex.view()
    entry = plans.get(req.plan_id)
    _same_scene(entry["plan"].get("scene"), catalog, store, "plan_id")
    ex = link.start(entry["plan"], req.rate_hz)
    return ex.view()


@router.get("", response_model=ExecutionPage)
def list_executions(store: StoreDep, link: LinkDep,
                    status: Annotated[Literal["PENDING", "RUNNING", "SUCCEEDED", "FAILED", "CANCELED"] | None,
                                      Query()] = None,
                    plan_id: Annotated[str | None, Query(max_length=PLAN_ID_MAX)] = None,
                    controller: Annotated[str | None, Query(max_length=200)] = None,
                    limit: Annotated[int, Query(ge=1, le=1000)] = 50,
                    cursor: Annotated[str | None, Query(max_length=512, description="next_cursor of the previous "
                                                        "page")] = None) -> ExecutionPage:
    """Stored executions, newest first, filtered; cursor pagination. One running in this process
    is shown as the process knows it (its progress; an end the database has not taken yet), as
    ``GET /v1/executions/{id}`` shows it."""
    page = store.list_executions(status=status, plan_id=plan_id, controller=controller, limit=limit, cursor=cursor)
    ours = link.live if link is not None else {}
    views = [(ours.get(r.id) or Execution.from_record(r)).view() for r in page.items]
    if status is not None:  # the filter holds for what is shown (a run here may have ended since it was stored)
        views = [v for v in views if v["status"] == status]
    return ExecutionPage(items=views, next_cursor=page.next_cursor)


@router.get("/{execution_id}/log", responses={200: {"content": {"application/x-ndjson": {}, "text/csv": {}},
                                                    "description": "one row a setpoint sent or feedback frame "
                                                                   "received"},
                                              404: {"description": "unknown execution"}})
def execution_log(execution_id: str, store: StoreDep,
                  format: Annotated[Literal["ndjson", "csv"], Query()] = "ndjson"):
    """The execution log: every setpoint sent and feedback frame received, in order (``kind``, ``t`` [s since
    streaming started], ``seq``, ``sections``, ``lengths`` [m], ``pressures`` [kPa], ``tracking_error`` [m])."""
    store.get_execution(execution_id)   # 404 before the response starts
    if format == "csv":
        return StreamingResponse(store.log_csv(execution_id), media_type="text/csv",
                                 headers={"Content-Disposition": f'attachment; filename="{execution_id}.csv"'})
    return StreamingResponse(store.log_ndjson(execution_id), media_type="application/x-ndjson")
def _same_scene(ref: dict | None, catalog, store, field: str) -> None:
    """An execution re-checks the scene its plan was made in: when the latest stored revision of that
    name has another content hash (an obstacle moved, added or removed), 409 SCENE_CHANGED. A plan of
    an inline scene, or of a name the store does not hold, has nothing to re-check."""
    if not ref or not ref.get("name"):
        return
    try:
        current, _ = catalog.stored_outline(store, ref["name"])  # its hash: mesh bytes hashed, not parsed
    except Problem as exc:
        if exc.status == 404:
            return
        current = None  # the latest revision does not load: it has changed too
    if current is None or current.hash != ref.get("hash"):
        now = "is no longer valid" if current is None else f"now has hash {current.hash[:12]}"
        raise Problem(409, "SCENE_CHANGED", f"{field}: the plan was made in scene {quoted(ref['name'])} (revision "
                      f"{ref.get('revision')}, hash {str(ref.get('hash'))[:12]}); the scene {now}: plan again",
                      field=field, extra={"plan_scene_hash": ref.get("hash"),
                                          "scene_hash": None if current is None else current.hash})


@router.get("/{execution_id}", response_model=ExecutionModel, responses={404: {"description": "unknown"}})
def get_execution(execution_id: str, ex: ExecutionDep) -> dict:
    return ex.view()


@router.post("/{execution_id}/cancel", response_model=ExecutionModel, responses=GUARDED,
             dependencies=[Depends(require_token)])
async def cancel_execution(execution_id: str, ex: ExecutionDep) -> dict:
    """Stop within one control period and hold; returns the execution once it has stopped."""
    if ex.executor is None:
        if ex.done:
            return ex.view()
        owner = ex.stored.owner if ex.stored is not None else None
        raise Problem(409, "CONTROLLER_OWNED_ELSEWHERE", f"execution_id: execution {execution_id} runs in "
                      f"another trunkplan process{' at ' + owner if owner else ''}; cancel it there",
                      field="execution_id", extra={"owner": owner})
    ex.executor.cancel()
    await asyncio.to_thread(ex.executor.wait, 2.0)
    return ex.view()


@router.get("/{execution_id}/events", responses={200: {"content": {"text/event-stream": {}},
                                                       "description": "status, progress and final events"}})
async def execution_events(execution_id: str, ex: ExecutionDep, store: StoreDep, request: Request):
    """Server-Sent Events: every event from the start, then live ones, ending with ``final``."""

    if ex.executor is None and not ex.done:   # running in another process: follow its record
        return StreamingResponse(_follow_stored(execution_id, store, request), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})

    async def stream():
        past, queue = ex.subscribe()
        try:
            for event in past:
                yield _sse(event)
                if event.get("type") == "final":
                    return
            while True:
                try:
                    event = await asyncio.wait_for(queue.get(), 15.0)
                except TimeoutError:
                    if await request.is_disconnected():
                        return
                    yield ": keep-alive\n\n"
                    continue
                yield _sse(event)
                if event.get("type") == "final":
                    return
        finally:
            ex.unsubscribe(queue)

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


async def _follow_stored(execution_id: str, store, request: Request, period: float = 0.5):
    """Events of an execution another process runs, from its stored record (status changes, then final)."""
    last = None
    while True:
        ex = Execution.from_record(await asyncio.to_thread(store.get_execution, execution_id))
        status = ex.events[0]
        if status != last:
            last = status
            yield _sse(status)
        if ex.done:
            yield _sse(ex.events[-1])
            return
        if await request.is_disconnected():
            return
        await asyncio.sleep(period)


def _sse(event: dict) -> str:
    return f"event: {event.get('type', 'message')}\ndata: {json.dumps(event)}\n\n"
