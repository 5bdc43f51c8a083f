"""The store on SQLAlchemy 2: SQLite (WAL, the embedded default) and PostgreSQL (psycopg 3).

Durability (README, "Stored state"): SQLite runs in WAL mode with ``synchronous=NORMAL``:
a commit is in the WAL before it returns, so it survives the process being killed; only
an OS crash or power loss can undo the last commits (never corrupting the file).
PostgreSQL keeps its default ``synchronous_commit=on``: a commit returns once the server
flushed its WAL.

SQLite write transactions start with ``BEGIN IMMEDIATE`` (the write lock up front, waited
for under ``busy_timeout``), so two processes writing one file queue behind each other
instead of failing with "database is locked" when a read transaction upgrades.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Iterator, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.exc import IntegrityError, StatementError

from . import migrate
from .base import (
    ACTIVE,
    INTERRUPTED,
    RUNNING,
    TERMINAL,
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
    decode_cursor,
    encode_cursor,
)
from .schema import controller_leases, execution_log, executions, plans, scene_revisions
from .writer import LogWriter

_log = logging.getLogger("trunkplan.store")
HOST = socket.gethostname()
MAX_LIMIT = 1000
LOG_CHUNK = 5000


# one encoder for every JSON column (json.dumps with options would build one per call)
_dumps = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode


def _pid_alive(pid: int) -> bool:
    if os.name != "posix":
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


#: lease owners this process has acquired leases as: a row of this host with this process's pid but
#: another owner is a process that had the same pid before (a container restarted: its init and
#: serve get the same pids again), which is gone
_OWNERS_HERE: set[str] = set()


def _local_owner_dead(row) -> bool:
    """The lease's owner ran on this host and its process is gone (e.g. killed)."""
    if row.host != HOST:
        return False
    if row.pid == os.getpid():
        return row.owner not in _OWNERS_HERE
    return not _pid_alive(row.pid)


def _name(field: str, value: Any) -> str:
    if not isinstance(value, str) or not value.strip() or len(value) > 200:
        raise InvalidInput(field, f"expected a non-empty name of at most 200 characters, got {value!r}")
    return value


def _limit(limit: int) -> int:
    if not isinstance(limit, int) or not 1 <= limit <= MAX_LIMIT:
        raise InvalidInput("limit", f"expected 1..{MAX_LIMIT}, got {limit!r}")
    return limit


class ReadOnlyUnreadable(StoreError):
    """A SQLite store on read-only media that cannot be read there without losing changes."""


def sqlite_writable(path: str | os.PathLike) -> bool:
    """Whether this process can write the SQLite file at ``path`` and its folder (the side files)."""
    file = Path(path).resolve()
    return os.access(file.parent, os.W_OK) and (not file.exists() or os.access(file, os.W_OK))


def _sqlite_read_only(path: str):
    """A connect function for a SQLite file read by a command that changes nothing.

    In a folder this process can write: a plain connection (``query_only``), which removes the WAL
    side files it made when it closes, as the service's own connections do. Elsewhere (a backup, a
    volume mounted read-only): ``mode=ro``, which reads through existing side files. Where that
    cannot open it (no ``-shm`` there, and none can be made) and no ``-wal`` holds changes, the
    file is opened ``immutable``: nothing can write it there. A ``-wal`` with changes and no way
    to read it is an error saying so (``immutable`` would ignore those changes: a finished
    execution read as RUNNING, say)."""
    import sqlite3
    from urllib.parse import quote

    file = Path(path).resolve()
    uri = "file:" + quote(str(file))

    def connect():
        if sqlite_writable(file):
            return sqlite3.connect(str(file), check_same_thread=False, timeout=30)
        try:
            conn = sqlite3.connect(f"{uri}?mode=ro", uri=True, check_same_thread=False, timeout=30)
            conn.execute("SELECT count(*) FROM sqlite_master").fetchone()  # the side files are opened here
            return conn
        except sqlite3.OperationalError:
            wal = file.with_name(file.name + "-wal")
            if wal.exists() and wal.stat().st_size > 0:
                raise ReadOnlyUnreadable(
                    f"the store in {file.parent.name}/ is read-only here and its {wal.name} holds changes not yet "
                    f"in {file.name} (the process that wrote it did not close it, and {file.name}-shm is "
                    f"missing): copy the folder somewhere writable and read the copy") from None
        return sqlite3.connect(f"{uri}?mode=ro&immutable=1", uri=True, check_same_thread=False, timeout=30)

    return connect


