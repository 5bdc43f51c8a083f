"""The store contract, run against SQLite and PostgreSQL (the ``backend`` fixture)."""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import threading

import numpy as np
import pytest
import sqlalchemy as sa
import yaml
from trunkplan import locations
from trunkplan.store import (
    INTERRUPTED,
    Conflict,
    InvalidInput,
    LogRow,
    NotFound,
    PlanExpired,
    Retention,
    open_store,
)


def sha256_of(doc) -> str:
    # independent of the store: the canonical JSON spelled out here
    return "sha256:" + hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":"),
                                                 ensure_ascii=False).encode()).hexdigest()


def plan(store, i=0, scene="shelf", status="SUCCESS", **kw):
    return store.put_plan(request={"scene": scene, "i": i}, result={"id": f"p{i:03d}", "status": status,
                                                                    "trajectory": [{"t": 0.0}, {"t": 1.5}]},
                          robot_hash="sha256:robot", scene_name=scene, scene_revision=1, scene_hash="sha256:s",
                          client="127.0.0.1", **kw)


# -- scenes

def test_scene_revisions_and_hashes(store):
    a = {"format": "trunkplan-scene/1", "robot": "octarm-vi", "obstacles": [{"name": "box", "size": [1, 2, 3]}]}
    b = dict(reversed(list(a.items())))                 # same mapping, other key order
    r1 = store.put_scene("shelf", a)
    r2 = store.put_scene("shelf", b)   # the same content again: nothing stored, the latest revision back
    r3 = store.put_scene("shelf", {**a, "robot": "other"})
    r4 = store.put_scene("shelf", a)   # back to revision 1's content: a new revision (it is not the latest)
    assert [r1.revision, r2.revision, r3.revision, r4.revision] == [1, 1, 2, 3]
    assert [r1.new, r2.new, r3.new, r4.new] == [True, False, True, True]
    assert r2.created_at == r1.created_at and r2.content == a
    assert r1.hash == r2.hash == r4.hash == sha256_of(a)
    assert r3.hash == sha256_of({**a, "robot": "other"}) != r1.hash
    assert store.get_scene("shelf").revision == 3
    assert store.get_scene("shelf", 1).content == a
    assert store.get_scene("shelf", 3).hash == r1.hash
    assert [r.revision for r in store.scene_revisions("shelf")] == [1, 2, 3]
    with pytest.raises(NotFound) as e:
        store.get_scene("shelf", 4)
    assert e.value.field == "revision"
    assert str(e.value) == "revision: scene 'shelf' has no revision 4 (the latest is 3)"
    with pytest.raises(NotFound) as e:
        store.get_scene("nope")
    assert e.value.field == "name"
    with pytest.raises(InvalidInput):
        store.get_scene("shelf", 0)
    store.put_scene("aisle", {"x": 1})
    assert [(s.name, s.latest_revision) for s in store.list_scenes()] == [("aisle", 1), ("shelf", 3)]


def test_scene_content_must_be_json(store):
    with pytest.raises(InvalidInput) as e:
        store.put_scene("bad", {"x": float("nan")})
    assert e.value.field == "content"
    assert store.scene_revisions("bad") == []


def test_shipped_scenes_seed_once_as_revision_1(store):
    files = sorted(p for p in locations.scenes_dir().glob("*.yaml"))
    assert files, "the package ships scene files"
    names = store.seed_scenes()
    assert names == [p.stem for p in files]
    for p in files:
        rev = store.get_scene(p.stem)
        assert (rev.revision, rev.source) == (1, "shipped")
        assert rev.content == yaml.safe_load(p.read_text())
        assert rev.hash == sha256_of(yaml.safe_load(p.read_text()))
    store.put_scene(files[0].stem, {"edited": True})
    assert store.seed_scenes() == []                 # once: nothing imported again
    assert store.get_scene(files[0].stem).revision == 2


# -- plans

def test_plan_roundtrip(store):
    rec = plan(store, 1)
    got = store.get_plan("p001")
    assert got == rec
    assert got.result["trajectory"][1]["t"] == 1.5
    assert (got.scene_name, got.scene_revision, got.scene_hash, got.robot_hash) == \
        ("shelf", 1, "sha256:s", "sha256:robot")
    with pytest.raises(Conflict):
        plan(store, 1)
    with pytest.raises(NotFound) as e:
        store.get_plan("p999")
    assert e.value.field == "plan_id"


