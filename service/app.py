"""The FastAPI application: routers, problem+json errors, limits, lifespan."""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI

from . import errors
from .catalog import Catalog
from .controller_link import ControllerLink
from .jobs import PlanPool, PlanStore
from .limits import BodyLimit
from .routers import controller, executions, health, kinematics, plans, robots, scenes
from .settings import Settings, get_settings
from .warmup import warm_catalog

log = logging.getLogger("trunkplan.service")


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        catalog: Catalog = app.state.catalog
        app.state.plans = PlanStore(settings.plan_store_size)
        app.state.pool = PlanPool(settings.pool_size, settings.queue_size, settings.retry_after_s,
                                  warm=(str(catalog.scenes_dir), str(catalog.robots_dir)) if settings.warm_up else None)
        app.state.pool.start(before_ready=lambda: warm_catalog(catalog))
        app.state.link = ControllerLink(catalog.robot(settings.robot), settings.controller)
        try:
            app.state.link.open()
        except Exception as exc:  # serve anyway: planning works, executions answer 503 until it is reachable
            log.warning("controller %s: not connected at start-up: %s", settings.controller, exc)
        try:
            yield
        finally:
            app.state.link.close()
            app.state.pool.shutdown()

    app = FastAPI(
        title="trunkplan",
        summary="Obstacle-aware redundancy planning for multi-section continuum manipulators",
        version=health.VERSION,
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.catalog = Catalog(settings.scenes_dir)
    errors.install(app)
    for module in (health, kinematics, robots, scenes, plans, executions, controller):
        app.include_router(module.router)
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    app.openapi = lambda: _openapi(app)
    return app


def _openapi(app: FastAPI) -> dict:
    """FastAPI's document, with every error response described as problem+json."""
    if app.openapi_schema:
        return app.openapi_schema
    from fastapi.openapi.utils import get_openapi

    from .schemas import ProblemModel

    doc = get_openapi(title=app.title, version=app.version, summary=app.summary, routes=app.routes)
    schemas = doc.setdefault("components", {}).setdefault("schemas", {})
    schemas["Problem"] = ProblemModel.model_json_schema(ref_template="#/components/schemas/{model}")
    for name in ("HTTPValidationError", "ValidationError"):
        schemas.pop(name, None)
    problem = {"application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}}
    for path, ops in doc.get("paths", {}).items():
        for op in ops.values():
            responses = op.setdefault("responses", {})
            codes = {"422": "invalid request", "500": "unexpected server error"}
            if "requestBody" in op:
                codes |= {"400": "unreadable request body", "413": "request body too large"}
            if "{" in path or op.get("operationId", "").startswith("create_plan"):
                codes["404"] = "not found"
            for code, text in codes.items():
                responses.setdefault(code, {"description": text})
            for code, resp in responses.items():
                if code.startswith(("4", "5")):
                    resp["content"] = problem
    app.openapi_schema = doc
    return doc