def make_engine(url: sa.URL, synchronous: str = "NORMAL", pool_size: int = 5, read_only: bool = False) -> sa.Engine:
    """The engine of ``url``; ``read_only`` (SQLite): a reader that never writes, not even WAL side
    files where it cannot (see :func:`_sqlite_read_only`)."""
    synchronous = str(synchronous).upper()
    if synchronous not in ("NORMAL", "FULL", "EXTRA"):
        raise InvalidInput("synchronous", f"expected NORMAL, FULL or EXTRA, got {synchronous!r}")
    if url.get_backend_name() == "sqlite":
        extra = {"creator": _sqlite_read_only(url.database)} if read_only and url.database else {}
        engine = sa.create_engine(url, json_serializer=_dumps, pool_size=pool_size,
                                  connect_args={"check_same_thread": False, "timeout": 30}, **extra)

        @event.listens_for(engine, "connect")
        def _connect(dbapi, record):
            dbapi.isolation_level = None    # trunkplan emits BEGIN itself (below)
            cur = dbapi.cursor()
            cur.execute("PRAGMA busy_timeout=30000")
            if read_only:
                cur.execute("PRAGMA query_only=ON")
                cur.close()
                return
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute(f"PRAGMA synchronous={synchronous}")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.close()

        @event.listens_for(engine, "begin")
        def _begin(conn):
            immediate = conn.get_execution_options().get("trunkplan_immediate")
            conn.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")

        return engine
    # a server that accepts the connection and never answers must not hang a command or a request:
    # connecting is bounded, and TCP keepalives notice a peer that went away mid-query
    wanted = {"connect_timeout": PG_CONNECT_TIMEOUT_S, "keepalives": 1, "keepalives_idle": 10,
              "keepalives_interval": 5, "keepalives_count": 3}
    given = {k: v for k, v in wanted.items() if k not in url.query}  # the URL's own settings win
    return sa.create_engine(url, json_serializer=_dumps, pool_size=pool_size, pool_pre_ping=True, pool_timeout=30,
                            connect_args=given)


#: Seconds a PostgreSQL connection may take to be made (libpq's connect_timeout)
PG_CONNECT_TIMEOUT_S = 10


