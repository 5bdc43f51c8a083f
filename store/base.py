"""The store interface: what the service keeps, independent of the database behind it.

Records are frozen dataclasses; times are Unix seconds (UTC, floats). Every error a caller
should handle is a :class:`StoreError` subclass carrying a message that names the field
(and never a server path or a password).
"""

from __future__ import annotations

import abc
import base64
import hashlib
import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

# Execution states as the executor reports them, plus the one the store itself assigns.
RUNNING = "RUNNING"
TERMINAL = frozenset({"SUCCEEDED", "FAILED", "CANCELED"})
ACTIVE = frozenset({"PENDING", "RUNNING"})
INTERRUPTED = "INTERRUPTED"   # code of an execution found RUNNING after its process died


class StoreError(Exception):
    """Base of every error the store raises on purpose."""

    field: str | None = None


class NotFound(StoreError):
    """No such scene, revision, plan or execution (the service answers 404)."""

    def __init__(self, what: str, key: str, field: str | None = None, problem: str | None = None):
        self.what, self.key, self.field = what, key, field
        shown = repr(key if len(str(key)) <= 40 else str(key)[:39] + "…")  # a client's key, cut
        super().__init__(f"{field + ': ' if field else ''}{problem or f'no stored {what} {shown}'}")


class PlanExpired(StoreError):
    """The plan existed but retention removed it (the service answers 410 Gone)."""

    field = "plan_id"

    def __init__(self, plan_id: str, expired_at: float):
        self.plan_id, self.expired_at = plan_id, expired_at
        super().__init__(f"plan_id: plan {plan_id!r} expired at {iso(expired_at)} (retention)")


class Conflict(StoreError):
    """The change contradicts the stored state (e.g. finishing an execution that already ended)."""


class SchemaOutdated(StoreError):
    """The database schema is not the one this trunkplan needs; ``command`` fixes it."""

    def __init__(self, where: str, current: str | None, head: str, command: str):
        self.where, self.current, self.head, self.command = where, current, head, command
        have = "no trunkplan schema" if current is None else f"schema revision {current}"
        super().__init__(f"the database {where} has {have}; this trunkplan needs revision {head}: run `{command}`")


class SchemaTooNew(StoreError):
    """The database was migrated by a newer trunkplan (its revision is unknown here)."""


class InvalidInput(StoreError, ValueError):
    """A bad argument (a cursor that is not ours, a negative limit, a non-JSON scene)."""

    def __init__(self, field: str, problem: str):
        self.field = field
        super().__init__(f"{field}: {problem}")


def iso(t: float) -> str:
    """Unix seconds as an ISO 8601 UTC timestamp with milliseconds."""
    import datetime as dt

    return dt.datetime.fromtimestamp(t, dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def canonical_json(value: Any, field: str = "content") -> bytes:
    """Sorted keys, no whitespace, UTF-8, no NaN: the bytes a content hash is taken of."""
    try:
        return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                          allow_nan=False).encode()
    except (TypeError, ValueError) as exc:
        raise InvalidInput(field, f"not representable as JSON ({exc})") from None


def content_hash(value: Any) -> str:
    """``sha256:<hex>`` of :func:`canonical_json`."""
    return "sha256:" + hashlib.sha256(canonical_json(value)).hexdigest()


@dataclass(frozen=True)
class SceneRevision:
    name: str
    revision: int
    hash: str
    content: dict[str, Any]
    created_at: float
    source: str           # "shipped" (seeded from the scenes folder) or "api"
    new: bool = True      # put_scene: False when the content was the latest revision's (nothing stored)


@dataclass(frozen=True)
class SceneInfo:
    """One scene name: its latest revision."""

    name: str
    latest_revision: int
    hash: str
    updated_at: float


@dataclass(frozen=True)
class PlanRecord:
    id: str
    created_at: float
    status: str                    # the plan document's status (SUCCESS or a MoveIt-style code)
    request: dict[str, Any]
    result: dict[str, Any]         # the plan document
    robot_hash: str
    scene_name: str | None = None  # None for an inline scene
    scene_revision: int | None = None
    scene_hash: str | None = None
    client: str | None = None


