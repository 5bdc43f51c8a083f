"""The execution-log writer: a queue in front, one thread committing batches behind.

:meth:`LogWriter.put` is what the executor's thread calls at 100-500 Hz: a queue append,
no I/O, no lock held across anything slow. The writer thread commits whatever arrived in
one transaction at least every ``interval`` seconds (default 50 ms, so a row is durable
within ~50 ms plus one commit of being queued). A database error does not lose rows: the
batch is retried with back-off while new rows keep queueing (up to ``max_queue``; beyond
that rows are counted in ``dropped`` rather than blocking the sender).
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from typing import Any

import sqlalchemy as sa

from .base import LogRow
from .schema import execution_log

log = logging.getLogger("trunkplan.store")

_STOP = object()


def _floats(values) -> list[float | None] | None:
    if values is None:
        return None
    if hasattr(values, "tolist"):
        values = values.tolist()
    out = [float(v) for v in values]
    if not all(map(math.isfinite, out)):
        out = [v if math.isfinite(v) else None for v in out]
    return out


def _sections(values) -> list[list[float | None]] | None:
    if values is None:
        return None
    if hasattr(values, "tolist"):
        values = values.tolist()
    return [_floats(s) for s in values]


def row_values(execution_id: str, row: LogRow) -> dict[str, Any]:
    err = row.tracking_error
    return {"execution_id": execution_id, "kind": row.kind, "t": float(row.t),
            "seq": None if row.seq is None else int(row.seq), "sections": _sections(row.sections),
            "lengths": _floats(row.lengths), "pressures": _floats(row.pressures),
            "tracking_error": None if err is None or not math.isfinite(float(err)) else float(err)}


class LogWriter:
    def __init__(self, engine: sa.Engine, interval: float = 0.05, max_batch: int = 5000,
                 max_queue: int = 2_000_000):
        self.engine = engine
        self.interval = interval
        self.max_batch = max_batch
        self.max_queue = max_queue
        self.committed = 0          # rows committed so far
        self.batches = 0
        self.dropped = 0            # rows refused because the queue was full
        self.lost = 0               # rows the database still refused when the writer was closed
        self.error: str | None = None   # the last database error (None once a retry succeeded)
        self._closing = threading.Event()
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._queued = 0
        self._thread = threading.Thread(target=self._run, name="trunkplan-log-writer", daemon=True)
        self._thread.start()

    # -- the sender's side
    def put(self, execution_id: str, row: LogRow) -> None:
        if self._queued - self.committed >= self.max_queue:
            self.dropped += 1
            return
        self._queued += 1
        self._q.put((execution_id, row))

    def flush(self, timeout: float | None = 5.0) -> bool:
        done = threading.Event()
        self._q.put(done)
        return done.wait(timeout)

    def close(self, timeout: float = 10.0) -> None:
        """Write what is queued and stop. A database that still refuses rows is not retried past
        this: those rows are counted in ``lost`` and said in the log (they were kept and retried
        while the writer ran)."""
        if self._thread.is_alive():
            self._q.put(_STOP)
            self._thread.join(min(timeout, 2.0) if self.error else timeout)
            self._closing.set()  # a commit still retrying gives up now
            self._thread.join(timeout)
        unwritten = self._queued - self.committed - self.lost
        if self.lost or unwritten > 0 or self.dropped:
            log.error("execution log: %d rows were not stored (the database: %s)%s", self.lost + max(0, unwritten),
                      self.error or "closed", f"; {self.dropped} more dropped with the queue full"
                      if self.dropped else "")

    # -- the writer thread
    def _run(self) -> None:
        stop = False
        while not stop:
            batch: list[dict] = []
            markers: list[threading.Event] = []
            item = self._q.get()
            deadline = time.monotonic() + self.interval
            while True:
                if item is _STOP:
                    stop = True
                    break
                if isinstance(item, threading.Event):
                    markers.append(item)
                    break
                try:
                    batch.append(row_values(*item))
                except (TypeError, ValueError) as exc:   # a malformed row must not stop the writer
                    self.dropped += 1
                    log.error("execution log: row dropped (%s)", exc)
                if len(batch) >= self.max_batch:
                    break
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                try:
                    item = self._q.get(timeout=remaining)
                except queue.Empty:
                    break
            if batch:
                self._commit(batch, give_up=stop)
            for m in markers:
                m.set()

    def _commit(self, batch: list[dict], give_up: bool) -> None:
        delay = 0.05
        while True:
            try:
                with self.engine.begin() as conn:
                    conn.execute(execution_log.insert(), batch)
                self.committed += len(batch)
                self.batches += 1
                self.error = None
                return
            except Exception as exc:   # keep the rows, retry: the stream must not stop for the database
                self.error = f"{type(exc).__name__}: {exc}".splitlines()[0]
                log.error("execution log: commit of %d rows failed (%s); retrying", len(batch), self.error)
                if give_up or self._closing.is_set():
                    self.lost += len(batch)
                    return
                self._closing.wait(delay)
                delay = min(delay * 2, 2.0)
