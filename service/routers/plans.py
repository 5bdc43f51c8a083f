"""Planning: POST a query, list and fetch stored plans, stream their setpoints (NDJSON).

Plans are kept in the store with their request, result, robot hash, scene revision and client;
an expired plan answers 410 Gone saying when it expired.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import StreamingResponse
from trunkplan.formats import InputError, PlanStatus, robot_hash, robot_label, short_hash
from trunkplan.planner.registry import PLANNERS
from trunkplan.planner.scene import query_from_mapping
from trunkplan.store import Store
from trunkplan.store.base import iso

from ..catalog import Catalog, scene_problem
from ..controller_link import ControllerLink, unavailable
from ..deps import CatalogDep, LinkDep, PlanEntryDep, PoolDep, SettingsDep, StoreDep
from ..errors import Problem, input_problem, quoted
from ..jobs import run_plan
from ..limits import no_nul_in_body
from ..schemas import PlanPage, PlanRequest, PlanResponse, PlanSummary
from ..security import limit_plans, require_plan_token

router = APIRouter(prefix="/v1/plans", tags=["plans"])
FAILURE = {422: {"description": "invalid request, or the planner failed: problem+json whose `code` is the "
                 "plan status (NO_IK_SOLUTION, TIMED_OUT, ...)"},
           503: {"description": "the planning pool is full; see Retry-After"}}


def _scene_ref(req: PlanRequest, catalog: Catalog, store: Store):
    """The scene's outline (robot, queries: no mesh opened) and the reference the worker builds it from."""
    if isinstance(req.scene, str):
        # the latest stored revision, sent to the worker whole (never a file that may have changed);
        # "hash" is the revision's content hash, a cache key: the plan records the scene hash the worker computes
        scene, rev = catalog.stored_outline(store, req.scene, field="scene")
        # ("digest" too: a backend that knows only file and inline refs caches it like an inline scene)
        ref = {"kind": "stored", "name": rev.name, "revision": rev.revision, "hash": rev.hash, "data": rev.content,
               "digest": rev.hash, "base_dir": str(catalog.scenes_dir), "robots_dir": str(catalog.robots_dir)}
    else:
        scene = catalog.inline_outline(req.scene)
        digest = hashlib.sha256(json.dumps(req.scene, sort_keys=True).encode()).hexdigest()
        ref = {"kind": "inline", "data": req.scene, "digest": digest, "base_dir": str(catalog.scenes_dir),
               "robots_dir": str(catalog.robots_dir)}
    return scene, ref


def _current_start(link: ControllerLink, scene) -> dict:
    """The controller's measured posture as a start (MoveIt's "start state = current")."""
    status = link.status()
    if not status["connected"] or status["sections"] is None:
        p = unavailable("start: \"current\" needs a connected controller with fresh feedback")
        p.field = "start"
        raise p
    if status["robot_hash"] != robot_hash(scene.robot):
        raise Problem(409, "ROBOT_MISMATCH", f"start: the controller drives {status['robot']!r} (robot hash "
                      f"{short_hash(status['robot_hash'])}), the scene's robot is {robot_label(scene.robot)}",
                      field="start")
    return {"sections": status["sections"]}


def _query(req: PlanRequest, scene, link: ControllerLink):
    fields = {k: getattr(req, k) for k in ("mode", "links", "start", "goal") if getattr(req, k) is not None}
    if fields.get("start") == "current":
        fields["start"] = _current_start(link, scene)
    if req.query is not None:
        try:
            query = scene.query(req.query)
        except KeyError:
            raise Problem(404, "NOT_FOUND", f"query: scene {quoted(scene.name)} has no query {quoted(req.query)}; "
                          f"known: {[q.name for q in scene.queries]}", field="query") from None
        if query.mode == "live":
            raise Problem(422, "INVALID_QUERY", f"query: {query.name!r} is a live query; run it with WebSocket "
                          "/v1/live", field="query")
        extra = sorted(set(fields) - {"start"})
        if extra:
            raise Problem(422, "INVALID_REQUEST", f"query: give either a query name or {extra}, not both",
                          field="query")
        if "start" not in fields:
            return query, None
        # the named query, started elsewhere: rebuild it from its own fields
        doc = _query_document(query)
        doc["start"] = fields["start"]
        try:
            return query_from_mapping(doc, scene.robot, "request"), doc
        except InputError as exc:
            raise input_problem(exc) from None  # the request's fields: INVALID_REQUEST
    if "mode" not in fields or "goal" not in fields:
        missing = "mode" if "mode" not in fields else "goal"
        raise Problem(422, "INVALID_REQUEST", f"{missing}: required unless a scene query is named", field=missing)
    try:
        return query_from_mapping(fields, scene.robot, "request"), fields
    except InputError as exc:
        raise input_problem(exc) from None


