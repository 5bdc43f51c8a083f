"""Executions: stream a stored plan to the controller, follow it (SSE), cancel it."""

from __future__ import annotations

import asyncio
import json

from fastapi import APIRouter, Depends, Request
from fastapi.responses import StreamingResponse
from trunkplan.formats import InputError, plan_from_dict

from ..deps import CatalogDep, ExecutionDep, LinkDep, PlanStoreDep
from ..errors import Problem, input_problem
from ..schemas import ExecutionModel, ExecutionRequest
from ..security import require_token

router = APIRouter(prefix="/v1/executions", tags=["executions"])
GUARDED = {401: {"description": "bearer token missing"}, 403: {"description": "bearer token wrong"},
           422: {"description": "invalid request or plan document (problem+json naming the field)"},
           404: {"description": "unknown plan"}, 409: {"description": "controller busy, robot mismatch, or no "
                                                                          "trajectory"}}


@router.post("", status_code=202, response_model=ExecutionModel, responses=GUARDED,
             dependencies=[Depends(require_token)])
def create_execution(req: ExecutionRequest, plans: PlanStoreDep, link: LinkDep, catalog: CatalogDep) -> dict:
    """Start streaming a stored plan (``plan_id``) or a posted plan document (``plan``); 202 with the execution.

    409 ``ROBOT_MISMATCH`` when the plan's robot hash is not the controller's robot's; 409
    ``SCENE_CHANGED`` when the stored scene the plan was made in has changed since.
    """
    if (req.plan_id is None) == (req.plan is None):
        raise Problem(422, "INVALID_REQUEST", "plan_id: give either plan_id or plan (a plan document), not "
                      f"{'both' if req.plan is not None else 'neither'}", field="plan_id")
    if req.plan is not None:
        try:
            doc = plan_from_dict(req.plan, "plan")
        except InputError as exc:
            raise input_problem(exc, "plan", "INVALID_PLAN") from None
        _same_scene(doc.to_dict().get("scene"), catalog, "plan")
        ex = link.start(doc, req.rate_hz, field="plan")
        plans.put(doc.to_dict(), doc.robot)
        return ex.view()
    entry = plans.get(req.plan_id)
    _same_scene(entry["plan"].get("scene"), catalog, "plan_id")
    ex = link.start(entry["plan"], req.rate_hz)
    return ex.view()


def _same_scene(ref: dict | None, catalog, field: str) -> None:
    """An execution re-checks the scene its plan was made in: a stored scene of that name whose
    content hash has changed since (an obstacle moved, added or removed) refuses it, 409 SCENE_CHANGED."""
    if not ref or not ref.get("name") or ref["name"] not in catalog.scene_names():
        return
    try:
        current = catalog.scene(ref["name"])
    except Problem:
        current = None  # the stored scene is now invalid: it has changed too
    if current is None or current.hash != ref.get("hash"):
        now = "is no longer valid" if current is None else f"now has hash {current.hash[:12]}"
        raise Problem(409, "SCENE_CHANGED", f"{field}: the plan was made in scene {ref['name']!r} (revision "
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
    ex.executor.cancel()
    await asyncio.to_thread(ex.executor.wait, 2.0)
    return ex.view()


@router.get("/{execution_id}/events", responses={200: {"content": {"text/event-stream": {}},
                                                       "description": "status, progress and final events"}})
async def execution_events(execution_id: str, ex: ExecutionDep, request: Request):
    """Server-Sent Events: every event from the start, then live ones, ending with ``final``."""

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


def _sse(event: dict) -> str:
    return f"event: {event.get('type', 'message')}\ndata: {json.dumps(event)}\n\n"
