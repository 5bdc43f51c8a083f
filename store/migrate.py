"""Schema versions: Alembic run programmatically on a connection trunkplan opened.

The migration scripts ship inside the package (``trunkplan/store/migrations``); no
``alembic.ini`` is read. SQLite files are upgraded when a store opens them; PostgreSQL
only by :func:`upgrade` (``trunkplan db upgrade``).

Alembic is imported only when a schema is read through it or changed: a store whose database is
already at :data:`HEAD` opens without it (:func:`at_head`), which keeps it out of the service
process (10 MiB resident).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import sqlalchemy as sa

if TYPE_CHECKING:
    from alembic.config import Config
    from alembic.script import ScriptDirectory

#: The newest revision of ``migrations/versions`` (a test checks it is Alembic's head).
HEAD = "0002"

MIGRATIONS = Path(__file__).resolve().parent / "migrations"


def config(connection: sa.Connection | None = None) -> Config:
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.attributes["connection"] = connection
    return cfg


def script() -> ScriptDirectory:
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(config())


def head() -> str:
    """The newest revision this trunkplan knows."""
    return script().get_current_head()


def revisions() -> list[str]:
    """Every known revision, oldest first."""
    return [r.revision for r in reversed(list(script().walk_revisions()))]


def current(connection: sa.Connection) -> str | None:
    """The database's revision (None: no trunkplan schema yet)."""
    from alembic.runtime.migration import MigrationContext

    return MigrationContext.configure(connection).get_current_revision()


def at_head(connection: sa.Connection) -> bool:
    """Whether the database is at :data:`HEAD`, read from Alembic's version table without Alembic."""
    if not sa.inspect(connection).has_table("alembic_version"):
        return False
    rows = connection.execute(sa.text("SELECT version_num FROM alembic_version")).scalars().all()
    return rows == [HEAD]


def upgrade(engine: sa.Engine, revision: str = "head") -> tuple[str | None, str | None]:
    """Upgrade to ``revision``; returns (before, after). One transaction: all or nothing.

    Concurrent upgrades of one database serialize (SQLite: ``BEGIN IMMEDIATE``; PostgreSQL:
    an advisory transaction lock), so the second finds nothing left to do.
    """
    from alembic import command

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


def foreign_tables(conn) -> list[str]:
    """Tables of the database that are not trunkplan's (another application's), sorted."""
    import sqlalchemy as sa

    from .schema import metadata

    return sorted(set(sa.inspect(conn).get_table_names()) - set(metadata.tables) - {"alembic_version"})
