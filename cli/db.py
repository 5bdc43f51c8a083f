"""``trunkplan db upgrade|status [--database-url URL | --data-dir DIR] [--json]``: the store's schema.

``upgrade`` migrates the database to the newest schema revision this trunkplan knows (one
transaction; running it again does nothing). SQLite stores are also upgraded whenever they
are opened; a PostgreSQL store only by this command. ``status`` shows the database's
revision and the newest one without changing anything. The database is the one the
service would use: ``--database-url``, else ``TRUNKPLAN_DATABASE_URL``, else the SQLite
file in ``--data-dir`` / ``TRUNKPLAN_DATA_DIR`` / the per-user data directory.
Exit codes: 0 done (``status``: up to date), 1 the database failed or (``status``) needs an
upgrade, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    for name, help_ in (("upgrade", "migrate the database to the newest schema revision"),
                        ("status", "show the database's schema revision and the newest one")):
        p = sub.add_parser(name, help=help_, description=help_)
        where = p.add_mutually_exclusive_group()
        where.add_argument("--database-url", metavar="URL",
                           help="postgresql://USER:PASSWORD@HOST:PORT/DB or sqlite:///FILE "
                                "(default: $TRUNKPLAN_DATABASE_URL, else the SQLite file in the data directory)")
        where.add_argument("--data-dir", metavar="DIR",
                           help="the data directory whose SQLite file to use (default: $TRUNKPLAN_DATA_DIR or "
                                "the per-user data directory)")
        p.add_argument("--json", action="store_true", help="print one JSON document on stdout")


def _fail(message: str, code: int) -> int:
    print(f"trunkplan db: {message}", file=sys.stderr)
    return code


def run(args: argparse.Namespace) -> int:
    import sqlalchemy as sa
    from trunkplan import locations
    from trunkplan.store import InvalidInput, StoreError, existing_data_dir, migrate, resolve_url
    from trunkplan.store.sql import make_engine, sqlite_writable

    try:
        if args.action == "status":  # a read: a mistyped folder or file is said, not created
            data_dir = existing_data_dir(args.data_dir, args.database_url)
        elif args.data_dir is not None and not args.data_dir.strip():  # an unset shell variable, not the default
            raise InvalidInput("--data-dir", "expected a folder, got ''")
        else:
            data_dir = locations.user_path(args.data_dir) if args.data_dir else None
        url, _ = resolve_url(args.database_url, data_dir)
    except InvalidInput as exc:
        return _fail(str(exc), 2)
    except OSError as exc:
        return _fail(f"--data-dir: cannot create the data directory: {exc.strerror}", 2)
    shown = url.set(drivername=url.get_backend_name()).render_as_string(hide_password=True)
    # the revision is read without writing (status, and an upgrade with nothing to do, also work on
    # read-only media); an upgrade that has work opens the database for writing
    existing = url.get_backend_name() == "sqlite" and bool(url.database) and Path(url.database).is_file()
    read_only = args.action == "status" or existing
    engine = make_engine(url, pool_size=1, read_only=read_only)
    head = migrate.head()
    try:
        with engine.connect() as conn:
            before = migrate.current(conn)
            others = migrate.foreign_tables(conn)
        if before is not None and before not in migrate.revisions():
            return _fail(f"the database {shown} has schema revision {before}, unknown to this trunkplan "
                         f"(newest known: {head}): a newer trunkplan migrated it, or it is another "
                         "application's", 1)
        if before is None and others and args.action == "upgrade":  # not empty: another application's
            listed = ", ".join(others[:5]) + (", …" if len(others) > 5 else "")
            return _fail(f"the database {shown} holds tables of another application ({listed}) and no trunkplan "
                         "schema: give trunkplan a database of its own", 1)
        after = before
        if args.action == "upgrade" and before != head:
            if read_only:
                engine.dispose()
                engine = make_engine(url, pool_size=1)
            before, after = migrate.upgrade(engine)
    except StoreError as exc:  # a store on read-only media that cannot be read there
        return _fail(str(exc), 1)
    except sa.exc.SQLAlchemyError as exc:
        reason = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
        if args.action == "upgrade" and url.get_backend_name() == "sqlite" and url.database \
                and not Path(url.database).expanduser().parent.is_dir():
            reason += f" (the folder {Path(url.database).expanduser().parent} does not exist)"
        elif args.action == "upgrade" and url.get_backend_name() == "sqlite" and url.database \
                and not sqlite_writable(url.database):
            reason += " (the database file or its folder is read-only: `db status` and the reads still work)"
        return _fail(f"{shown}: {reason}", 1)
    finally:
        engine.dispose()
    doc = {"database": shown, "backend": url.get_backend_name(), "before": before, "revision": after,
           "head": head, "up_to_date": after == head}
    if args.json:
        print(json.dumps(doc))
    elif args.action == "upgrade":
        print(f"{shown}: " + (f"already at revision {head}" if before == after else
                             f"upgraded from {before or 'an empty database'} to revision {after}"))
    else:
        print(f"{shown}: revision {after or 'none (empty database)'}; newest {head}"
              + ("" if after == head else " -- run `trunkplan db upgrade`"))
    return 0 if after == head else 1