class SqlStore(Store):
    """:class:`~trunkplan.store.base.Store` on a SQLAlchemy engine (SQLite or PostgreSQL)."""

    def __init__(self, url: sa.URL, *, migrate_schema: bool | None = None, retention: Retention | None = None,
                 clock=time.time, synchronous: str = "NORMAL", log_interval: float = 0.05,
                 upgrade_command: str = "trunkplan db upgrade", read_only: bool = False):
        self.sa_url = url
        self.read_only = bool(read_only)
        self.url = url.set(drivername=url.get_backend_name()).render_as_string(hide_password=True)
        self.backend = url.get_backend_name()
        self.retention = retention or Retention()
        self.clock = clock
        self.engine = make_engine(url, synchronous, read_only=self.read_only)
        self._write_engine = self.engine.execution_options(trunkplan_immediate=True)
        self._log_interval = log_interval
        self._writer: LogWriter | None = None
        self._writer_lock = threading.Lock()
        self._last_sweep = float("-inf")
        # retention runs on a thread of its own, never on the request that stores a plan: once
        # start_retention was called (the service does), woken by a plan stored at least
        # sweep_interval_s after the last sweep, and every sweep_interval_s anyway; without it, only
        # apply_retention applies the limits
        self._sweeper: threading.Thread | None = None
        self._sweep_wanted = threading.Event()
        self._sweep_stop = threading.Event()
        self._sweep_lock = threading.Lock()
        self._sweep_done = threading.Condition()
        self._sweeps_asked = self._sweeps_run = 0
        self.last_sweep_result: dict[str, int] | None = None
        self.last_sweep_error: str | None = None
        # plans are immutable once stored: the documents of recent ones are kept decoded here
        # (a lookup still asks the database whether the plan expired)
        self._recent: OrderedDict[str, PlanRecord] = OrderedDict()
        self._recent_lock = threading.Lock()
        self.recent_size = 256
        try:
            do_migrate = self.backend == "sqlite" if migrate_schema is None else migrate_schema
            self._check_schema(do_migrate and not self.read_only, upgrade_command)
        except BaseException:
            self.engine.dispose()
            raise

    # -- schema
    def _check_schema(self, do_migrate: bool, upgrade_command: str) -> None:
        with self.engine.connect() as conn:
            if migrate.at_head(conn):  # the usual case, without importing Alembic
                return
        head = migrate.head()
        with self.engine.connect() as conn:
            current = migrate.current(conn)
        if current == head:
            return
        if current is not None and current not in migrate.revisions():
            raise SchemaTooNew(f"the database {self.url} has schema revision {current}, which this trunkplan "
                               f"does not know (newest known: {head}): a newer trunkplan migrated it")
        if not do_migrate:
            raise SchemaOutdated(self.url, current, head, upgrade_command)
        if current is None:
            with self.engine.connect() as conn:
                others = migrate.foreign_tables(conn)
            if others:  # not an empty database: another application's
                raise StoreError(f"the database {self.url} holds tables of another application "
                                 f"({', '.join(others[:5])}{', …' if len(others) > 5 else ''}) and no trunkplan "
                                 "schema: give trunkplan a database of its own")
        migrate.upgrade(self.engine)

    def _write(self):
        return self._write_engine.begin()

    def _read(self):
        return self.engine.connect()

    def _db_now(self, conn) -> float:
        if self.backend == "postgresql":
            return float(conn.execute(sa.text("SELECT extract(epoch from clock_timestamp())")).scalar_one())
        return float(conn.execute(sa.text("SELECT (julianday('now') - 2440587.5) * 86400.0")).scalar_one())

    # -- scenes
    def put_scene(self, name: str, content: Mapping[str, Any], *, source: str = "api") -> SceneRevision:
        _name("name", name)
        if not isinstance(content, Mapping):
            raise InvalidInput("content", f"expected a mapping (a scene document), got {type(content).__name__}")
        body = json.loads(canonical_json(content))
        digest = content_hash(body)
        for _ in range(20):
            now = self.clock()
            try:
                with self._write() as conn:
                    if self.backend == "postgresql":
                        # writers of one scene queue here, in the transaction, instead of racing for the
                        # next revision number (two processes writing it in a loop could lose 20 times
                        # in a row on a loaded machine; SQLite's BEGIN IMMEDIATE already serializes)
                        conn.execute(sa.text("SELECT pg_advisory_xact_lock(hashtextextended(:key, 0))"),
                                     {"key": f"trunkplan.scene_revisions:{name}"})
                    last = conn.execute(sa.select(scene_revisions).where(scene_revisions.c.name == name)
                                        .order_by(scene_revisions.c.revision.desc()).limit(1)).first()
                    if last is not None and last.hash == digest:  # the same content again: nothing to store
                        return replace(self._scene(last), new=False)
                    rev = (last.revision if last is not None else 0) + 1
                    conn.execute(scene_revisions.insert().values(name=name, revision=rev, hash=digest,
                                                                 content=body, created_at=now, source=source))
                return SceneRevision(name, rev, digest, body, now, source)
            except IntegrityError:   # another process took this revision number: take the next
                continue
        raise Conflict(f"name: scene {name!r} is being written by too many processes at once; retry")

    @staticmethod
    def _scene(row) -> SceneRevision:
        return SceneRevision(row.name, row.revision, row.hash, row.content, row.created_at, row.source)

    def get_scene(self, name: str, revision: int | None = None) -> SceneRevision:
        q = sa.select(scene_revisions).where(scene_revisions.c.name == name)
        if revision is None:
            q = q.order_by(scene_revisions.c.revision.desc()).limit(1)
        else:
            if not isinstance(revision, int) or isinstance(revision, bool) or revision < 1:
                raise InvalidInput("revision", f"expected a revision number >= 1, got {revision!r}")
            q = q.where(scene_revisions.c.revision == revision)
        with self._read() as conn:
            row = conn.execute(q).first()
            if row is None and revision is not None:
                exists = conn.execute(sa.select(sa.func.max(scene_revisions.c.revision))
                                      .where(scene_revisions.c.name == name)).scalar()
                if exists is not None:
                    raise NotFound("revision", str(revision), field="revision",
                                   problem=f"scene {name!r} has no revision {revision} (the latest is {exists})")
        if row is None:
            raise NotFound("scene", name, field="name")
        return self._scene(row)

    def list_scenes(self) -> list[SceneInfo]:
        latest = (sa.select(scene_revisions.c.name, sa.func.max(scene_revisions.c.revision).label("rev"))
                  .group_by(scene_revisions.c.name).subquery())
        q = (sa.select(scene_revisions.c.name, scene_revisions.c.revision, scene_revisions.c.hash,
                       scene_revisions.c.created_at)
             .join(latest, sa.and_(latest.c.name == scene_revisions.c.name, latest.c.rev == scene_revisions.c.revision))
             .order_by(scene_revisions.c.name))
        with self._read() as conn:
            return [SceneInfo(r.name, r.revision, r.hash, r.created_at) for r in conn.execute(q)]

    def scene_revisions(self, name: str) -> list[SceneRevision]:
        q = sa.select(scene_revisions).where(scene_revisions.c.name == name).order_by(scene_revisions.c.revision)
        with self._read() as conn:
            return [self._scene(r) for r in conn.execute(q)]

    def seed_scenes(self, directory=None) -> list[str]:
        import yaml
        from trunkplan import locations

        folder = Path(directory) if directory is not None else locations.scenes_dir()
        docs = {}
        for path in sorted(folder.glob("*.yaml")):
            try:
                doc = yaml.safe_load(path.read_text())
            except (OSError, yaml.YAMLError):
                continue   # not a readable scene file: `trunkplan scenes check` reports it
            if isinstance(doc, dict):
                docs[path.stem] = json.loads(canonical_json(doc, field=f"scene {path.stem}"))
        for _ in range(5):
            now = self.clock()
            try:
                with self._write() as conn:
                    have = set(conn.execute(sa.select(scene_revisions.c.name).distinct()).scalars())
                    new = [n for n in docs if n not in have]
                    if new:
                        conn.execute(scene_revisions.insert(), [
                            {"name": n, "revision": 1, "hash": content_hash(docs[n]), "content": docs[n],
                             "created_at": now, "source": "shipped"} for n in new])
                return new
            except IntegrityError:   # another process seeded at the same moment
                continue
        return []

    # -- plans
    @staticmethod
    def _plan(row) -> PlanRecord:
        return PlanRecord(row.id, row.created_at, row.status, row.request, row.result, row.robot_hash,
                          row.scene_name, row.scene_revision, row.scene_hash, row.client)

    def put_plan(self, *, request, result, robot_hash, scene_name=None, scene_revision=None, scene_hash=None,
                 client=None, plan_id=None) -> PlanRecord:
        if not isinstance(result, Mapping):
            raise InvalidInput("result", "expected the plan document (a mapping)")
        if not isinstance(request, Mapping):
            raise InvalidInput("request", "expected the plan request (a mapping)")
        plan_id = plan_id or result.get("id") or uuid.uuid4().hex
        _name("plan_id", plan_id)
        rec = PlanRecord(str(plan_id), self.clock(), str(result.get("status", "UNKNOWN")), dict(request),
                         dict(result), robot_hash, scene_name, scene_revision, scene_hash, client)
        values = dict(created_at=rec.created_at, status=rec.status, request=rec.request, result=rec.result,
                      robot_hash=rec.robot_hash, scene_name=scene_name, scene_revision=scene_revision,
                      scene_hash=scene_hash, client=client)
        try:
            with self._write() as conn:
                conn.execute(plans.insert().values(id=rec.id, **values))
        except IntegrityError:
            # an id whose plan expired (its tombstone) is stored again: a saved plan document posted
            # after retention removed its copy is a plan like any other, not a 410
            with self._write() as conn:
                revived = conn.execute(plans.update().where(plans.c.id == rec.id, plans.c.expired_at.is_not(None))
                                       .values(expired_at=None, **values)).rowcount
            if revived != 1:
                raise Conflict(f"plan_id: a plan {rec.id!r} is already stored") from None
        except StatementError as exc:
            if isinstance(exc.orig, ValueError | TypeError):
                raise InvalidInput("result", f"not representable as JSON ({exc.orig})") from None
            raise
        self._remember(rec)
        self._maybe_sweep()
        return rec

    def _remember(self, rec: PlanRecord) -> None:
        with self._recent_lock:
            self._recent[rec.id] = rec
            self._recent.move_to_end(rec.id)
            while len(self._recent) > self.recent_size:
                self._recent.popitem(last=False)

    def get_plan(self, plan_id: str) -> PlanRecord:
        """The plan (treat its request/result as read-only: recent ones are shared)."""
        with self._recent_lock:
            known = self._recent.get(plan_id)
        cols = [plans.c.created_at, plans.c.expired_at] if known is not None else [plans]
        with self._read() as conn:
            row = conn.execute(sa.select(*cols).where(plans.c.id == plan_id)).first()
            if row is None:
                raise NotFound("plan", plan_id, field="plan_id")
            if row.expired_at is not None:
                raise PlanExpired(plan_id, row.expired_at)
            age = self.retention.plan_max_age_s
            if age is not None and row.created_at + age < self.clock():
                used = conn.execute(sa.select(executions.c.id).where(executions.c.plan_id == plan_id).limit(1)).first()
                if used is None:
                    raise PlanExpired(plan_id, row.created_at + age)
        if known is not None:
            return known
        rec = self._plan(row)
        self._remember(rec)
        return rec

    def _page(self, conn, q, table, time_col: str, limit: int, cursor: str | None, make) -> Page:
        tc, ic = table.c[time_col], table.c.id
        if cursor is not None:
            t, i = decode_cursor(cursor, (float, str), table.name)
            q = q.where(sa.or_(tc < t, sa.and_(tc == t, ic < i)))
        rows = conn.execute(q.order_by(tc.desc(), ic.desc()).limit(limit + 1)).all()
        more = len(rows) > limit
        rows = rows[:limit]
        nxt = encode_cursor([getattr(rows[-1], time_col), rows[-1].id], table.name) if more else None
        return Page([make(r) for r in rows], nxt)

    def list_plans(self, *, scene=None, status=None, limit=50, cursor=None) -> Page:
        _limit(limit)
        q = sa.select(plans).where(plans.c.expired_at.is_(None))
        if scene is not None:
            q = q.where(plans.c.scene_name == scene)
        if status is not None:
            q = q.where(plans.c.status == status)
        age = self.retention.plan_max_age_s
        if age is not None:
            used = sa.select(executions.c.id).where(executions.c.plan_id == plans.c.id).exists()
            q = q.where(sa.or_(plans.c.created_at >= self.clock() - age, used))
        with self._read() as conn:
            return self._page(conn, q, plans, "created_at", limit, cursor, self._plan)

    # -- executions
    @staticmethod
    def _execution(row) -> ExecutionRecord:
        return ExecutionRecord(row.id, row.plan_id, row.controller, row.robot_hash, row.status, row.started_at,
                               row.ended_at, row.code, row.detail or "", row.rate_hz, row.owner, row.summary or {})

    def create_execution(self, *, plan_id, controller, robot_hash, rate_hz=None, owner=None, status=RUNNING,
                         execution_id=None) -> ExecutionRecord:
        if status not in ACTIVE:
            raise InvalidInput("status", f"a new execution is PENDING or RUNNING, got {status!r}")
        _name("controller", controller)
        self.get_plan(plan_id)
        rec = ExecutionRecord(execution_id or uuid.uuid4().hex, plan_id, controller, robot_hash, status,
                              self.clock(), rate_hz=rate_hz, owner=owner)
        try:
            with self._write() as conn:
                conn.execute(executions.insert().values(
                    id=rec.id, plan_id=plan_id, controller=controller, robot_hash=robot_hash, status=status,
                    started_at=rec.started_at, rate_hz=rate_hz, owner=owner, detail="", summary={}))
        except IntegrityError:
            raise Conflict(f"execution_id: an execution {rec.id!r} is already stored") from None
        return rec

    def _change(self, execution_id: str, values: dict) -> ExecutionRecord:
        with self._write() as conn:
            n = conn.execute(executions.update().where(executions.c.id == execution_id,
                                                       executions.c.status.in_(ACTIVE)).values(**values)).rowcount
            row = conn.execute(sa.select(executions).where(executions.c.id == execution_id)).first()
        if row is None:
            raise NotFound("execution", execution_id, field="execution_id")
        if n == 0:
            raise Conflict(f"execution_id: execution {execution_id} already ended ({row.status}"
                           f"{', ' + row.code if row.code else ''}); it cannot change")
        return self._execution(row)

    def finish_execution(self, execution_id, *, status, code, detail="", summary=None) -> ExecutionRecord:
        if status not in TERMINAL:
            raise InvalidInput("status", f"expected one of {sorted(TERMINAL)}, got {status!r}")
        values = {"status": status, "code": code, "detail": detail, "ended_at": self.clock()}
        if summary is not None:
            values["summary"] = dict(summary)
        return self._change(execution_id, values)

    def update_execution(self, execution_id, *, status=None, detail=None, summary=None) -> ExecutionRecord:
        values: dict[str, Any] = {}
        if status is not None:
            if status not in ACTIVE:
                raise InvalidInput("status", f"use finish_execution for {status!r}; expected PENDING or RUNNING")
            values["status"] = status
        if detail is not None:
            values["detail"] = detail
        if summary is not None:
            values["summary"] = dict(summary)
        if not values:
            return self.get_execution(execution_id)
        return self._change(execution_id, values)

    def get_execution(self, execution_id: str) -> ExecutionRecord:
        with self._read() as conn:
            row = conn.execute(sa.select(executions).where(executions.c.id == execution_id)).first()
        if row is None:
            raise NotFound("execution", execution_id, field="execution_id")
        return self._execution(row)

    def list_executions(self, *, status=None, plan_id=None, controller=None, limit=50, cursor=None) -> Page:
        _limit(limit)
        q = sa.select(executions)
        if status is not None:
            q = q.where(executions.c.status == status)
        if plan_id is not None:
            q = q.where(executions.c.plan_id == plan_id)
        if controller is not None:
            q = q.where(executions.c.controller == controller)
        with self._read() as conn:
            return self._page(conn, q, executions, "started_at", limit, cursor, self._execution)

    def _interrupt(self, conn, where) -> list[str]:
        rows = conn.execute(sa.select(executions.c.id, executions.c.summary)
                            .where(executions.c.status.in_(ACTIVE), where)).all()
        now = self.clock()
        for eid, summary in rows:
            # what the log shows was sent, and when the last of it was: not zeros and the time of recovery
            sent, last = conn.execute(sa.select(sa.func.count(), sa.func.max(execution_log.c.t)).where(
                execution_log.c.execution_id == eid, execution_log.c.kind == "setpoint")).one()
            worst = conn.execute(sa.select(sa.func.max(execution_log.c.tracking_error)).where(
                execution_log.c.execution_id == eid)).scalar()
            summary = dict(summary or {})
            summary["setpoints_sent"] = int(sent or 0)
            summary["max_tracking_error"] = float(worst or 0.0)  # as the log shows it, not the 0 of no summary
            started = summary.get("streaming_started_at")
            if last is not None:
                summary["duration"] = float(last)
            ended = float(started) + float(last) if started is not None and last is not None else now
            conn.execute(executions.update().where(executions.c.id == eid, executions.c.status.in_(ACTIVE))
                         .values(status="FAILED", code=INTERRUPTED, ended_at=min(ended, now), summary=summary,
                                 detail="the service process running it stopped (killed or crashed) before it "
                                        "ended; the log holds what was recorded up to then"))
        return [eid for eid, _ in rows]

    def recover_interrupted(self) -> list[str]:
        with self._write() as conn:
            now = self._db_now(conn)
            live = [r.controller for r in conn.execute(sa.select(controller_leases).where(
                controller_leases.c.expires_at > now)) if not _local_owner_dead(r)]
            cond = executions.c.controller.not_in(live) if live else sa.true()
            return self._interrupt(conn, cond)

    # -- the execution log
    def _log_writer(self) -> LogWriter:
        w = self._writer
        if w is None:
            with self._writer_lock:
                if self._writer is None:
                    self._writer = LogWriter(self._write_engine, interval=self._log_interval)
                w = self._writer
        return w

    @property
    def log_writer(self) -> LogWriter:
        return self._log_writer()

    def log(self, execution_id: str, row: LogRow) -> None:
        self._log_writer().put(execution_id, row)

    def flush_log(self, timeout: float | None = 5.0) -> bool:
        return True if self._writer is None else self._writer.flush(timeout)

    def read_log(self, execution_id: str, *, kind: str | None = None) -> Iterator[LogRow]:
        last = 0
        t = execution_log.c
        while True:
            q = sa.select(t.id, t.kind, t.t, t.seq, t.sections, t.lengths, t.pressures, t.tracking_error).where(
                t.execution_id == execution_id, t.id > last)
            if kind is not None:
                q = q.where(t.kind == kind)
            with self._read() as conn:
                rows = conn.execute(q.order_by(t.id).limit(LOG_CHUNK)).all()
            for _id, kind_, t_, seq, sections, lengths, pressures, err in rows:
                yield LogRow(kind_, t_, sections, lengths, pressures, err, seq)
            if len(rows) < LOG_CHUNK:
                return
            last = rows[-1][0]

    # -- controller leases
    @staticmethod
    def _lease(row) -> Lease:
        return Lease(row.controller, row.owner, row.address, row.expires_at, row.acquired_at)

    def acquire_lease(self, controller: str, owner: str, address: str, ttl_s: float) -> Lease:
        _name("controller", controller)
        if not ttl_s > 0:
            raise InvalidInput("ttl_s", f"expected a positive lease duration, got {ttl_s!r}")
        L = controller_leases
        _OWNERS_HERE.add(owner)
        for _ in range(5):
            with self._write() as conn:
                now = self._db_now(conn)
                row = conn.execute(sa.select(L).where(L.c.controller == controller)).first()
                mine = {"owner": owner, "address": address, "host": HOST, "pid": os.getpid(),
                        "expires_at": now + ttl_s}
                if row is None:
                    ins = postgresql.insert(L) if self.backend == "postgresql" else sqlite.insert(L)
                    n = conn.execute(ins.values(controller=controller, acquired_at=now, **mine)
                                     .on_conflict_do_nothing()).rowcount
                    if n != 1:
                        continue   # someone else inserted it first: look again
                    self._interrupt(conn, executions.c.controller == controller)
                elif row.owner == owner:
                    conn.execute(L.update().where(L.c.controller == controller, L.c.owner == owner).values(**mine))
                elif row.expires_at <= now or _local_owner_dead(row):
                    n = conn.execute(L.update().where(L.c.controller == controller, L.c.owner == row.owner,
                                                      L.c.expires_at == row.expires_at)
                                     .values(acquired_at=now, **mine)).rowcount
                    if n != 1:
                        continue
                    self._interrupt(conn, executions.c.controller == controller)
                else:
                    return self._lease(row)
                return self._lease(conn.execute(sa.select(L).where(L.c.controller == controller)).one())
        with self._read() as conn:
            return self._lease(conn.execute(sa.select(L).where(L.c.controller == controller)).one())

    def release_lease(self, controller: str, owner: str) -> bool:
        L = controller_leases
        with self._write() as conn:
            return conn.execute(L.delete().where(L.c.controller == controller, L.c.owner == owner)).rowcount == 1

    def get_lease(self, controller: str) -> Lease | None:
        L = controller_leases
        with self._read() as conn:
            now = self._db_now(conn)
            row = conn.execute(sa.select(L).where(L.c.controller == controller)).first()
        if row is None or row.expires_at <= now or _local_owner_dead(row):
            return None
        return self._lease(row)

    # -- retention
    def start_retention(self) -> None:
        self._maybe_sweep(force=True)

    def _maybe_sweep(self, force: bool = False) -> None:
        if not force and self._sweeper is None:
            return  # retention in the background was not started
        r = self.retention
        if r.plan_max_age_s is None and r.plan_max_count is None and r.execution_max_age_s is None \
                and r.execution_max_count is None:
            return
        now = self.clock()
        if force or now - self._last_sweep >= r.sweep_interval_s:
            self._last_sweep = now
            with self._sweep_lock:
                if self._sweep_stop.is_set():
                    return
                if self._sweeper is None:
                    self._sweeper = threading.Thread(target=self._sweep_loop, name="trunkplan-retention", daemon=True)
                    self._sweeper.start()
            with self._sweep_done:
                self._sweeps_asked += 1
            self._sweep_wanted.set()

    def _sweep_loop(self) -> None:
        """Apply retention when woken, and every ``sweep_interval_s`` (at least 1 s) while the store is open."""
        every = min(max(1.0, float(self.retention.sweep_interval_s)), threading.TIMEOUT_MAX / 2)
        try:
            while not self._sweep_stop.is_set():
                self._sweep_wanted.wait(every)
                self._sweep_wanted.clear()
                with self._sweep_done:
                    asked = self._sweeps_asked
                if self._sweep_stop.is_set():
                    return
                try:
                    self.last_sweep_result = self.apply_retention()
                    self.last_sweep_error = None
                except Exception as exc:  # a database outage: the next sweep tries again
                    self.last_sweep_error = f"{type(exc).__name__}: {exc}"[:500]
                    _log.warning("retention sweep failed (tried again in %.0f s): %s", every, self.last_sweep_error)
                with self._sweep_done:
                    self._sweeps_run = asked
                    self._sweep_done.notify_all()
        finally:  # closed (or, should it ever happen, a failure outside a sweep): nobody waits in vain
            with self._sweep_done:
                self._sweeps_run = self._sweeps_asked
                self._sweep_done.notify_all()

    def wait_for_sweep(self, timeout: float = 10.0) -> bool:
        """Until every sweep asked for so far has run (or the store closed); True when they ran and
        the last one succeeded, False on timeout or when it failed (``last_sweep_error`` says why)."""
        with self._sweep_done:
            ran = self._sweep_done.wait_for(lambda: self._sweeps_run >= self._sweeps_asked, timeout)
        return ran and self.last_sweep_error is None and not self._sweep_stop.is_set()

    def apply_retention(self, now: float | None = None) -> dict[str, int]:
        r = self.retention
        now = self.clock() if now is None else now
        out = {"executions_deleted": 0, "plans_expired": 0, "tombstones_deleted": 0}
        E = executions
        with self._write() as conn:
            doomed: set[str] = set()
            ended = E.c.status.in_(TERMINAL)
            if r.execution_max_age_s is not None:
                doomed |= set(conn.execute(sa.select(E.c.id).where(
                    ended, E.c.started_at < now - r.execution_max_age_s)).scalars())
            if r.execution_max_count is not None:
                over = (sa.select(E.c.id, E.c.status).order_by(E.c.started_at.desc(), E.c.id.desc())
                        .offset(r.execution_max_count))
                doomed |= {i for i, s in conn.execute(over) if s in TERMINAL}
        # a doomed execution's log goes in transactions of LOG_CHUNK rows: one transaction for a log
        # of a million rows held SQLite's write lock for 2 s, and the log of a running execution
        # waited behind it (1.2 s of it lost to a kill -9 then)
        ids = sorted(doomed)
        L = execution_log
        for k in range(0, len(ids), 500):
            part = ids[k:k + 500]
            while True:
                if self._sweep_stop.is_set():  # closing: stop between two short transactions
                    return out
                with self._write() as conn:
                    chunk = sa.select(L.c.id).where(L.c.execution_id.in_(part)).limit(LOG_CHUNK)
                    if conn.execute(L.delete().where(L.c.id.in_(chunk))).rowcount < LOG_CHUNK:
                        break
            with self._write() as conn:
                conn.execute(L.delete().where(L.c.execution_id.in_(part)))  # (none left, unless added since)
                kept = set(conn.execute(sa.select(E.c.plan_id).where(E.c.id.in_(part), ended)).scalars())
                out["executions_deleted"] += conn.execute(E.delete().where(E.c.id.in_(part), ended)).rowcount
                if r.plan_max_age_s is not None and kept:
                    # a plan its executions kept past its age expires now that they are gone, and says
                    # so: not at the age it passed long ago (its tombstone would have gone at once too)
                    P = plans
                    out["plans_expired"] += conn.execute(P.update().where(
                        P.c.id.in_(sorted(kept)), P.c.expired_at.is_(None), P.c.created_at < now - r.plan_max_age_s,
                        ~sa.select(E.c.id).where(E.c.plan_id == P.c.id).exists())
                        .values(expired_at=now, request=None, result=None)).rowcount
        P = plans
        with self._write() as conn:
            used = sa.select(E.c.id).where(E.c.plan_id == P.c.id).exists()
            live = P.c.expired_at.is_(None)
            tomb = {"request": None, "result": None}
            if r.plan_max_age_s is not None:
                out["plans_expired"] += conn.execute(P.update().where(
                    live, P.c.created_at < now - r.plan_max_age_s, ~used)
                    .values(expired_at=P.c.created_at + r.plan_max_age_s, **tomb)).rowcount
            if r.plan_max_count is not None:
                over = list(conn.execute(sa.select(P.c.id).where(live).order_by(P.c.created_at.desc(), P.c.id.desc())
                                         .offset(r.plan_max_count)).scalars())
                for k in range(0, len(over), 500):
                    out["plans_expired"] += conn.execute(P.update().where(P.c.id.in_(over[k:k + 500]), live, ~used)
                                                         .values(expired_at=now, **tomb)).rowcount
            out["tombstones_deleted"] = conn.execute(P.delete().where(
                P.c.expired_at.is_not(None), P.c.expired_at < now - r.tombstone_s, ~used)).rowcount
        return out

    def close(self) -> None:
        with self._sweep_lock:
            self._sweep_stop.set()
            sweeper, self._sweeper = self._sweeper, None
        if sweeper is not None:
            self._sweep_wanted.set()
            sweeper.join()  # a sweep under way stops after its current short transaction
        if self._writer is not None:
            self._writer.flush(2.0 if self._writer.error else 10.0)  # a failing database: no long wait
            self._writer.close()
            self._writer = None
        self.engine.dispose()
