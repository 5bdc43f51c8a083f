"""Real processes on one store: kill -9 while logging, three writers at once, the controller lease."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest
from _store_helpers import child
from trunkplan.store import INTERRUPTED, open_store


def reader(proc):
    """Collect a child's stdout lines (with arrival times) on a thread."""
    lines: list[tuple[float, str]] = []

    def run():
        for line in proc.stdout:
            if line.endswith("\n"):  # a child killed mid-print leaves a partial last line (one CI run: "queued")
                lines.append((time.time(), line.strip()))

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return lines


def wait_for(pred, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def migrated(db_url):
    open_store(db_url, migrate=True).close()
    return db_url


def test_kill_9_while_logging(migrated):
    proc = child("log", migrated)
    lines = reader(proc)
    try:
        ready = wait_for(lambda: next((ln for _, ln in lines if ln.startswith("ready")), None), 30, "the child")
        ex_id = ready.split()[1]
        time.sleep(0.7)
        killed_at = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    # the last progress line the child printed whose rows were queued >= 100 ms before the kill
    queued = [(int(n), float(t)) for _, ln in list(lines) if ln.startswith("queued") for n, t in [ln.split()[1:]]]
    assert queued and queued[-1][1] > killed_at - 0.3, "the child was streaming up to the kill"
    must_have = max(n for n, t in queued if t <= killed_at - 0.100)
    with open_store(migrated) as s:
        assert s.get_execution(ex_id).status == "RUNNING"          # as the crash left it
        assert ex_id in s.recover_interrupted()                     # what the service does at start
        ex = s.get_execution(ex_id)
        assert (ex.status, ex.code) == ("FAILED", INTERRUPTED)
        rows = list(s.read_log(ex_id))
    seqs = [r.seq for r in rows]
    assert seqs == list(range(len(rows))), "the log is a gap-free prefix of what was sent"
    assert len(rows) >= must_have, (f"lost rows queued more than 100 ms before the kill: have {len(rows)}, "
                                    f"need {must_have}")
    assert rows[-1].t <= killed_at


WRITERS = ("w1", "w2", "w3")


def test_three_writers_at_once(migrated):
    # on PostgreSQL writers of one scene used to race for its next revision number, and one in a loop
    # could lose 20 times in a row on a loaded machine (one CI run, two writers: Conflict)
    n = 120
    procs = [child("plans", migrated, tag, str(n)) for tag in WRITERS]
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
        assert "locked" not in err and out.strip() == "done"
    with open_store(migrated) as s:
        ids = set()
        cursor = None
        while True:
            page = s.list_plans(scene="shared", limit=100, cursor=cursor)
            ids |= {p.id for p in page.items}
            if (cursor := page.next_cursor) is None:
                break
        assert ids == {f"{tag}-{i}" for tag in WRITERS for i in range(n)}
        revs = s.scene_revisions("shared")
        assert [r.revision for r in revs] == list(range(1, len(WRITERS) * n + 1))   # no revision lost or doubled
        for tag in WRITERS:                                               # each writer's puts in its order
            assert [r.content["i"] for r in revs if r.content["writer"] == tag] == list(range(n))


def test_lease_across_processes(migrated):
    a = child("lease", migrated, "http://127.0.0.1:7001", "1.0")
    out_a = reader(a)
    procs = [a]
    try:
        wait_for(lambda: any(ln == "owned" for _, ln in out_a), 30, "A to own the controller")
        b = child("lease", migrated, "http://127.0.0.1:7002", "1.0")
        procs.append(b)
        out_b = reader(b)
        wait_for(lambda: out_b, 30, "B to start")
        time.sleep(0.5)                                  # more than one heartbeat of each
        assert [ln for _, ln in out_b] == ["not-owned"]
        with open_store(migrated) as s:
            lease = s.get_lease("arm")
            assert lease.address == "http://127.0.0.1:7001"     # what B's 409 would name
            # A dies: B takes over (same host, dead process: at its next heartbeat)
            os.kill(a.pid, signal.SIGKILL)
            a.wait(10)
            wait_for(lambda: any(ln == "owned" for _, ln in out_b), 5, "B to take over")
            assert s.get_lease("arm").address == "http://127.0.0.1:7002"
            # B freezes (alive, not renewing): C takes over once the lease expired, not before
            c = child("lease", migrated, "http://127.0.0.1:7003", "1.0")
            procs.append(c)
            out_c = reader(c)
            wait_for(lambda: out_c, 30, "C to start")
            assert [ln for _, ln in out_c] == ["not-owned"]
            # freeze B just after a renewal it committed (its lease's expiry moved), not at a random point
            # that may fall inside its renewal's transaction: a frozen process keeps its database lock
            # (SQLite's file lock, PostgreSQL's row lock), and then nobody can take over until it resumes
            before = s.get_lease("arm").expires_at
            wait_for(lambda: s.get_lease("arm").expires_at != before, 5, "B to renew")
            os.kill(b.pid, signal.SIGSTOP)
            stopped = time.monotonic()
            wait_for(lambda: any(ln == "owned" for _, ln in out_c), 5, "C to take over after expiry")
            assert time.monotonic() - stopped > 0.3
            os.kill(b.pid, signal.SIGCONT)
            wait_for(lambda: out_b[-1][1] == "not-owned", 5, "B to notice it lost the lease")
            assert s.get_lease("arm").address == "http://127.0.0.1:7003"
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)
