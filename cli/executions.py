"""``trunkplan executions log ID [--format ndjson|csv]`` and ``trunkplan executions list``: the stored
executions and their logs, read straight from the store (no service needed).

The database is the one the service uses: ``--database-url``, else ``TRUNKPLAN_DATABASE_URL``,
else the SQLite file in ``--data-dir`` / ``TRUNKPLAN_DATA_DIR`` / the per-user data folder.
The store is opened without migrating it. Exit codes: 0 done, 1 the database failed, 2 bad
input (an unknown execution id included).
"""

from __future__ import annotations

import argparse
import json
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    log = sub.add_parser("log", help="print an execution's log (every setpoint sent and feedback frame received)",
                         description="print an execution's log: every setpoint sent and feedback frame received")
    log.add_argument("id", help="the execution id")
    log.add_argument("--format", choices=("ndjson", "csv"), default="ndjson")
    ls = sub.add_parser("list", help="list stored executions, newest first",
                        description="list stored executions, newest first (one JSON object a line)")
    ls.add_argument("--status", type=str.upper, choices=STATUSES, default=None,
                    help="only executions with this status")
    ls.add_argument("--plan-id", default=None, help="only executions of this plan")
    ls.add_argument("--limit", type=_limit, default=50, help="at most this many, 1..1000 (default 50)")
    for p in (log, ls):
        where = p.add_mutually_exclusive_group()
        where.add_argument("--database-url", metavar="URL", help="postgresql://… or sqlite:///FILE (default: "
                           "$TRUNKPLAN_DATABASE_URL, else the SQLite file in the data folder)")
        where.add_argument("--data-dir", metavar="DIR", help="the data folder whose SQLite file to read (default: "
                           "$TRUNKPLAN_DATA_DIR or the per-user data folder)")


#: An execution's statuses (``hardware.executor.Status``, not imported here: parsing stays light).
STATUSES = ("PENDING", "RUNNING", "SUCCEEDED", "FAILED", "CANCELED")


def _limit(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number 1..1000, got {text!r}") from None
    if not 1 <= v <= 1000:
        raise argparse.ArgumentTypeError(f"expected a whole number 1..1000, got {v}")
    return v


def _fail(message: str, code: int) -> int:
    print(f"trunkplan executions: {message}", file=sys.stderr)
    return code


def run(args: argparse.Namespace) -> int:
    import sqlalchemy as sa
    from trunkplan.formats.common import PLAN_ID_MAX
    from trunkplan.store import InvalidInput, NotFound, StoreError, existing_data_dir, open_store
    from trunkplan.store.base import iso

    if getattr(args, "plan_id", None) is not None and not 1 <= len(args.plan_id) <= PLAN_ID_MAX:
        return _fail(f"--plan-id: a plan id is 1..{PLAN_ID_MAX} characters, got {len(args.plan_id)}", 2)
    try:
        store = open_store(args.database_url, existing_data_dir(args.data_dir, args.database_url),
                           migrate=False, read_only=True)  # a read: nothing is created or written
    except InvalidInput as exc:
        return _fail(str(exc), 2)
    except StoreError as exc:
        return _fail(str(exc), 1)
    except sa.exc.SQLAlchemyError as exc:
        return _fail(f"the database is not usable: {str(getattr(exc, 'orig', None) or exc).splitlines()[0]}", 1)
    out = sys.stdout
    try:
        if args.action == "log":
            lines = store.log_csv(args.id) if args.format == "csv" else store.log_ndjson(args.id)
            for line in lines:
                out.write(line)
        else:
            page = store.list_executions(status=args.status, plan_id=args.plan_id, limit=args.limit)
            for r in page.items:
                out.write(json.dumps({"id": r.id, "plan_id": r.plan_id, "status": r.status, "code": r.code,
                                      "controller": r.controller, "owner": r.owner, "started_at": iso(r.started_at),
                                      "ended_at": None if r.ended_at is None else iso(r.ended_at),
                                      "detail": r.detail}) + "\n")
        out.flush()
    except NotFound as exc:
        return _fail(str(exc).replace("execution_id: ", "ID: "), 2)
    except InvalidInput as exc:
        return _fail(str(exc), 2)
    except BrokenPipeError:
        raise  # trunkplan's own answer to a reader that left (exit 141, quietly)
    except OSError as exc:  # stdout that cannot be written (a full disk: `> /dev/full`)
        return _fail(f"cannot write the output: {exc.strerror or exc}", 1)
    finally:
        store.close()
    return 0
