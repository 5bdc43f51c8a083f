"""The FastAPI application: routers, problem+json errors, limits, lifespan.

Start-up (the lifespan, ARCHITECTURE.md §8.1): open the store (SQLite is migrated; an
outdated PostgreSQL schema refuses to start), import the shipped scenes as revision 1, mark
executions left running by a dead process FAILED/INTERRUPTED, then the planning pool, the
controller lease and the controller connection.
"""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI
from trunkplan.store import Retention, StoreError, open_store

from . import errors
from .catalog import Catalog
from .controller_link import ControllerLink
from .jobs import PlanPool
from .limits import BodyLimit, NoNul, StreamingGate
from .records import PlanEntries, database_problem, store_problem
from .routers import controller, executions, health, kinematics, live, plans, robots, scenes
from .security import FailureTracker, RateLimiter, TokenFirst
from .settings import Settings, get_settings
from .warmup import warm_catalog

log = logging.getLogger("trunkplan.service")


def open_service_store(settings: Settings):
    """The store the settings name (``database_url``, else the SQLite file in ``data_dir``), with their
    retention. Raises :class:`~trunkplan.store.SchemaOutdated` (PostgreSQL behind) and friends."""
    url = settings.database_url.get_secret_value() if settings.database_url is not None else None
    retention = Retention(plan_max_age_s=settings.plan_max_age_s, plan_max_count=settings.plan_max_count,
                          execution_max_age_s=settings.execution_max_age_s,
                          execution_max_count=settings.execution_max_count,
                          sweep_interval_s=settings.retention_sweep_s)
    return open_store(url, settings.data_dir, retention=retention)


def create_app(settings: Settings | None = None, store=None, seeded: bool = False, pool=None) -> FastAPI:
    """The app; ``store`` (optional) is an open store it then owns (``trunkplan serve`` opens it first,
    to refuse an outdated schema before serving), else the lifespan opens the one the settings name;
    ``seeded``: the store holds the scenes folder's scenes already (``serve`` seeds it first);
    ``pool``: a planner pool it then owns (``serve`` starts Ray's actors first, to refuse in one line
    a cluster that cannot start them), else the lifespan makes the one the settings name."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        catalog: Catalog = app.state.catalog
        st = app.state.given_store or open_service_store(settings)
        app.state.given_store = None
        try:
            if not seeded:
                st.seed_scenes(settings.scenes_dir)
            interrupted = st.recover_interrupted()
            if interrupted:
                log.warning("executions left running by a stopped process, now FAILED/INTERRUPTED: %s",
                            ", ".join(interrupted))
            st.start_retention()  # on a thread of its own: no request waits for a sweep
            app.state.store = st
            app.state.plans = PlanEntries(st)
            app.state.pool = pool if pool is not None else make_pool(settings, catalog)
            app.state.pool.start(before_ready=lambda: warm_catalog(catalog))
            app.state.link = ControllerLink(catalog.robot(settings.robot), settings.controller, st,
                                            address=settings.address, lease_ttl_s=settings.lease_ttl_s,
                                            simulator=settings.simulator, gate=app.state.streaming_gate)
            try:
                app.state.link.start_up()
            except Exception as exc:  # serve anyway: planning works, executions answer 503 until it is reachable
                log.warning("controller %s: not connected at start-up: %s", settings.controller, exc)
            try:
                yield
            finally:
                app.state.link.close()
                app.state.pool.shutdown()
        finally:
            st.close()

    app = FastAPI(
        title="trunkplan",
        summary="Obstacle-aware redundancy planning for multi-section continuum manipulators",
        version=health.VERSION,
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.catalog = Catalog(settings.scenes_dir)
    app.state.given_store = store
    app.state.auth_failures = FailureTracker(settings.auth_failures)
    app.state.plan_limiter = RateLimiter(settings.plan_rate_per_s, settings.plan_burst)
    errors.install(app)
    app.add_exception_handler(StoreError, lambda r, e: errors.problem_response(store_problem(e)))
    import sqlalchemy as sa

    app.add_exception_handler(sa.exc.OperationalError, lambda r, e: errors.problem_response(database_problem(e)))
    kinematics.add_hot_routes(app)  # the hot route first, not behind an included router
    for module in (health, kinematics, robots, scenes, plans, executions, controller, live):
        app.include_router(module.router)
    # large bodies wait while the controller streams: their parsing holds the interpreter lock
    app.state.streaming_gate = StreamingGate(lambda: _streaming(app), settings.streaming_body_bytes)
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes, gate=app.state.streaming_gate)
    app.add_middleware(NoNul)  # before any route hands a NUL to the database (after a write's token)
    app.add_middleware(TokenFirst)  # a write without its token is refused before its body is read
    app.add_middleware(errors.HeadAsGet)  # outermost: HEAD is the GET without its body
    app.openapi = lambda: _openapi(app)
    return app


def _streaming(app) -> bool:
    link = getattr(app.state, "link", None)
    return link is not None and link.streaming


def make_pool(settings: Settings, catalog: Catalog | None = None):
    """The planner backend ``settings.planner`` names: local worker processes, or actors on a Ray cluster.

    Local workers warm up on the catalog's scenes folder when ``settings.warm_up`` (readiness)."""
    if settings.planner == "ray":
        from .ray_pool import RayPlanPool

        return RayPlanPool(address=settings.ray_address, queue=settings.queue_size,
                           retry_after_s=settings.retry_after_s, actors=settings.ray_actors,
                           grace_s=settings.plan_grace_s)
    warm = (str(catalog.scenes_dir), str(catalog.robots_dir)) if settings.warm_up and catalog is not None else None
    return PlanPool(settings.pool_size, settings.queue_size, settings.retry_after_s, settings.worker_memory_mb,
                    warm=warm)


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
            guarded = "401" in responses or op.get("operationId", "").startswith("create_plan")
            if guarded:
                codes |= {"401": "bearer token missing", "403": "bearer token not valid here",
                          "429": "too many requests or failed tokens from this client; see Retry-After"}
            for code, text in codes.items():
                responses.setdefault(code, {"description": text})
            for code, resp in responses.items():
                if code.startswith(("4", "5")):
                    resp["content"] = problem
    app.openapi_schema = doc
    return doc
