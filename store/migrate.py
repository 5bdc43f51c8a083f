"""Schema versions: Alembic run programmatically on a connection trunkplan opened.

The migration scripts ship inside the package (``trunkplan/store/migrations``); no
``alembic.ini`` is read. SQLite files are upgraded when a store opens them; PostgreSQL
only by :func:`upgrade` (``trunkplan db upgrade``).
"""

from __future__ import annotations

from pathlib import Path

import sqlalchemy as sa
from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory

MIGRATIONS = Path(__file__).resolve().parent / "migrations"


def config(connection: sa.Connection | None = None) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.attributes["connection"] = connection
    return cfg


def script() -> ScriptDirectory:
    return ScriptDirectory.from_config(config())


def head() -> str:
    """The newest revision this trunkplan knows."""
    return script().get_current_head()


def revisions() -> list[str]:
    """Every known revision, oldest first."""
    return [r.revision for r in reversed(list(script().walk_revisions()))]


def current(connection: sa.Connection) -> str | None:
    """The database's revision (None: no trunkplan schema yet)."""
    return MigrationContext.configure(connection).get_current_revision()


def upgrade(engine: sa.Engine, revision: str = "head") -> tuple[str | None, str | None]:
    """Upgrade to ``revision``; returns (before, after). One transaction: all or nothing.

    Concurrent upgrades of one database serialize (SQLite: ``BEGIN IMMEDIATE``; PostgreSQL:
    an advisory transaction lock), so the second finds nothing left to do.
    """
    with engine.connect() as conn:
        if conn.dialect.name == "sqlite":
            conn = conn.execution_options(trunkplan_immediate=True)
        with conn.begin():
            if conn.dialect.name == "postgresql":
                conn.execute(sa.text("SELECT pg_advisory_xact_lock(7412260512)"))
            before = current(conn)
            command.upgrade(config(conn), revision)
            after = current(conn)
    return before, after