def _query_document(query) -> dict:
    from trunkplan.planner.scene import _goal_mapping

    doc = {"mode": query.mode, "goal": _goal_mapping(query.goal), "planner": query.planner,
           "time_limit": query.time_limit}
    if query.links is not None:
        doc["links"] = query.links
    if query.seed is not None:
        doc["seed"] = query.seed
    return doc


@router.post("", response_model=PlanResponse, responses=FAILURE,
             dependencies=[Depends(limit_plans), Depends(require_plan_token), Depends(no_nul_in_body)])
async def create_plan(
    req: PlanRequest,
    settings: SettingsDep,
    catalog: CatalogDep,
    pool: PoolDep,
    store: StoreDep,
    link: LinkDep,
    request: Request,
):
    """Plan in a scene (by name: its latest revision; or inline). 200 with the result on SUCCESS; failures
    are 422 problems. Either way the result is stored (``GET /v1/plans/{id}``)."""
    # admission first: a full pool answers 503 before any parsing is paid for; the place is held
    # from here, so concurrent requests cannot all pass the check and parse
    slot = _admit(pool, settings)
    try:
        return await _plan(req, settings, catalog, pool, store, link, request, slot)
    finally:
        if slot is not None:
            slot.release()


def _admit(pool, settings):
    """A reserved place in the pool (its ``reserve``), or for a backend without one the check alone."""
    reserve = getattr(pool, "reserve", None)
    if reserve is not None:
        return reserve()
    if pool.pending >= pool.capacity:
        retry = getattr(pool, "retry_after", settings.retry_after_s)
        raise Problem(503, "SERVER_BUSY", f"{pool.pending} plans are running or queued (capacity {pool.capacity}); "
                      "retry later", headers={"Retry-After": str(retry)})
    return None


async def _plan(req: PlanRequest, settings, catalog: Catalog, pool, store: Store, link: ControllerLink,
                request: Request, slot) -> dict:
    # the outline only (schema, robot, queries, mesh paths): meshes are parsed by the worker
    scene, ref = await asyncio.to_thread(_scene_ref, req, catalog, store)
    query, doc = await asyncio.to_thread(_query, req, scene, link)
    qname = req.query if doc is None else None
    planner_name = req.planner or query.planner
    if planner_name not in PLANNERS:
        raise Problem(422, "INVALID_REQUEST", f"planner: unknown planner {quoted(planner_name)}; "
                      f"known: {', '.join(PLANNERS)}", field="planner")
    time_limit = req.time_limit if req.time_limit is not None else query.time_limit
    if time_limit > settings.max_time_limit:
        raise Problem(422, "INVALID_REQUEST", f"time_limit: {time_limit:g} s exceeds the maximum "
                      f"{settings.max_time_limit:g} s", field="time_limit")
    overrides = {"planner": planner_name, "time_limit": time_limit}
    if req.budget is not None:  # not a query field: run_plan hands it to the posture refinement
        overrides["budget"] = req.budget
    if req.first:  # not a query field either: how parallel attempts are picked
        overrides["first"] = True
    seed = req.seed if req.seed is not None else query.seed
    kw = {"slot": slot} if slot is not None else {}
    try:
        result = await pool.submit(
            run_plan, ref, doc, qname, overrides, seed, req.attempts, req.objective,
            timeout=time_limit + settings.plan_grace_s,  # attempts run side by side: past this the worker is killed
            **kw)
    except InputError as exc:  # the worker's full parse (a mesh or point cloud that does not load)
        raise scene_problem(exc, "scene" if ref["kind"] == "inline" else "") from None
    if ref["kind"] == "stored":   # the revision planned in, whatever the backend's scene cache knows of revisions
        planned = (result.get("scene") or {}).get("hash")
        result["scene"] = {"name": ref["name"], "revision": ref["revision"], "hash": planned or ref["hash"]}
    sref = result.get("scene") or {}
    client = request.client.host if request.client is not None else None
    await asyncio.to_thread(
        store.put_plan, request=_stored_request(req, req.query), result=result,
        robot_hash=result["robot_hash"], scene_name=sref.get("name") if ref["kind"] == "stored" else None,
        scene_revision=sref.get("revision") if ref["kind"] == "stored" else None,
        scene_hash=sref.get("hash"), client=client, plan_id=result["id"])
    if result["status"] != "SUCCESS":
        raise Problem(422, result["status"], result["detail"], title="Planning failed",
                      extra={"plan_id": result["id"], "metrics": result["metrics"]})
    return result