def test_plan_listing_filters_and_cursor(store, clock):
    store.clock = clock
    made = []
    for i in range(23):
        clock.t += 1.0 if i % 4 else 0.0                 # some share a created_at: the id breaks the tie
        made.append(plan(store, i, scene="a" if i % 3 else "b", status="SUCCESS" if i % 2 else "TIMED_OUT"))
    newest_first = sorted(made, key=lambda p: (p.created_at, p.id), reverse=True)
    seen, cursor = [], None
    while True:
        page = store.list_plans(limit=5, cursor=cursor)
        seen += page.items
        cursor = page.next_cursor
        if cursor is None:
            break
    assert [p.id for p in seen] == [p.id for p in newest_first]
    # a page's cursor keeps working after newer plans arrive (keyset, not offset)
    first = store.list_plans(limit=5)
    clock.t += 10
    plan(store, 99)
    second = store.list_plans(limit=5, cursor=first.next_cursor)
    assert [p.id for p in second.items] == [p.id for p in newest_first[5:10]]

    only_b = store.list_plans(scene="b", limit=100).items
    assert {p.id for p in only_b} == {p.id for p in made if p.scene_name == "b"}
    ok_a = store.list_plans(scene="a", status="SUCCESS", limit=100).items
    assert {p.id for p in ok_a} == {p.id for p in made if p.scene_name == "a" and p.status == "SUCCESS"}
    with pytest.raises(InvalidInput) as e:
        store.list_plans(cursor="garbage!")
    assert e.value.field == "cursor"
    with pytest.raises(InvalidInput):
        store.list_plans(limit=0)
    # a cursor is only what a page of this listing made: forged keys and another listing's are refused
    import base64

    def forged(text: str) -> str:
        return base64.urlsafe_b64encode(text.encode()).decode().rstrip("=")

    t, pid = json.loads(base64.urlsafe_b64decode(first.next_cursor + "=" * (-len(first.next_cursor) % 4)))[1:]
    for bad in ("[true, false]", '[NaN, "a"]', '[1e400, "a"]', '[1.5, 99999999999999999999999]',
                json.dumps(["plans", True, pid]), json.dumps(["plans", float("nan"), pid]),
                json.dumps(["executions", t, pid]), json.dumps(["plans", t, "x" * 300]), json.dumps(["plans", t])):
        with pytest.raises(InvalidInput) as e:
            store.list_plans(cursor=forged(bad))
        assert e.value.field == "cursor", bad
    with pytest.raises(InvalidInput):
        store.list_executions(cursor=first.next_cursor)  # a plans cursor
    assert store.list_plans(limit=5, cursor=forged(json.dumps(["plans", t, pid]))).items == second.items


# -- executions

def test_execution_lifecycle(store):
    plan(store, 1)
    with pytest.raises(NotFound):
        store.create_execution(plan_id="p404", controller="arm", robot_hash="h")
    ex = store.create_execution(plan_id="p001", controller="arm", robot_hash="sha256:robot", rate_hz=100.0,
                                owner="http://127.0.0.1:8000")
    assert store.get_execution(ex.id).status == "RUNNING"
    store.update_execution(ex.id, detail="streaming", summary={"setpoints_sent": 10})
    done = store.finish_execution(ex.id, status="SUCCEEDED", code="OK", detail="trajectory executed",
                                  summary={"setpoints_sent": 151, "max_tracking_error": 0.001})
    assert (done.status, done.code, done.summary["setpoints_sent"]) == ("SUCCEEDED", "OK", 151)
    assert done.ended_at >= done.started_at
    assert store.get_execution(ex.id) == done
    with pytest.raises(Conflict):
        store.finish_execution(ex.id, status="FAILED", code="INTERNAL_ERROR")
    with pytest.raises(InvalidInput):
        store.finish_execution(ex.id, status="RUNNING", code=None)
    with pytest.raises(NotFound):
        store.get_execution("nope")


