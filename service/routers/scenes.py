"""Scene files (``scenes/*.yaml``): list, read, validate-and-store."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends, Response

from ..deps import CatalogDep
from ..errors import Problem
from ..schemas import SceneStored, SceneSummary
from ..security import require_token

router = APIRouter(prefix="/v1/scenes", tags=["scenes"])


def _summary(scene) -> dict:
    return {"name": scene.name, "robot": scene.robot.name, "obstacles": len(scene.obstacles),
            "queries": [q.name for q in scene.queries], "description": scene.description or ""}


@router.get("", response_model=list[SceneSummary])
def list_scenes(catalog: CatalogDep) -> list[SceneSummary]:
    """Every valid scene in the scenes folder (invalid files are left out: `trunkplan scenes check` names them)."""
    out = []
    for name in catalog.scene_names():
        try:
            out.append(SceneSummary(**_summary(catalog.scene(name))))
        except Problem:
            continue
    return out


@router.get("/{name}", response_model=dict[str, Any], responses={404: {"description": "unknown scene"}})
def get_scene(name: str, catalog: CatalogDep) -> dict[str, Any]:
    """The scene as its ``trunkplan-scene/1`` document."""
    return catalog.scene_document(name)


@router.put("/{name}", response_model=SceneStored, dependencies=[Depends(require_token)],
            responses={201: {"description": "created"}, 422: {"description": "invalid scene; nothing stored"},
                       401: {"description": "bearer token missing"}, 403: {"description": "bearer token wrong"}})
def put_scene(
    name: str,
    response: Response,
    catalog: CatalogDep,
    document: Annotated[dict[str, Any], Body(description="a trunkplan-scene/1 document as JSON")],
) -> SceneStored:
    """Validate and store a scene atomically; an invalid upload changes nothing."""
    scene, created = catalog.put_scene(name, document)
    response.status_code = 201 if created else 200
    return SceneStored(**_summary(scene), created=created)