def _stored_request(req: PlanRequest, qname: str | None) -> dict:
    """The request as stored with its plan. An inline scene keeps only the query planned: each of
    its queries may hold a path of thousands of points, and a tokenless client could otherwise
    store 5 MiB a plan (the body's limit); the plan document's scene hash names the whole scene."""
    doc = req.model_dump(mode="json", exclude_none=True)
    scene = doc.get("scene")
    if isinstance(scene, dict) and isinstance(scene.get("queries"), list):
        kept = [q for q in scene["queries"] if isinstance(q, dict) and qname is not None and q.get("name") == qname]
        if len(kept) != len(scene["queries"]):
            doc["scene"] = {**scene, "queries": kept}
            doc["scene_queries_not_stored"] = len(scene["queries"]) - len(kept)
    return doc


@router.get("", response_model=PlanPage)
def list_plans(store: StoreDep,
               scene: Annotated[str | None, Query(max_length=200, description="scene name")] = None,
               status: Annotated[PlanStatus | None, Query(description="a plan status, e.g. SUCCESS")] = None,
               limit: Annotated[int, Query(ge=1, le=1000)] = 50,
               cursor: Annotated[str | None, Query(max_length=512, description="next_cursor of the previous page")]
               = None) -> PlanPage:
    """Stored plans, newest first, filtered by scene name and status; cursor pagination."""
    page = store.list_plans(scene=scene, status=None if status is None else str(status), limit=limit, cursor=cursor)
    return PlanPage(items=[PlanSummary(
        id=p.id, created_at=iso(p.created_at), status=p.status, robot_hash=p.robot_hash, client=p.client,
        scene=None if p.scene_name is None else {"name": p.scene_name, "revision": p.scene_revision,
                                                 "hash": p.scene_hash}) for p in page.items],
        next_cursor=page.next_cursor)


@router.get("/{plan_id}", response_model=PlanResponse, responses={404: {"description": "unknown plan"},
                                                                   410: {"description": "expired (retention)"}})
def get_plan(plan_id: str, entry: PlanEntryDep):
    return entry["plan"]


@router.get("/{plan_id}/setpoints", responses={200: {"content": {"application/x-ndjson": {}},
                                                     "description": "one JSON setpoint a line"},
                                               404: {"description": "unknown plan"}})
def stream_setpoints(plan_id: str, entry: PlanEntryDep,
                     rate_hz: Annotated[float, Query(ge=1.0, le=1000.0, allow_inf_nan=False)] = 100.0):
    """The plan sampled at ``rate_hz`` as the executor streams it: time, actuator lengths [m] and pressures [kPa]."""
    from trunkplan.hardware.model import OctArmModel
    from trunkplan.hardware.trajectory import TooManySetpoints, iter_setpoints, trajectory_from_plan

    plan, robot = entry["plan"], entry["robot"]
    if plan["status"] != "SUCCESS" or not plan["trajectory"]:
        raise Problem(409, "NO_TRAJECTORY", f"plan_id: plan {plan_id} has status {plan['status']} and no trajectory",
                      field="plan_id")
    if robot.actuators is None:
        raise Problem(409, "NO_ACTUATORS", f"robot {robot.name} has no actuators section", field="plan_id")
    try:
        _, blocks = iter_setpoints(OctArmModel(robot), trajectory_from_plan(plan), rate_hz)
    except TooManySetpoints as exc:
        raise Problem(422, "INVALID_REQUEST", str(exc), field="rate_hz") from None

    def lines():  # one block of setpoints sampled at a time: memory stays small for any plan
        seq, out = 0, []
        for sp in blocks:
            for i in range(len(sp)):
                out.append(json.dumps({"seq": seq, "t": float(sp.t[i]), "lengths": sp.lengths[i].tolist(),
                                       "pressures_kpa": sp.pressures[i].tolist()}) + "\n")
                seq += 1
                if len(out) == 64:
                    yield "".join(out)
                    out = []
        if out:
            yield "".join(out)

    return StreamingResponse(lines(), media_type="application/x-ndjson")