def test_execution_listing(store, clock):
    store.clock = clock
    plan(store, 1)
    plan(store, 2)
    ids = []
    for i in range(12):
        clock.t += 1
        ex = store.create_execution(plan_id="p001" if i % 2 else "p002", controller="arm", robot_hash="h")
        if i % 3 == 0:
            store.finish_execution(ex.id, status="FAILED", code="TIMED_OUT")
        ids.append(ex.id)
    seen, cursor = [], None
    while True:
        page = store.list_executions(limit=4, cursor=cursor)
        seen += [e.id for e in page.items]
        if (cursor := page.next_cursor) is None:
            break
    assert seen == ids[::-1]
    failed = store.list_executions(status="FAILED", limit=100).items
    assert [e.id for e in failed] == [ids[i] for i in (9, 6, 3, 0)]
    of_p1 = store.list_executions(plan_id="p001", limit=100).items
    assert {e.id for e in of_p1} == {ids[i] for i in range(12) if i % 2}


# -- execution log

def test_log_roundtrip_ndjson_csv(store):
    plan(store, 1)
    ex = store.create_execution(plan_id="p001", controller="arm", robot_hash="h")
    rows = []
    for k in range(1500):
        rows.append(LogRow("setpoint", k * 0.002, lengths=np.array([0.3, 0.31, 0.32]) + k * 1e-6,
                           pressures=[10.0 + k, 20.0, 30.0], seq=k))
        rows.append(LogRow("feedback", k * 0.002 + 0.001, sections=[[0.3, 1.2, 0.1], [0.3, -0.5, 2.0]],
                           lengths=[0.3, 0.31, 0.32], pressures=[10.0, 20.0, 30.0],
                           tracking_error=float("nan") if k == 7 else 1e-4 * k, seq=k))

    def sender():
        for r in rows:
            store.log(ex.id, r)

    th = threading.Thread(target=sender)
    th.start()
    th.join()
    assert store.flush_log(10.0)
    back = list(store.read_log(ex.id))
    assert len(back) == len(rows)
    for mine, theirs in zip(rows, back, strict=True):
        assert theirs.kind == mine.kind and theirs.t == mine.t and theirs.seq == mine.seq
        assert theirs.lengths == pytest.approx(list(mine.lengths))
    assert back[15].tracking_error is None              # NaN is stored as "no value", not as NaN
    assert back[3].sections == [[0.3, 1.2, 0.1], [0.3, -0.5, 2.0]]
    assert len(list(store.read_log(ex.id, kind="feedback"))) == 1500

    chunks = list(store.log_ndjson(ex.id))
    assert len(chunks) == 6 and all(chunk.endswith("\n") for chunk in chunks)  # 500 rows a chunk
    lines = "".join(chunks).splitlines()
    assert len(lines) == 3000 and json.loads(lines[1]) == back[1].to_dict()

    table = list(csv.DictReader(io.StringIO("".join(store.log_csv(ex.id)))))
    assert len(table) == 3000
    assert table[0]["kind"] == "setpoint" and table[0]["s1"] == "" and float(table[0]["pressure1"]) == 10.0
    assert float(table[1]["kappa2"]) == -0.5 and float(table[1]["phi2"]) == 2.0
    assert math.isclose(float(table[3]["tracking_error"]), 1e-4)
    with pytest.raises(NotFound):
        list(store.log_ndjson("nope"))


# -- crash recovery and leases

def test_recover_interrupted(store):
    plan(store, 1)
    running = store.create_execution(plan_id="p001", controller="arm", robot_hash="h")
    done = store.create_execution(plan_id="p001", controller="arm", robot_hash="h")
    store.finish_execution(done.id, status="SUCCEEDED", code="OK")
    lease = store.acquire_lease("leased-elsewhere", "owner-b", "http://b:8000", ttl_s=30)
    assert lease.owner == "owner-b"
    other = store.create_execution(plan_id="p001", controller="leased-elsewhere", robot_hash="h")
    assert store.recover_interrupted() == [running.id]
    got = store.get_execution(running.id)
    assert (got.status, got.code) == ("FAILED", INTERRUPTED) and got.ended_at is not None
    assert store.get_execution(done.id).status == "SUCCEEDED"
    assert store.get_execution(other.id).status == "RUNNING"   # a live owner still runs it
    with pytest.raises(Conflict):                              # the old process cannot overwrite it
        store.finish_execution(running.id, status="SUCCEEDED", code="OK")
    assert store.recover_interrupted() == []


