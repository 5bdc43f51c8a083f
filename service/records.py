"""The service's side of the store (``trunkplan.store``): error mapping, plan entries, the log recorder.

Routes get the store through :data:`~trunkplan.service.deps.StoreDep` and call its methods;
nothing here or in the routes talks SQL. A :class:`~trunkplan.store.StoreError` raised in a
route becomes a problem document from its type and field (:func:`store_problem`); any other
database error is a server error (logged, answered 500 without its message, which can name
the database file).
"""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from typing import Any

from trunkplan.store import Conflict, InvalidInput, LogRow, NotFound, PlanExpired, Store, StoreError
from trunkplan.store.base import iso

from .errors import Problem


def database_problem(exc: Exception) -> Problem:
    """The problem of a database the store could not use (a full disk, PostgreSQL away): 503 with
    Retry-After, nothing stored; the database's own words go to the log only (they may name hosts
    or files)."""
    text = str(getattr(exc, "orig", None) or exc)
    log.error("store: the database refused the request: %s", text.strip().splitlines()[0] if text.strip() else exc)
    full = any(k in text.lower() for k in ("disk is full", "no space left", "disk full", "could not extend file"))
    why = "its disk is full" if full else "the database cannot be reached or refused the operation"
    return Problem(503, "STORE_UNAVAILABLE", f"the store is unavailable ({why}); nothing was stored, retry later",
                   headers={"Retry-After": "5"})


def store_problem(exc: StoreError) -> Problem:
    """The problem document of a store error (messages name keys and fields, never paths)."""
    if isinstance(exc, PlanExpired):
        return Problem(410, "PLAN_EXPIRED", str(exc), field="plan_id",
                       extra={"plan_id": exc.plan_id, "expired_at": iso(exc.expired_at)})
    if isinstance(exc, NotFound):
        return Problem(404, "NOT_FOUND", str(exc), field=exc.field)
    if isinstance(exc, Conflict):
        return Problem(409, "CONFLICT", str(exc), field=getattr(exc, "field", None))
    if isinstance(exc, InvalidInput):
        return Problem(422, "INVALID_REQUEST", str(exc), field=exc.field)
    return Problem(500, "INTERNAL_ERROR", "the store refused the request; it has been logged")


log = logging.getLogger("trunkplan.service")


class PlanEntries:
    """Stored plans as the routes use them: the document and its decoded robot (recent ones cached)."""

    def __init__(self, store: Store, size: int = 64):
        self.store, self.size = store, size
        self._robots: OrderedDict[str, Any] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, plan_id: str) -> dict:
        """``{"plan": document, "robot": Robot, "record": PlanRecord}``; 404 / 410 problems."""
        from trunkplan.formats import robot_from_mapping

        try:
            rec = self.store.get_plan(plan_id)
        except StoreError as exc:
            raise store_problem(exc) from None
        with self._lock:
            robot = self._robots.get(rec.id)
        if robot is None:
            robot = robot_from_mapping(rec.result["robot"], f"plan {rec.id}")
            with self._lock:
                self._robots[rec.id] = robot
                while len(self._robots) > self.size:
                    self._robots.popitem(last=False)
        return {"plan": rec.result, "robot": robot, "record": rec}


def recorder_for(store: Store, execution_id: str):
    """The executor's ``recorder``: one :class:`~trunkplan.store.LogRow` a setpoint or feedback
    frame, queued (the store's writer thread converts arrays and commits in batches)."""
    log = store.log

    def record(kind, t, sections, lengths, pressures, tracking_error, seq) -> None:
        if lengths is not None and getattr(lengths, "ndim", 1) > 1:   # (sections, actuators) -> flat
            lengths = lengths.reshape(-1)
        if pressures is not None and getattr(pressures, "ndim", 1) > 1:
            pressures = pressures.reshape(-1)
        log(execution_id, LogRow(kind, t, sections, lengths, pressures, tracking_error, seq))

    return record
