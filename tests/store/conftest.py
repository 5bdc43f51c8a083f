"""Fixtures of the store suite: every contract test runs on SQLite and on PostgreSQL.

One throwaway PostgreSQL cluster per test session (trunkplan.store.testing), one fresh
database per test. Where the server binaries are missing the PostgreSQL cases skip with
the reason; with CI=true they fail instead.
"""

from __future__ import annotations

import os
import warnings

import pytest
from trunkplan.store import open_store
from trunkplan.store.testing import ThrowawayPostgres, unavailable_reason


@pytest.fixture(scope="session")
def pg_cluster():
    reason = unavailable_reason()
    if reason:
        if os.environ.get("CI", "").strip().lower() == "true":
            pytest.fail(f"PostgreSQL store tests must run in CI but cannot: {reason}")
        message = f"POSTGRESQL STORE TESTS SKIPPED: {reason}"
        warnings.warn(message, stacklevel=1)
        pytest.skip(message)
    with ThrowawayPostgres() as pg:
        yield pg


@pytest.fixture(params=["sqlite", "postgresql"])
def backend(request) -> str:
    return request.param


@pytest.fixture
def db_url(backend, tmp_path, request) -> str:
    """A fresh, empty database of the backend (PostgreSQL: not yet migrated)."""
    if backend == "sqlite":
        return f"sqlite:///{tmp_path / 'store.sqlite3'}"
    pg = request.getfixturevalue("pg_cluster")
    return pg.create_database()


@pytest.fixture
def store(db_url):
    s = open_store(db_url, migrate=True)
    yield s
    s.close()


class Clock:
    """A clock the test moves by hand (the store takes any callable)."""

    def __init__(self, t: float = 1_800_000_000.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def clock() -> Clock:
    return Clock()