def test_an_interrupted_execution_keeps_what_its_log_shows(store):
    # recovered, it said setpoints_sent 0 and ended at the time of recovery (days later, maybe)
    plan(store, 1)
    ex = store.create_execution(plan_id="p001", controller="arm", robot_hash="h")
    store.update_execution(ex.id, summary={"streaming_started_at": 1000.0, "setpoints_planned": 50})
    for k in range(7):
        store.log(ex.id, LogRow("setpoint", 0.01 * k, pressures=[1.0]))
        store.log(ex.id, LogRow("feedback", 0.01 * k + 0.005, lengths=[0.3]))
    assert store.flush_log(5.0)
    assert store.recover_interrupted() == [ex.id]
    got = store.get_execution(ex.id)
    assert got.code == INTERRUPTED and got.summary["setpoints_sent"] == 7 and got.summary["setpoints_planned"] == 50
    assert got.summary["duration"] == pytest.approx(0.06) and got.ended_at == pytest.approx(1000.06)


def test_a_lease_of_this_pid_but_another_owner_is_a_previous_process():
    # a restarted container: its serve gets the pid the last one had, so "same pid" is not "alive"
    import os
    from types import SimpleNamespace

    from trunkplan.store import sql

    here = SimpleNamespace(host=sql.HOST, pid=os.getpid(), owner="owner-of-an-earlier-process")
    assert sql._local_owner_dead(here)
    sql._OWNERS_HERE.add("owner-of-this-process")
    assert not sql._local_owner_dead(SimpleNamespace(host=sql.HOST, pid=os.getpid(), owner="owner-of-this-process"))
    assert not sql._local_owner_dead(SimpleNamespace(host="another-host", pid=os.getpid(), owner="x"))


def test_lease_one_owner(store):
    import time

    a = store.acquire_lease("arm", "A", "http://a:8000", ttl_s=0.5)
    assert (a.owner, a.address) == ("A", "http://a:8000")
    b = store.acquire_lease("arm", "B", "http://b:8000", ttl_s=0.5)
    assert (b.owner, b.address) == ("A", "http://a:8000")       # B learns who owns it
    renewed = store.acquire_lease("arm", "A", "http://a:8000", ttl_s=0.5)
    assert renewed.owner == "A" and renewed.expires_at > a.expires_at
    assert store.get_lease("arm").owner == "A"
    plan(store, 1)
    ex = store.create_execution(plan_id="p001", controller="arm", robot_hash="h", owner="http://a:8000")
    time.sleep(0.6)                                              # A stopped renewing: expired
    assert store.get_lease("arm") is None
    b = store.acquire_lease("arm", "B", "http://b:8000", ttl_s=5)
    assert b.owner == "B"
    assert store.get_execution(ex.id).code == INTERRUPTED        # taking over ends A's execution
    assert not store.release_lease("arm", "A")
    assert store.release_lease("arm", "B")
    assert store.get_lease("arm") is None


# -- retention

def test_retention_by_count_keeps_referenced(db_url, clock):
    store = open_store(db_url, migrate=True, clock=clock, retention=Retention(plan_max_count=3, sweep_interval_s=1e9))
    try:
        for i in range(6):
            clock.t += 1
            plan(store, i)
        ex = store.create_execution(plan_id="p000", controller="arm", robot_hash="h")
        clock.t += 1
        out = store.apply_retention()
        assert out["plans_expired"] == 2                    # p001, p002 (p000 is referenced)
        for pid in ("p001", "p002"):
            with pytest.raises(PlanExpired) as e:
                store.get_plan(pid)
            assert e.value.expired_at == clock.t and e.value.field == "plan_id"
        assert store.get_plan("p000").id == "p000"
        assert {p.id for p in store.list_plans(limit=100).items} == {"p000", "p003", "p004", "p005"}
        store.finish_execution(ex.id, status="SUCCEEDED", code="OK")
    finally:
        store.close()


def test_retention_in_the_background_never_holds_up_storing_a_plan(db_url, clock):
    # a sweep that takes long (a big log to delete, a slow disk) runs on its own thread: storing a
    # plan does not wait for it (it did: the request that triggered a sweep ran it)
    import threading

    store = open_store(db_url, migrate=True, clock=clock, retention=Retention(plan_max_count=1, sweep_interval_s=0))
    release, entered = threading.Event(), threading.Event()
    real = store.apply_retention

    def slow_sweep(now=None):
        entered.set()
        assert release.wait(30)
        return real(now)

    store.apply_retention = slow_sweep
    try:
        store.start_retention()
        assert entered.wait(10)  # the first sweep runs at once, and now hangs
        stored = []
        putter = threading.Thread(target=lambda: stored.extend(plan(store, i).id for i in range(3)), daemon=True)
        putter.start()
        putter.join(10)
        assert not putter.is_alive() and stored == ["p000", "p001", "p002"]  # while the sweep hung
        release.set()
        assert store.wait_for_sweep(20)
        assert store.last_sweep_result is not None and store.last_sweep_error is None
        for pid in ("p000", "p001"):
            with pytest.raises(PlanExpired):
                store.get_plan(pid)
        assert store.get_plan("p002").id == "p002"
        sweeper = store._sweeper
    finally:
        release.set()
        store.close()
    assert not sweeper.is_alive()  # close ended it


