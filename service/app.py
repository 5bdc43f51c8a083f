"""The FastAPI application: routers, problem+json errors, limits, lifespan."""

from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI

from . import errors
from .limits import BodyLimit
from .catalog import Catalog
from .routers import health, kinematics, robots, scenes
from .settings import Settings, get_settings


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        yield

    app = FastAPI(
        title="trunkplan",
        summary="Obstacle-aware redundancy planning for multi-section continuum manipulators",
        version=health.VERSION,
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.catalog = Catalog(settings.scenes_dir)
    errors.install(app)
    for module in (health, kinematics, robots, scenes):
        app.include_router(module.router)
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    return app
