"""Scenes with revisions, in the store: list, read (any revision), validate-and-store a new revision.

The shipped scene files are imported as revision 1 of their names when a store is first
opened; every ``PUT`` stores a new revision; planning a scene by name uses its latest revision.
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends, Query, Response
from trunkplan.formats import InputError
from trunkplan.store.base import iso

from ..catalog import scene_problem
from ..deps import CatalogDep, PoolDep, StoreDep
from ..errors import Problem, quoted
from ..jobs import PlanPool, scene_hash_job
from ..limits import no_nul_in_body
from ..schemas import SceneRevisionModel, SceneStored, SceneSummary
from ..security import require_token

router = APIRouter(prefix="/v1/scenes", tags=["scenes"])


def _summary(scene) -> dict:
    return {"name": scene.name, "robot": scene.robot.name, "obstacles": scene.obstacle_count,
            "queries": [q.name for q in scene.queries], "description": scene.description or ""}


@router.get("", response_model=list[SceneSummary])
def list_scenes(catalog: CatalogDep, store: StoreDep) -> list[SceneSummary]:
    """Every stored scene at its latest revision (invalid ones are left out). No mesh is parsed: the
    summary comes from the document's outline."""
    out = []
    for info in store.list_scenes():
        try:
            scene, _ = catalog.stored_outline(store, info.name)
        except Problem:
            continue
        out.append(SceneSummary(**_summary(scene)))
    return out


@router.get("/{name}", response_model=dict[str, Any], responses={404: {"description": "unknown scene or revision"}})
def get_scene(name: str, catalog: CatalogDep, store: StoreDep, response: Response,
              revision: Annotated[int | None, Query(ge=1, le=2**31 - 1, description="default: the latest")] = None
              ) -> dict[str, Any]:
    """The scene as its ``trunkplan-scene/1`` document; headers ``Scene-Revision`` and ``Scene-Hash``."""
    scene, rev = catalog.stored_outline(store, name, revision)  # the hash without parsing a mesh
    response.headers["Scene-Revision"] = str(rev.revision)
    response.headers["Scene-Hash"] = scene.hash
    return rev.content


@router.get("/{name}/revisions", response_model=list[SceneRevisionModel],
            responses={404: {"description": "unknown scene"}})
def scene_revisions(name: str, catalog: CatalogDep, store: StoreDep) -> list[SceneRevisionModel]:
    """Every revision of the scene, oldest first."""
    out = []
    for rev in store.scene_revisions(name):
        scene, _ = catalog.stored_outline(store, name, rev.revision)
        out.append(SceneRevisionModel(revision=rev.revision, hash=scene.hash, created_at=iso(rev.created_at),
                                      source=rev.source))
    if not out:
        raise Problem(404, "NOT_FOUND", f"name: no stored scene {quoted(name)}", field="name")
    return out


@router.put("/{name}", response_model=SceneStored, dependencies=[Depends(require_token), Depends(no_nul_in_body)],
            responses={201: {"description": "created"}, 422: {"description": "invalid scene; nothing stored"},
                       401: {"description": "bearer token missing"}, 403: {"description": "bearer token wrong"}})
async def put_scene(
    name: str,
    response: Response,
    catalog: CatalogDep,
    store: StoreDep,
    pool: PoolDep,
    document: Annotated[dict[str, Any], Body(description="a trunkplan-scene/1 document as JSON")],
) -> SceneStored:
    """Validate the scene and store it as a new revision; an invalid upload changes nothing, and so
    does the content of the latest revision again (200, ``new_revision`` false: PUT is idempotent).

    The structure is checked here; a scene with meshes or point clouds is then built in a planning
    worker (the server never parses meshes), so it takes a place in the pool like a plan (503 when full)."""
    data, outline = await asyncio.to_thread(catalog.check_upload, name, document)
    digest = await _scene_hash(data, name, catalog, pool)
    rev = await asyncio.to_thread(store.put_scene, name, data)
    created = rev.revision == 1 and rev.new
    response.status_code = 201 if created else 200
    return SceneStored(**_summary(outline), created=created, new_revision=rev.new, revision=rev.revision, hash=digest)


#: Seconds a worker may take to build an uploaded scene (bounded meshes: far less).
UPLOAD_TIMEOUT_S = 60.0


async def _scene_hash(data: dict, name: str, catalog, pool) -> str:
    """The full scene's content hash (meshes and clouds read): in a worker when it has geometry files."""
    args = (data, str(catalog.scenes_dir), f"{name}.yaml", str(catalog.robots_dir))
    files = any(isinstance(o, dict) and o.get("shape") in ("mesh", "pointcloud") for o in data.get("obstacles") or ())
    try:
        if files and isinstance(pool, PlanPool):
            return await pool.submit(scene_hash_job, *args, timeout=UPLOAD_TIMEOUT_S)
        return await asyncio.to_thread(scene_hash_job, *args)
    except InputError as exc:
        raise scene_problem(exc) from None