def test_closing_the_store_stops_a_sweep_between_its_transactions(db_url, clock, monkeypatch):
    # a sweep deleting a long log is stopped by close after its current short transaction, not
    # waited for to its end (nor left running on a disposed engine)
    import threading
    import time

    import trunkplan.store.sql as sql

    monkeypatch.setattr(sql, "LOG_CHUNK", 5)
    store = open_store(db_url, migrate=True, clock=clock,
                       retention=Retention(execution_max_count=1, sweep_interval_s=0))
    plan(store, 1)
    old = store.create_execution(plan_id="p001", controller="arm", robot_hash="h")
    for k in range(500):
        store.log(old.id, LogRow("setpoint", k * 0.01, lengths=np.array([0.3, 0.31, 0.32]), seq=k))
    assert store.flush_log(10.0)
    store.finish_execution(old.id, status="SUCCEEDED", code="OK")
    clock.t += 1
    newer = store.create_execution(plan_id="p001", controller="arm", robot_hash="h")
    store.finish_execution(newer.id, status="SUCCEEDED", code="OK")
    entered = threading.Event()
    write = store._write
    calls = []

    def slow_write():  # 10 ms a transaction of the sweep: its 100 chunks take a second or more
        if threading.current_thread().name == "trunkplan-retention":
            calls.append(1)
            if len(calls) >= 5:  # the sweep is deleting the log
                entered.set()
            time.sleep(0.01)
        return write()

    store._write = slow_write
    store.start_retention()
    assert entered.wait(20)
    sweeper = store._sweeper
    store.close()
    assert not sweeper.is_alive()
    assert store.wait_for_sweep(5) is False  # closed: said at once, not after the timeout
    reopened = open_store(db_url, migrate=True)
    try:
        left = len(list(reopened.read_log(old.id)))
        assert 0 < left < 500, left  # stopped part way, between two transactions
    finally:
        reopened.close()


def test_retention_runs_periodically_without_new_plans(db_url, clock):
    import time

    store = open_store(db_url, migrate=True, clock=clock, retention=Retention(plan_max_count=1, sweep_interval_s=1))
    try:
        plan(store, 0)
        clock.t += 10
        plan(store, 1)
        assert store.get_plan("p000").id == "p000"   # not started: storing a plan sweeps nothing
        store.start_retention()
        assert store.wait_for_sweep(20)
        with pytest.raises(PlanExpired):
            store.get_plan("p000")
        plan(store, 2)                                 # within the interval of the last sweep: no sweep asked
        assert store._sweeps_asked == 1
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:             # the next periodic sweep (every 1 s) expires p001
            try:
                store.get_plan("p001")
            except PlanExpired:
                break
            time.sleep(0.05)
        else:
            raise AssertionError("no periodic sweep expired p001")
        assert store.get_plan("p002").id == "p002"
    finally:
        store.close()


def test_retention_by_age_and_tombstones(db_url, clock):
    r = Retention(plan_max_age_s=100, execution_max_age_s=50, tombstone_s=1000, sweep_interval_s=1e9)
    store = open_store(db_url, migrate=True, clock=clock, retention=r)
    try:
        t0 = clock.t
        plan(store, 1)
        plan(store, 2)
        ex = store.create_execution(plan_id="p002", controller="arm", robot_hash="h")
        store.log(ex.id, LogRow("setpoint", 0.0, pressures=[1.0]))
        store.flush_log()
        clock.t = t0 + 101
        with pytest.raises(PlanExpired) as e:                # expired at lookup, before any sweep
            store.get_plan("p001")
        assert e.value.expired_at == t0 + 100
        assert store.get_plan("p002").id == "p002"           # its running execution keeps it
        assert [p.id for p in store.list_plans().items] == ["p002"]
        store.apply_retention()
        assert store.get_execution(ex.id).status == "RUNNING"   # a running execution is never deleted
        store.finish_execution(ex.id, status="SUCCEEDED", code="OK")
        clock.t = t0 + 2000                                   # long after p002's age
        store.apply_retention()
        with pytest.raises(NotFound):
            store.get_execution(ex.id)
        assert list(store.read_log(ex.id)) == []
        with pytest.raises(PlanExpired) as e:                 # p002 expires with its execution, now:
            store.get_plan("p002")                            # not at its age, 1900 s ago (its
        assert e.value.expired_at == t0 + 2000                # tombstone then went at once)
        with pytest.raises(NotFound):                         # p001's tombstone went after 1000 s
            store.get_plan("p001")
        clock.t = t0 + 2000 + 1001
        store.apply_retention()
        with pytest.raises(NotFound):                         # and p002's 1000 s later
            store.get_plan("p002")
    finally:
        store.close()


