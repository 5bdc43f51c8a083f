"""Dependencies shared by the routers; tests override these, not globals."""

from __future__ import annotations

from fastapi import Request

from .catalog import Catalog
from .settings import Settings


def get_app_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_catalog(request: Request) -> Catalog:
    return request.app.state.catalog
