"""The resources routes get through FastAPI dependencies (ARCHITECTURE.md §8).

:func:`~trunkplan.service.app.create_app` makes each resource once (settings and the catalog at
creation; the store, job pool and controller link in the lifespan) and keeps it on
``app.state``; this module is the only reader of ``app.state``. Routes declare what they use
with the ``Annotated`` aliases below, and tests swap a resource with
``app.dependency_overrides[get_…]``. Plans and executions live in the store
(:mod:`trunkplan.store`); :func:`get_plan_entry` and :func:`get_execution` resolve a path's id
(404 problem when unknown, 410 for an expired plan); the controller link keeps only the
executions running in this process (their live events).
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends
from starlette.requests import HTTPConnection  # a Request or a WebSocket: the same dependencies serve both
from trunkplan.store import Store

from .catalog import Catalog
from .controller_link import ControllerLink, Execution
from .jobs import PlanPool
from .limits import StreamingGate
from .records import PlanEntries
from .settings import Settings


def get_app_settings(request: HTTPConnection) -> Settings:
    return request.app.state.settings


def get_catalog(request: HTTPConnection) -> Catalog:
    return request.app.state.catalog


def get_pool(request: HTTPConnection) -> PlanPool:
    return request.app.state.pool


def get_store(request: HTTPConnection) -> Store:
    return request.app.state.store


def get_plan_store(request: HTTPConnection) -> PlanEntries:
    return request.app.state.plans


def get_auth_failures(request: HTTPConnection):
    """The per-client record of failed tokens (:class:`~trunkplan.service.security.FailureTracker`)."""
    return request.app.state.auth_failures


def get_app_table(request: HTTPConnection, name: str, build):
    """A table the app derives from itself once (``build(app)``, e.g. from its OpenAPI paths), kept
    on the app under ``name``."""
    tables = getattr(request.app.state, "tables", None)
    if tables is None:
        tables = request.app.state.tables = {}
    if name not in tables:
        tables[name] = build(request.app)
    return tables[name]


def get_plan_limiter(request: HTTPConnection):
    """The per-client rate limit of ``POST /v1/plans`` (:class:`~trunkplan.service.security.RateLimiter`)."""
    return request.app.state.plan_limiter


def get_link(request: HTTPConnection) -> ControllerLink:
    return request.app.state.link


def get_streaming_gate(request: HTTPConnection) -> StreamingGate:
    """Large bodies against hardware streaming (:class:`~trunkplan.service.limits.StreamingGate`)."""
    return request.app.state.streaming_gate


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
CatalogDep = Annotated[Catalog, Depends(get_catalog)]
PoolDep = Annotated[PlanPool, Depends(get_pool)]
StoreDep = Annotated[Store, Depends(get_store)]
PlanStoreDep = Annotated[PlanEntries, Depends(get_plan_store)]
LinkDep = Annotated[ControllerLink, Depends(get_link)]
GateDep = Annotated[StreamingGate, Depends(get_streaming_gate)]


def get_plan_entry(plan_id: str, plans: PlanStoreDep) -> dict:
    """The stored ``{"plan": …, "robot": …, "record": …}`` of the path's ``plan_id``."""
    return plans.get(plan_id)


def get_execution(execution_id: str, link: LinkDep) -> Execution:
    """The execution of the path's ``execution_id``."""
    return link.get(execution_id)


PlanEntryDep = Annotated[dict, Depends(get_plan_entry)]
ExecutionDep = Annotated[Execution, Depends(get_execution)]