# -- restart survival and schema

def test_everything_survives_reopen(db_url):
    with open_store(db_url, migrate=True) as s:
        s.seed_scenes()
        s.put_scene("fig1-hold-tip", {"edited": 1})
        plan(s, 1)
        ex = s.create_execution(plan_id="p001", controller="arm", robot_hash="h")
        for k in range(300):
            s.log(ex.id, LogRow("setpoint", k / 500, pressures=[k, k + 1.0, k + 2.0], seq=k))
        s.finish_execution(ex.id, status="CANCELED", code="CANCELED", detail="canceled at t = 0.6 s")
        s.acquire_lease("arm", "A", "http://a", ttl_s=60)
    with open_store(db_url) as s:          # PostgreSQL: already at head, no migration needed
        assert s.get_scene("fig1-hold-tip").revision == 2
        assert s.get_scene("fig1-hold-tip", 1).source == "shipped"
        assert s.get_plan("p001").result["trajectory"][1] == {"t": 1.5}
        got = s.get_execution(ex.id)
        assert (got.status, got.code, got.detail) == ("CANCELED", "CANCELED", "canceled at t = 0.6 s")
        assert [r.seq for r in s.read_log(ex.id)] == list(range(300))
        assert s.get_lease("arm").owner == "A"


def test_schema_matches_the_models(store):
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext
    from trunkplan.store.schema import metadata

    with store.engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), metadata)
    assert diff == []
    with store.engine.connect() as conn:
        assert set(sa.inspect(conn).get_table_names()) >= {"scene_revisions", "plans", "executions",
                                                           "execution_log", "controller_leases"}


def test_a_lease_keeper_keeps_owning_through_an_outage_until_another_owner_is_seen():
    # the database unreachable: not provably owned, but nobody has taken it, so a running stream goes on
    # (the service cancels only when another owner holds it); then, seen held by another: changed
    import time

    from trunkplan.store.base import Lease
    from trunkplan.store.lease import LeaseKeeper

    class Flaky:
        def __init__(self):
            self.answers = []

        def acquire_lease(self, controller, owner, address, ttl_s):
            answer = self.answers.pop(0)
            if isinstance(answer, Exception):
                raise answer
            return Lease(controller, answer, address, 0.0, 0.0)

    store, changes = Flaky(), []
    keeper = LeaseKeeper(store, "arm", "http://a", ttl_s=0.01, owner="A", on_change=changes.append)
    store.answers = ["A", OSError("down"), OSError("down"), "B", "B"]
    assert keeper.beat() and changes == [True]
    time.sleep(0.02)  # 0.8 ttl passes: no longer provably ours
    keeper.beat()
    keeper.beat()
    assert changes == [True, False] and keeper.lease.owner == "A"  # the last lease seen is still ours
    keeper.beat()  # back, and B holds it: said again, so that a stream still going on is stopped
    assert changes == [True, False, False] and keeper.lease.owner == "B"
    keeper.beat()
    assert changes == [True, False, False]


def test_a_lease_keeper_recovers_what_dead_processes_left_running(store):
    # processes sharing a store each hold a lease of their own (an embedded simulator's); nobody
    # takes a dead one's over, so its execution stayed RUNNING for as long as the others lived
    import time

    from trunkplan.store.lease import LeaseKeeper

    plan(store, 1)
    dead = store.create_execution(plan_id="p001", controller="tcp://127.0.0.1:1", robot_hash="h")
    keeper = LeaseKeeper(store, "tcp://127.0.0.1:2", "http://a", ttl_s=0.06, recover_every=1).start()
    try:
        deadline = time.monotonic() + 10
        while store.get_execution(dead.id).status == "RUNNING":
            assert time.monotonic() < deadline, "not recovered"
            time.sleep(0.02)
    finally:
        keeper.stop()
    assert store.get_execution(dead.id).code == INTERRUPTED