@dataclass(frozen=True)
class ExecutionRecord:
    id: str
    plan_id: str
    controller: str
    robot_hash: str
    status: str
    started_at: float
    ended_at: float | None = None
    code: str | None = None
    detail: str = ""
    rate_hz: float | None = None
    owner: str | None = None       # address of the service process that ran it
    summary: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class LogRow:
    """One line of an execution log: a setpoint sent or a feedback frame received."""

    kind: str                                   # "setpoint" or "feedback"
    t: float                                    # seconds since the execution started
    sections: Sequence[Sequence[float]] | None = None   # [[s, kappa, phi], ...]
    lengths: Sequence[float] | None = None      # actuator lengths, m
    pressures: Sequence[float] | None = None    # kPa
    tracking_error: float | None = None         # m
    seq: int | None = None                      # the controller's sequence number, when it has one

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "t": self.t, "seq": self.seq,
                "sections": None if self.sections is None else [list(s) for s in self.sections],
                "lengths": None if self.lengths is None else list(self.lengths),
                "pressures": None if self.pressures is None else list(self.pressures),
                "tracking_error": self.tracking_error}


@dataclass(frozen=True)
class Lease:
    """Who owns a controller until when (database clock)."""

    controller: str
    owner: str          # an id unique to the owning process
    address: str        # where the owner answers (a non-owner's 409 names it)
    expires_at: float
    acquired_at: float


@dataclass(frozen=True)
class Page:
    items: list
    next_cursor: str | None     # None: this was the last page


@dataclass(frozen=True)
class Retention:
    """How long plans and executions are kept; None means no limit of that kind.

    A plan referenced by a kept execution is kept with it. An expired plan leaves a small
    tombstone (id, created and expired times) for ``tombstone_s`` so a lookup can say when
    it expired; after that a lookup is a plain not-found.
    """

    plan_max_age_s: float | None = None
    plan_max_count: int | None = None
    execution_max_age_s: float | None = None
    execution_max_count: int | None = None
    tombstone_s: float = 30 * 86400.0
    sweep_interval_s: float = 10.0


def encode_cursor(key: Sequence[Any], listing: str = "") -> str:
    """The cursor of the page after ``key`` in ``listing`` (its name travels with it)."""
    return base64.urlsafe_b64encode(json.dumps([listing, *key], separators=(",", ":")).encode()).decode().rstrip("=")


def decode_cursor(cursor: str, types: Sequence[type], listing: str = "") -> list[Any]:
    """The key of a cursor :func:`encode_cursor` made for ``listing``; InvalidInput for anything else
    (another listing's cursor, a value of another type, a float that is not finite, a long string)."""
    try:
        if len(cursor) > 1024:
            raise ValueError
        raw = json.loads(base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)))
        if not isinstance(raw, list) or len(raw) != len(types) + 1 or raw[0] != listing:
            raise ValueError
        out = []
        for t, v in zip(types, raw[1:], strict=True):
            if isinstance(v, bool) or not (isinstance(v, t) or (t is float and isinstance(v, int))):
                raise ValueError
            if t is float and not (math.isfinite(v) and abs(v) < 1e12):
                raise ValueError
            if t is str and (len(v) > 200 or "\x00" in v):  # PostgreSQL refuses a NUL in a string
                raise ValueError
            out.append(t(v))
        return out
    except (ValueError, TypeError, OverflowError):
        raise InvalidInput("cursor", "not a cursor from a previous page of this listing") from None


#: Rows of a log yielded at once by :meth:`Store.log_ndjson` and :meth:`Store.log_csv`
LOG_CHUNK_ROWS = 500


