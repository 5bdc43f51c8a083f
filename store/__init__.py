"""Stored state: scene revisions, plans, executions, execution logs, controller leases.

One interface (:class:`Store`), two backends on SQLAlchemy 2 (:class:`SqlStore`):

- SQLite, the embedded default: ``<data dir>/trunkplan.sqlite3`` (the data directory is
  :func:`trunkplan.locations.data_dir`, ``TRUNKPLAN_DATA_DIR``), WAL mode, migrated to the
  newest schema automatically when opened;
- PostgreSQL by URL (``TRUNKPLAN_DATABASE_URL=postgresql://user:pass@host/db``, psycopg 3),
  for deployments and several service processes sharing one store; migrated only by
  ``trunkplan db upgrade`` (opening an outdated schema raises :class:`SchemaOutdated`).

Imports: the standard library, SQLAlchemy, Alembic, PyYAML and :mod:`trunkplan.locations`;
the service imports this, this imports nothing of the service.
"""

from __future__ import annotations

import os
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.exc import ArgumentError

from .base import (
    INTERRUPTED,
    Conflict,
    ExecutionRecord,
    InvalidInput,
    Lease,
    LogRow,
    NotFound,
    Page,
    PlanExpired,
    PlanRecord,
    Retention,
    SceneInfo,
    SceneRevision,
    SchemaOutdated,
    SchemaTooNew,
    Store,
    StoreError,
    canonical_json,
    content_hash,
)
from .lease import LeaseKeeper
from .sql import SqlStore

URL_ENV = "TRUNKPLAN_DATABASE_URL"
SQLITE_NAME = "trunkplan.sqlite3"

__all__ = [
    "INTERRUPTED", "Conflict", "ExecutionRecord", "InvalidInput", "Lease", "LeaseKeeper", "LogRow", "NotFound",
    "Page", "PlanExpired", "PlanRecord", "Retention", "SceneInfo", "SceneRevision", "SchemaOutdated",
    "SchemaTooNew", "SqlStore", "Store", "StoreError", "canonical_json", "content_hash", "database_url",
    "existing_data_dir", "open_store", "resolve_url",
]


def database_url(text: str, field: str = "database_url") -> sa.URL:
    """A user's database URL as a SQLAlchemy URL with trunkplan's driver (psycopg 3 for PostgreSQL);
    :class:`InvalidInput` naming ``field`` (where the URL came from) for anything else."""
    text = text.strip()
    scheme, sep, rest = text.partition("://")
    userinfo = rest.split("?", 1)[0].rpartition("@")[0] if sep and not scheme.startswith("sqlite") else ""
    if any(c in userinfo for c in "@/#?"):
        # nothing of it is echoed: the part before the last @ holds the password
        raise InvalidInput(field, "the user or password holds '@', '/', '#' or '?': percent-encode them "
                           "(e.g. '@' as %40, '/' as %2F) in postgresql://USER:PASSWORD@HOST:PORT/DATABASE")
    try:
        url = sa.make_url(text)
        url.port  # noqa: B018 (a port that is no number raises here, not later)
    except (ArgumentError, ValueError):
        raise InvalidInput(field, "expected postgresql://USER:PASSWORD@HOST:PORT/DATABASE or "
                           "sqlite:///FILE (percent-encode '@', ':', '/', '#' in a password)") from None
    backend = url.get_backend_name()
    if backend in ("postgresql", "postgres"):
        return url.set(drivername="postgresql+psycopg")
    if backend == "sqlite":
        if not url.database or url.database == ":memory:":
            raise InvalidInput(field, "an SQLite store is a file: sqlite:///PATH")
        return url.set(drivername="sqlite+pysqlite")
    raise InvalidInput(field, f"unsupported database {backend!r}: expected postgresql:// or sqlite:///")


def existing_data_dir(data_dir_arg: str | None, database_url_text: str | None = None) -> Path | None:
    """For a command that only reads (``db status``, ``executions``): the ``--data-dir`` path (None
    when not given), after checking that the database the read would open exists, in the order
    :func:`resolve_url` picks it (``--database-url``, ``TRUNKPLAN_DATABASE_URL``, the data folder:
    ``--data-dir``, ``TRUNKPLAN_DATA_DIR``, the per-user one). :class:`InvalidInput` names where a
    missing one came from, so that a mistyped folder or file is said, never created with an empty
    database in it. An empty ``--data-dir`` is an error (an unset shell variable), not the default."""
    from trunkplan import locations

    if data_dir_arg is not None and not data_dir_arg.strip():
        raise InvalidInput("--data-dir", "expected a folder, got ''")
    env = os.environ.get(URL_ENV, "").strip()
    if database_url_text or (env and data_dir_arg is None):
        where = "--database-url" if database_url_text else URL_ENV
        url = database_url(database_url_text or env, where)
        if url.get_backend_name() == "sqlite" and not Path(url.database).expanduser().is_file():
            raise InvalidInput(where, f"no SQLite database file {url.database}")
        return None
    if data_dir_arg is not None:
        folder, where = locations.user_path(data_dir_arg), "--data-dir"
    else:
        folder = locations.data_dir()
        where = locations.DATA_ENV if os.environ.get(locations.DATA_ENV) else "the per-user data folder"
    if not (folder / SQLITE_NAME).is_file():
        shown = data_dir_arg if data_dir_arg is not None else str(folder)
        raise InvalidInput(where, f"no trunkplan database in {shown} (`trunkplan db upgrade --data-dir {shown}` "
                           "creates one)")
    return None if data_dir_arg is None else folder


def resolve_url(database_url_text: str | None = None, data_dir: str | os.PathLike | None = None
                ) -> tuple[sa.URL, str]:
    """Which database a command or the service uses, and how ``trunkplan db upgrade`` names it.

    An explicit URL, else ``TRUNKPLAN_DATABASE_URL``, else the SQLite file in ``data_dir``
    (else in :func:`trunkplan.locations.data_dir`). The data directory is created (mode 0700).
    """
    from trunkplan import locations

    if database_url_text:
        url = database_url(database_url_text, "--database-url")
        shown = url.set(drivername=url.get_backend_name()).render_as_string(hide_password=True)
        return url, f"trunkplan db upgrade --database-url '{shown}'"
    env = os.environ.get(URL_ENV, "").strip()
    if env and data_dir is None:
        return database_url(env, URL_ENV), f"trunkplan db upgrade   (with {URL_ENV} set as now)"
    folder = Path(data_dir).expanduser().resolve() if data_dir is not None else locations.data_dir()
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    return sa.URL.create("sqlite+pysqlite", database=str(folder / SQLITE_NAME)), \
        f"trunkplan db upgrade --data-dir {folder}"


def open_store(database_url: str | None = None, data_dir: str | os.PathLike | None = None, *,
               retention: Retention | None = None, migrate: bool | None = None, **options) -> SqlStore:
    """Open the store in effect (see :func:`resolve_url`).

    ``migrate``: None = SQLite yes, PostgreSQL no (raise :class:`SchemaOutdated` instead).
    ``options`` go to :class:`SqlStore` (``clock``, ``synchronous``, ``log_interval``, ``read_only``:
    for commands that only read, also from read-only folders and media).
    """
    url, command = resolve_url(database_url, data_dir)
    return SqlStore(url, migrate_schema=migrate, retention=retention, upgrade_command=command, **options)