def test_csv_of_a_row_with_a_non_finite_value(store):
    # the writer stores a NaN as null; the CSV export then failed on float(None) after its first row
    import csv
    import io

    plan(store, 1)
    ex = store.create_execution(plan_id="p001", controller="arm", robot_hash="h")
    store.log(ex.id, LogRow("feedback", 0.0, lengths=[0.3, float("nan"), 0.32]))
    store.log(ex.id, LogRow("feedback", 0.01, lengths=[0.3, 0.31, 0.32]))
    assert store.flush_log(5.0)
    table = list(csv.DictReader(io.StringIO("".join(store.log_csv(ex.id)))))
    assert len(table) == 2 and table[0]["length2"] == "" and float(table[1]["length2"]) == 0.31


def test_retention_deletes_a_long_log_in_chunks(db_url, clock, monkeypatch):
    # one transaction for a long log held the write lock for seconds, and a running execution's log
    # waited behind it; chunks of LOG_CHUNK rows leave room between them (here 100, for 250 rows)
    from trunkplan.store import sql

    monkeypatch.setattr(sql, "LOG_CHUNK", 100)
    store = open_store(db_url, migrate=True, clock=clock, retention=Retention(execution_max_count=1,
                                                                             sweep_interval_s=1e9))
    try:
        plan(store, 1)
        old = store.create_execution(plan_id="p001", controller="arm", robot_hash="h")
        for k in range(250):
            store.log(old.id, LogRow("setpoint", k * 0.01, pressures=[1.0]))
        assert store.flush_log(10.0)
        store.finish_execution(old.id, status="SUCCEEDED", code="OK")
        clock.t += 1
        new = store.create_execution(plan_id="p001", controller="arm", robot_hash="h")
        store.log(new.id, LogRow("setpoint", 0.0, pressures=[1.0]))
        assert store.flush_log(10.0)
        assert store.apply_retention()["executions_deleted"] == 1
        with pytest.raises(NotFound):
            store.get_execution(old.id)
        assert len(list(store.read_log(new.id))) == 1  # a running execution keeps its log
    finally:
        store.close()


def test_an_expired_plan_id_can_be_stored_again(db_url, clock):
    # a saved plan document posted after retention removed its copy was a 410 PLAN_EXPIRED for good
    store = open_store(db_url, migrate=True, clock=clock, retention=Retention(plan_max_count=1, sweep_interval_s=1e9))
    try:
        plan(store, 1)
        clock.t += 1
        plan(store, 2)
        clock.t += 1
        store.apply_retention()
        with pytest.raises(PlanExpired):
            store.get_plan("p001")
        clock.t += 1
        again = plan(store, 1)
        assert store.get_plan("p001") == again and again.created_at == clock.t
        with pytest.raises(Conflict):  # a live plan's id is still taken
            plan(store, 1)
    finally:
        store.close()


def test_csv_of_an_empty_log_has_the_robots_columns(store):
    # an execution that failed before its first setpoint: the header had kind,t,seq,tracking_error only,
    # and a script reading several executions' CSVs met a table of another shape
    robot = {"sections": [{"name": "a"}, {"name": "b"}], "actuators": {"angles_deg": [90.0, 210.0, 330.0]}}
    store.put_plan(request={}, result={"id": "p7", "status": "SUCCESS", "robot": robot}, robot_hash="h")
    ex = store.create_execution(plan_id="p7", controller="arm", robot_hash="h")
    header = "".join(store.log_csv(ex.id)).splitlines()
    assert header == ["kind,t,seq,s1,kappa1,phi1,s2,kappa2,phi2," + ",".join(f"length{i}" for i in range(1, 7))
                      + "," + ",".join(f"pressure{i}" for i in range(1, 7)) + ",tracking_error"]
    # a plan that says nothing of its robot: the columns come from the rows, as before
    plan(store, 1)
    other = store.create_execution(plan_id="p001", controller="arm", robot_hash="h")
    assert "".join(store.log_csv(other.id)) == "kind,t,seq,tracking_error\n"
