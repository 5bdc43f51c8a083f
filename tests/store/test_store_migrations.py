"""Schema versions: from an empty database, from the previous revision, and who migrates when."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import sqlalchemy as sa
from tests._mounts import need_read_only_mounts
from trunkplan.store import SchemaOutdated, SchemaTooNew, database_url, migrate, open_store


def engine_for(url: str) -> sa.Engine:
    return sa.create_engine(database_url(url))


def revision_of(url: str) -> str | None:
    eng = engine_for(url)
    try:
        with eng.connect() as conn:
            return migrate.current(conn)
    finally:
        eng.dispose()


def db_cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "trunkplan.cli", "db", *args], capture_output=True, text=True,
                          timeout=60, env=None if env is None else {**os.environ, **env})


def test_revisions_are_a_chain():
    revs = migrate.revisions()
    assert revs[0] == "0001" and revs[-1] == migrate.head() and len(revs) >= 2


def test_upgrade_from_empty_with_the_command(db_url):
    assert revision_of(db_url) is None
    status = db_cli("status", "--database-url", db_url, "--json")
    assert status.returncode == 1 and json.loads(status.stdout)["revision"] is None
    up = db_cli("upgrade", "--database-url", db_url)
    assert up.returncode == 0, up.stderr
    assert f"to revision {migrate.head()}" in up.stdout
    assert revision_of(db_url) == migrate.head()
    again = db_cli("upgrade", "--database-url", db_url, "--json")
    assert again.returncode == 0 and json.loads(again.stdout)["before"] == migrate.head()
    with open_store(db_url) as s:      # PostgreSQL opens without migrating: it is at head
        s.put_scene("x", {"a": 1})


def test_upgrade_from_the_previous_revision_keeps_data(backend, db_url):
    eng = engine_for(db_url)
    assert migrate.upgrade(eng, "0001") == (None, "0001")
    with eng.begin() as conn:      # data written by the 0001 schema, in plain SQL
        conn.execute(sa.text("INSERT INTO plans (id, created_at, status, request, result, robot_hash, scene_name) "
                             "VALUES ('old', 1.0, 'SUCCESS', '{\"a\": 1}', '{\"status\": \"SUCCESS\"}', 'h', 'shelf')"))
        conn.execute(sa.text("INSERT INTO executions (id, plan_id, controller, robot_hash, status, detail, "
                             "started_at) VALUES ('e-old', 'old', 'arm', 'h', 'RUNNING', '', 2.0)"))
        conn.execute(sa.text("INSERT INTO execution_log (execution_id, kind, t, pressures) "
                             "VALUES ('e-old', 'setpoint', 0.5, '[1.0, 2.0]')"))
        assert "controller_leases" not in sa.inspect(conn).get_table_names()
    eng.dispose()
    if backend == "postgresql":
        with pytest.raises(SchemaOutdated) as e:
            open_store(db_url)
        assert "0001" in str(e.value) and "trunkplan db upgrade" in str(e.value)
        assert revision_of(db_url) == "0001"          # refusing changed nothing
        assert db_cli("upgrade", "--database-url", db_url).returncode == 0
    with open_store(db_url) as s:                     # SQLite: migrated here, on opening
        assert revision_of(db_url) == migrate.head()
        assert s.get_plan("old").request == {"a": 1}
        ex = s.get_execution("e-old")
        assert ex.owner is None and ex.status == "RUNNING"
        assert [r.pressures for r in s.read_log("e-old")] == [[1.0, 2.0]]
        assert [p.id for p in s.list_plans(scene="shelf").items] == ["old"]
        assert s.recover_interrupted() == ["e-old"]
        assert s.acquire_lease("arm", "me", "http://me", 5).owner == "me"


def test_postgresql_is_not_migrated_on_open(pg_cluster):
    url = pg_cluster.create_database()
    with pytest.raises(SchemaOutdated) as e:
        open_store(url)
    msg = str(e.value)
    assert "no trunkplan schema" in msg and "trunkplan db upgrade --database-url" in msg
    assert pg_cluster.password not in msg            # the password is never printed
    assert revision_of(url) is None


def test_sqlite_file_in_data_dir_is_migrated_on_open(tmp_path, monkeypatch):
    monkeypatch.delenv("TRUNKPLAN_DATABASE_URL", raising=False)
    monkeypatch.setenv("TRUNKPLAN_DATA_DIR", str(tmp_path / "data"))
    with open_store() as s:
        assert s.url.endswith("/data/trunkplan.sqlite3")
    assert (tmp_path / "data" / "trunkplan.sqlite3").is_file()
    assert revision_of(f"sqlite:///{tmp_path / 'data' / 'trunkplan.sqlite3'}") == migrate.head()
    st = db_cli("status", "--data-dir", str(tmp_path / "data"))
    assert st.returncode == 0 and "newest " + migrate.head() in st.stdout


@pytest.mark.parametrize("how", ["empty --data-dir", "TRUNKPLAN_DATA_DIR", "sqlite URL", "TRUNKPLAN_DATABASE_URL"])
def test_reads_create_no_database_however_it_is_named(tmp_path, monkeypatch, how):
    """A read names where a missing database came from and creates nothing; an empty --data-dir (an
    unset shell variable) is an error, not the per-user store."""
    monkeypatch.delenv("TRUNKPLAN_DATABASE_URL", raising=False)
    env = {**os.environ, "TRUNKPLAN_DATA_DIR": str(tmp_path / "not-used")}
    args, said = {
        "empty --data-dir": (["--data-dir", ""], "--data-dir: expected a folder, got ''"),
        "TRUNKPLAN_DATA_DIR": ([], f"TRUNKPLAN_DATA_DIR: no trunkplan database in {tmp_path / 'typo'}"),
        "sqlite URL": (["--database-url", f"sqlite:///{tmp_path / 'typo.db'}"],
                       f"--database-url: no SQLite database file {tmp_path / 'typo.db'}"),
        "TRUNKPLAN_DATABASE_URL": ([], f"TRUNKPLAN_DATABASE_URL: no SQLite database file {tmp_path / 'typo.db'}"),
    }[how]
    if how == "TRUNKPLAN_DATA_DIR":
        env["TRUNKPLAN_DATA_DIR"] = str(tmp_path / "typo")
    if how == "TRUNKPLAN_DATABASE_URL":
        env["TRUNKPLAN_DATABASE_URL"] = f"sqlite:///{tmp_path / 'typo.db'}"
    for command in (["db", "status"], ["executions", "list"]) + ((["db", "upgrade"],) if args[:1] == ["--data-dir"]
                                                                 else ()):
        p = subprocess.run([sys.executable, "-m", "trunkplan.cli", *command, *args], capture_output=True, text=True,
                           timeout=60, env=env)
        assert p.returncode == 2 and said in p.stderr and "Traceback" not in p.stderr, (command, p.stderr)
    assert list(tmp_path.iterdir()) == []


def test_reads_of_a_mistyped_data_dir_create_nothing(tmp_path, monkeypatch):
    monkeypatch.delenv("TRUNKPLAN_DATABASE_URL", raising=False)
    typo = tmp_path / "no-such" / "data"
    st = db_cli("status", "--data-dir", str(typo))
    assert st.returncode == 2 and "no trunkplan database in" in st.stderr and "Traceback" not in st.stderr
    listing = subprocess.run([sys.executable, "-m", "trunkplan.cli", "executions", "list", "--data-dir", str(typo)],
                             capture_output=True, text=True, timeout=60)
    assert listing.returncode == 2 and "no trunkplan database in" in listing.stderr
    # one message, with the command that makes the database
    assert st.stderr.split(": ", 1)[1] == listing.stderr.split(": ", 1)[1]
    assert f"`trunkplan db upgrade --data-dir {typo}` creates one" in listing.stderr
    assert not (tmp_path / "no-such").exists()  # neither read made the folder nor an empty database
    assert db_cli("upgrade", "--data-dir", str(typo)).returncode == 0  # the write does
    assert (typo / "trunkplan.sqlite3").is_file()


def test_a_store_on_read_only_media_can_be_read(tmp_path, monkeypatch):
    # a data folder on a read-only file system (a backup, a mounted volume): the reads must work.
    # SQLite's WAL needs side files it cannot create there ("unable to open database file" before)
    import shlex

    import numpy as np
    from trunkplan.store import LogRow

    need_read_only_mounts("read-only store")  # (fails in CI, as the PostgreSQL store tests)
    monkeypatch.delenv("TRUNKPLAN_DATABASE_URL", raising=False)
    data = tmp_path / "data"
    store = open_store(None, data)
    store.put_plan(request={"scene": "s"}, result={"id": "p1", "status": "SUCCESS", "trajectory": [{"t": 0.0}]},
                   robot_hash="sha256:r")
    ex = store.create_execution(plan_id="p1", controller="arm", robot_hash="sha256:r")
    for k in range(3):
        store.log(ex.id, LogRow("setpoint", 0.01 * k, lengths=np.array([0.3, 0.31, 0.32]), pressures=[1.0, 2.0, 3.0],
                                seq=k))
    assert store.flush_log(10.0)
    store.finish_execution(ex.id, status="SUCCEEDED", code="OK")
    store.close()
    files = sorted(p.name for p in data.iterdir())
    assert files == ["trunkplan.sqlite3"]
    cli = shlex.join([sys.executable, "-m", "trunkplan.cli"])
    d = shlex.quote(str(data))

    def read_only(commands: str) -> subprocess.CompletedProcess:
        script = (f"mount --bind {d} {d} && mount -o remount,bind,ro {d} && "
                  f"{{ touch {d}/probe 2>/dev/null && echo WRITABLE; {commands} }}")
        p = subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True, text=True, timeout=120)
        assert "WRITABLE" not in p.stdout and "Traceback" not in p.stderr, (p.stdout, p.stderr)
        return p

    p = read_only(f"{cli} executions list --data-dir {d}; echo rc=$?; "
                  f"{cli} executions log {ex.id} --data-dir {d}; echo rc=$?; "
                  f"{cli} db status --data-dir {d}; echo rc=$?; "
                  f"{cli} db upgrade --data-dir {d}; echo rc=$?;")
    out = p.stdout
    parts = out.split("rc=")
    listing, log, status = parts[0], parts[1].split("\n", 1)[1], parts[2].split("\n", 1)[1]
    assert [ln.split("\n")[0] for ln in parts[1:]] == ["0", "0", "0", "0"], (out, p.stderr)
    (row,) = [json.loads(line) for line in listing.splitlines()]
    assert (row["id"], row["status"], row["plan_id"]) == (ex.id, "SUCCEEDED", "p1")
    assert [json.loads(line)["seq"] for line in log.splitlines()] == [0, 1, 2]
    assert f"revision {migrate.head()}; newest {migrate.head()}" in status  # (and the upgrade: nothing to do)

    # in a writable folder the reads leave nothing beside the database either (a read-only
    # connection there would leave the -shm and -wal it cannot remove)
    for args in (["executions", "list"], ["db", "status"], ["db", "upgrade"]):
        p = subprocess.run([sys.executable, "-m", "trunkplan.cli", *args, "--data-dir", str(data)],
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, p.stderr
        assert sorted(q.name for q in data.iterdir()) == files, args

    # a writer killed with changes in the -wal, and a copy without its -shm (a backup that left it
    # out): read-only, that cannot be read without losing those changes, and the reads say so
    # rather than show the execution as it was before them
    child = ("import os, sys\n"
             "from trunkplan.store import open_store\n"
             f"s = open_store(None, {str(data)!r})\n"
             f"s.finish_execution(s.create_execution(plan_id='p1', controller='arm2', robot_hash='h').id, "
             "status='FAILED', code='X')\n"
             "os._exit(0)\n")
    subprocess.run([sys.executable, "-c", child], check=True, timeout=60)
    wal = data / "trunkplan.sqlite3-wal"
    assert wal.stat().st_size > 0
    (data / "trunkplan.sqlite3-shm").unlink()
    p = read_only(f"{cli} executions list --data-dir {d}; echo rc=$?; {cli} db status --data-dir {d}; echo rc=$?;")
    assert p.stdout.split() == ["rc=1", "rc=1"], (p.stdout, p.stderr)
    assert p.stderr.count("copy the folder somewhere writable") == 2 and "trunkplan.sqlite3-wal" in p.stderr
    assert str(tmp_path) not in p.stderr  # the folder by its name, not the server's path
    # written back where it can be: both executions, the killed writer's too
    p = subprocess.run([sys.executable, "-m", "trunkplan.cli", "executions", "list", "--data-dir", str(data)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and len(p.stdout.splitlines()) == 2, p.stderr


def test_newer_schema_is_refused(db_url):
    eng = engine_for(db_url)
    migrate.upgrade(eng)
    with eng.begin() as conn:
        conn.execute(sa.text("UPDATE alembic_version SET version_num = '9999'"))
    eng.dispose()
    with pytest.raises(SchemaTooNew):
        open_store(db_url, migrate=True)
    r = db_cli("upgrade", "--database-url", db_url)
    assert r.returncode == 1 and "9999" in r.stderr and "Traceback" not in r.stderr


def test_bad_url_is_input_error(tmp_path):
    r = db_cli("upgrade", "--database-url", "mysql://somewhere/x")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.startswith("trunkplan db: --database-url: unsupported database 'mysql'"), r.stderr
    # a password with an unescaped '@' or '/': one line, exit 2, none of it echoed (a traceback or a
    # host "secretpw@127.0.0.1" printed before)
    for url in ("postgresql://tp:my@secretpw@127.0.0.1:5432/tp", "postgresql://tp:Xy@Secr:et99Pw/db@127.0.0.1:5432/tp",
                "postgresql://tp:p@secretpw/et99Pw@127.0.0.1:5432/tp"):
        r = db_cli("status", "--database-url", url)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert "percent-encode" in r.stderr and "secretpw" not in r.stderr and "et99Pw" not in r.stderr, r.stderr
    r = db_cli("upgrade", "--database-url", f"sqlite:///{tmp_path / 'no-such-folder' / 'x.db'}")
    assert r.returncode == 1 and "(the folder" in r.stderr and "does not exist)" in r.stderr, r.stderr
    r = db_cli("upgrade", env={"TRUNKPLAN_DATABASE_URL": "mysql://somewhere/x"})
    assert r.returncode == 2 and r.stderr.startswith("trunkplan db: TRUNKPLAN_DATABASE_URL: unsupported"), r.stderr


def test_executions_list_takes_only_real_statuses_and_limits():
    from trunkplan.cli.executions import STATUSES
    from trunkplan.hardware.executor import Status

    assert tuple(Status) == STATUSES  # the CLI's list is the executor's, in its order
    for args, said in ((["--status", "BOGUS"], "invalid choice: 'BOGUS'"),
                       (["--limit", "0"], "--limit: expected a whole number 1..1000, got 0")):
        p = subprocess.run([sys.executable, "-m", "trunkplan.cli", "executions", "list", *args], capture_output=True,
                           text=True, timeout=60)
        assert p.returncode == 2 and said in p.stderr and "Traceback" not in p.stderr, p.stderr


def test_serve_on_a_read_only_or_full_data_folder_says_so(tmp_path, monkeypatch):
    """serve on a read-only data folder said "unable to open database file" (no path, no
    reason); on a disk with room for the schema but not the shipped scenes it printed "serving
    on", a 90-line traceback and exited 3. Each is now one line naming the file, exit 2."""
    import shlex

    need_read_only_mounts("read-only store")
    monkeypatch.delenv("TRUNKPLAN_DATABASE_URL", raising=False)
    cli = shlex.join([sys.executable, "-m", "trunkplan.cli", "serve", "--port", "1", "--workers", "1"])
    ro, full = tmp_path / "ro", tmp_path / "full"
    ro.mkdir()
    full.mkdir()
    d, f = shlex.quote(str(ro)), shlex.quote(str(full))
    script = (f"mount --bind {d} {d} && mount -o remount,bind,ro {d} && mount -t tmpfs -o size=128k tmpfs {f} && "
              f"{{ {cli} --data-dir {d}; echo rc=$?; {cli} --data-dir {f}; echo rc=$?; }}")
    p = subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True, text=True, timeout=180,
                       env={**os.environ, "TRUNKPLAN_WARM_UP": "0"})
    assert p.stdout.split() == ["rc=2", "rc=2"], (p.stdout, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert "Traceback" not in p.stderr and "serving on" not in p.stderr, p.stderr
    assert lines[0].startswith("trunkplan serve: the database is not usable: ") and \
        f"{ro / 'trunkplan.sqlite3'}: the file or its folder is read-only" in lines[0], lines
    assert lines[1].startswith("trunkplan serve: the database is not usable: database or disk is full"), lines
    assert len(lines) == 2, lines


def test_a_postgresql_that_never_answers_does_not_hang(monkeypatch):
    """A server that accepts the connection and says nothing (a hung PostgreSQL, a wrong port
    behind a proxy) hung `db status` and every request: connecting is bounded."""
    import socket
    import time

    from trunkplan.store import sql

    monkeypatch.setattr(sql, "PG_CONNECT_TIMEOUT_S", 1)
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(4)
        port = listener.getsockname()[1]
        engine = sql.make_engine(database_url(f"postgresql://tp:x@127.0.0.1:{port}/tp"), pool_size=1)
        t0 = time.monotonic()
        with pytest.raises(sa.exc.OperationalError, match="timeout"):
            engine.connect()
        assert time.monotonic() - t0 < 5
        engine.dispose()


def test_db_upgrade_refuses_another_applications_database(tmp_path):
    """A database holding only another application's tables was "upgraded from an empty database",
    trunkplan's tables written in among them."""
    import sqlite3

    other = tmp_path / "app2.db"
    with sqlite3.connect(other) as conn:
        conn.execute("CREATE TABLE users (id INTEGER PRIMARY KEY)")
    r = db_cli("upgrade", "--database-url", f"sqlite:///{other}")
    assert r.returncode == 1 and "holds tables of another application (users)" in r.stderr, r.stderr
    from trunkplan.store import StoreError

    with pytest.raises(StoreError, match="holds tables of another application"):  # serve's automatic upgrade
        open_store(f"sqlite:///{other}", migrate=True)
    with sqlite3.connect(other) as conn:
        assert [t for (t,) in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")] == ["users"]
