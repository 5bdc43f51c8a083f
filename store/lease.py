"""Keeping a controller lease: acquire, renew by heartbeat, notice losing it.

The lease is a row in ``controller_leases`` (one per controller) with an owner id, the
owner's address and an expiry on the database's clock. Whoever holds an unexpired lease
owns the controller; the heartbeat renews it every ``ttl_s / 3``. A lease whose owner ran
on the same host and whose process is gone is taken over at once; otherwise a dead or
frozen owner's lease is taken over when it expires (at most ``ttl_s`` later). A row rather
than a PostgreSQL advisory lock: it works the same on SQLite, it survives connection-pool
recycling, and the row carries the address a non-owner's 409 names.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections.abc import Callable

from .base import Lease, Store

log = logging.getLogger("trunkplan.store")


class LeaseKeeper:
    """Try to own ``controller`` and keep owning it, from a daemon thread.

    ``owned`` says whether this process owns it now; ``holder()`` is the lease in force
    (whoever holds it). ``on_change(owned)`` is called from the thread on every change.
    """

    def __init__(self, store: Store, controller: str, address: str, ttl_s: float = 10.0,
                 owner: str | None = None, on_change: Callable[[bool], None] | None = None,
                 recover_every: int = 3):
        self.store, self.controller, self.address, self.ttl_s = store, controller, address, ttl_s
        self.owner = owner or uuid.uuid4().hex
        self.on_change = on_change
        #: every this many beats (ttl_s), executions another process left RUNNING when it died are
        #: marked INTERRUPTED: processes sharing a store each have a lease of their own (an embedded
        #: simulator's), which nobody else takes over, so a dead one's executions would stay RUNNING
        self.recover_every = recover_every
        self.owned = False
        self.lease: Lease | None = None
        self._renewed = float("-inf")   # monotonic time of the last successful renewal
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def beat(self) -> bool:
        """One acquire-or-renew now; returns whether this process owns the controller."""
        taken = False  # another owner seen holding it, where the last lease seen was ours
        try:
            start = time.monotonic()
            lease = self.store.acquire_lease(self.controller, self.owner, self.address, self.ttl_s)
            owned = lease.owner == self.owner
            if owned:
                self._renewed = start
            taken = not owned and self.lease is not None and self.lease.owner == self.owner
            self.lease = lease
        except Exception as exc:
            # the database is unreachable: still ours until the last renewal would have run out
            # (with a margin for clock rates), then no longer provably ours
            log.warning("lease %s: heartbeat failed: %s", self.controller, exc)
            owned = self.owned and time.monotonic() - self._renewed < 0.8 * self.ttl_s
        if owned != self.owned or taken:  # (taken: after a spell unreachable, another process has it)
            self.owned = owned
            log.info("lease %s: %s", self.controller, "acquired" if owned else "not owned")
            if self.on_change is not None:
                self.on_change(owned)
        return owned

    def holder(self) -> Lease | None:
        return self.store.get_lease(self.controller)

    def start(self) -> LeaseKeeper:
        self.beat()
        self._thread = threading.Thread(target=self._run, name=f"trunkplan-lease-{self.controller}", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        beats = 0
        while not self._stop.wait(self.ttl_s / 3):
            self.beat()
            beats += 1
            if self.recover_every and beats % self.recover_every == 0:
                try:
                    for eid in self.store.recover_interrupted():
                        log.error("execution %s: its process stopped (killed or crashed) before it ended; "
                                  "now FAILED/INTERRUPTED", eid)
                except Exception as exc:
                    log.warning("lease %s: recovering interrupted executions failed: %s", self.controller, exc)

    def stop(self, release: bool = True) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(self.ttl_s)
        if release and self.owned:
            try:
                self.store.release_lease(self.controller, self.owner)
            except Exception as exc:
                log.warning("lease %s: release failed: %s", self.controller, exc)
        self.owned = False