class Store(abc.ABC):
    """What the service keeps: scene revisions, plans, executions, execution logs, leases.

    Thread-safe; one instance per process. :meth:`close` flushes the execution log.
    """

    url: str    # where it is, password hidden

    # -- scenes
    @abc.abstractmethod
    def put_scene(self, name: str, content: Mapping[str, Any], *, source: str = "api") -> SceneRevision:
        """Store ``content`` as the next revision of ``name`` (revision 1 when new); content equal to
        the latest revision's (the same content hash) stores nothing and returns that revision with
        ``new`` False, so that uploading the same file again is a no-op (PUT is idempotent)."""

    @abc.abstractmethod
    def get_scene(self, name: str, revision: int | None = None) -> SceneRevision:
        """The given revision of ``name``, or its latest; :class:`NotFound` otherwise."""

    @abc.abstractmethod
    def list_scenes(self) -> list[SceneInfo]:
        """Every scene name with its latest revision, sorted by name."""

    @abc.abstractmethod
    def scene_revisions(self, name: str) -> list[SceneRevision]:
        """Every revision of ``name``, oldest first (empty when unknown)."""

    @abc.abstractmethod
    def seed_scenes(self, directory=None) -> list[str]:
        """Import each scene file of ``directory`` (default: the scenes folder in effect) as
        revision 1 of its name, unless that name already has revisions. Returns the names imported."""

    # -- plans
    @abc.abstractmethod
    def put_plan(self, *, request: Mapping[str, Any], result: Mapping[str, Any], robot_hash: str,
                 scene_name: str | None = None, scene_revision: int | None = None, scene_hash: str | None = None,
                 client: str | None = None, plan_id: str | None = None) -> PlanRecord:
        """Store a planning result; its id is ``plan_id``, else ``result["id"]``, else a new uuid4 hex."""

    @abc.abstractmethod
    def get_plan(self, plan_id: str) -> PlanRecord:
        """The plan; :class:`PlanExpired` when retention removed it, :class:`NotFound` when never stored."""

    @abc.abstractmethod
    def list_plans(self, *, scene: str | None = None, status: str | None = None, limit: int = 50,
                   cursor: str | None = None) -> Page:
        """Plans newest first (created_at, then id), filtered; ``Page.next_cursor`` continues."""

    # -- executions
    @abc.abstractmethod
    def create_execution(self, *, plan_id: str, controller: str, robot_hash: str, rate_hz: float | None = None,
                         owner: str | None = None, status: str = RUNNING,
                         execution_id: str | None = None) -> ExecutionRecord:
        """Record an execution of a stored plan that starts now."""

    @abc.abstractmethod
    def finish_execution(self, execution_id: str, *, status: str, code: str | None, detail: str = "",
                         summary: Mapping[str, Any] | None = None) -> ExecutionRecord:
        """Set the final status; :class:`Conflict` when it already ended (e.g. marked INTERRUPTED)."""

    @abc.abstractmethod
    def update_execution(self, execution_id: str, *, status: str | None = None, detail: str | None = None,
                         summary: Mapping[str, Any] | None = None) -> ExecutionRecord:
        """Change a running execution's status/detail/summary (not to a terminal status)."""

    @abc.abstractmethod
    def get_execution(self, execution_id: str) -> ExecutionRecord: ...

    @abc.abstractmethod
    def list_executions(self, *, status: str | None = None, plan_id: str | None = None,
                        controller: str | None = None, limit: int = 50, cursor: str | None = None) -> Page:
        """Executions newest first (started_at, then id), filtered."""

    @abc.abstractmethod
    def recover_interrupted(self) -> list[str]:
        """Mark every execution left RUNNING or PENDING whose controller no live process owns as
        FAILED with code INTERRUPTED (run at service start; also done when a lease is taken over).
        Returns their ids."""

    # -- the execution log
    @abc.abstractmethod
    def log(self, execution_id: str, row: LogRow) -> None:
        """Queue one log row; never blocks on the database (a writer thread commits in batches)."""

    @abc.abstractmethod
    def flush_log(self, timeout: float | None = 5.0) -> bool:
        """Wait until every row queued before this call is committed; False on timeout."""

    @abc.abstractmethod
    def read_log(self, execution_id: str, *, kind: str | None = None) -> Iterator[LogRow]:
        """The committed rows of an execution in the order they were logged."""

    def log_ndjson(self, execution_id: str) -> Iterator[str]:
        """The log as NDJSON: one JSON object a line (each line ends with a newline), yielded a
        chunk of :data:`LOG_CHUNK_ROWS` lines at a time."""
        self.get_execution(execution_id)
        lines = []
        for row in self.read_log(execution_id):
            lines.append(json.dumps(row.to_dict(), separators=(",", ":")) + "\n")
            if len(lines) == LOG_CHUNK_ROWS:  # a chunk, not a line, a yield: a line each was 5 000 rows/s over HTTP
                yield "".join(lines)
                lines = []
        if lines:
            yield "".join(lines)

    def log_csv(self, execution_id: str) -> Iterator[str]:
        """The log as CSV with a header; sections, lengths and pressures one column per value."""
        import csv
        import io

        ns, nl = self._plan_columns(self.get_execution(execution_id).plan_id)
        np_ = nl
        for row in self.read_log(execution_id):
            ns = max(ns, len(row.sections or ()))
            nl = max(nl, len(row.lengths or ()))
            np_ = max(np_, len(row.pressures or ()))
        header = ["kind", "t", "seq"]
        for i in range(1, ns + 1):
            header += [f"s{i}", f"kappa{i}", f"phi{i}"]
        header += [f"length{i}" for i in range(1, nl + 1)] + [f"pressure{i}" for i in range(1, np_ + 1)]
        header.append("tracking_error")
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")

        def take() -> str:
            out = buf.getvalue()
            buf.seek(0)
            buf.truncate()
            return out

        writer.writerow(header)
        yield take()

        def pad(values, n):
            values = list(values or ())
            # (a non-finite value is stored as null: an empty cell)
            return ["" if v is None else repr(float(v)) for v in values] + [""] * (n - len(values))

        for rows, row in enumerate(self.read_log(execution_id), 1):
            flat = [v for sec in (row.sections or ()) for v in sec]
            writer.writerow([row.kind, repr(row.t), "" if row.seq is None else row.seq, *pad(flat, 3 * ns),
                             *pad(row.lengths, nl), *pad(row.pressures, np_),
                             "" if row.tracking_error is None else repr(row.tracking_error)])
            if rows % LOG_CHUNK_ROWS == 0:
                yield take()
        if buf.tell():
            yield take()

    def _plan_columns(self, plan_id: str) -> tuple[int, int]:
        """Sections and actuators of the robot of the plan an execution ran (0, 0 when the plan is
        gone or says nothing): the CSV has their columns even when the log has no row with them."""
        try:
            robot = self.get_plan(plan_id).result.get("robot") or {}
            sections = len(robot.get("sections") or ())
            return sections, sections * len((robot.get("actuators") or {}).get("angles_deg") or ())
        except (NotFound, PlanExpired, AttributeError, TypeError):
            return 0, 0

    # -- controller leases
    @abc.abstractmethod
    def acquire_lease(self, controller: str, owner: str, address: str, ttl_s: float) -> Lease:
        """Take or renew the lease on ``controller``; returns the lease in force afterwards.

        The caller owns the controller when the returned ``Lease.owner == owner``. A lease is
        taken over when it expired, or when its owner ran on this host and its process is gone.
        Taking it over marks the controller's executions left RUNNING as FAILED/INTERRUPTED."""

    @abc.abstractmethod
    def release_lease(self, controller: str, owner: str) -> bool:
        """Give the lease up (only its owner can); True when it was held by ``owner``."""

    @abc.abstractmethod
    def get_lease(self, controller: str) -> Lease | None:
        """The lease in force, or None when nobody holds it (or it expired)."""

    # -- retention and lifetime
    @abc.abstractmethod
    def apply_retention(self, now: float | None = None) -> dict[str, int]:
        """Expire plans and delete executions (with their logs) beyond the retention limits."""

    @abc.abstractmethod
    def start_retention(self) -> None:
        """Apply the retention limits in the background from now on: at once, then every
        ``sweep_interval_s`` and after plans are stored (a long-running process calls this)."""

    @abc.abstractmethod
    def close(self) -> None: ...

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
