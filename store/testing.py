"""A throwaway PostgreSQL cluster for tests and benchmarks (not for production use).

``initdb`` into a temporary directory, ``pg_ctl start`` listening on 127.0.0.1 on a free
port (and a Unix socket inside the directory), a random superuser password; ``stop()``
stops it and removes the directory. As root the cluster runs as the ``postgres`` system
user (``initdb`` refuses root). The binaries are found in ``TRUNKPLAN_PG_BIN``, on PATH, or
in ``/usr/lib/postgresql/<version>/bin`` (the newest).
"""

from __future__ import annotations

import contextlib
import glob
import os
import secrets
import shutil
import socket
import subprocess
import tempfile
import time
import uuid
from pathlib import Path

PG_BIN_ENV = "TRUNKPLAN_PG_BIN"


def pg_bin_dir() -> Path | None:
    """Where ``initdb`` and ``pg_ctl`` are, or None."""
    env = os.environ.get(PG_BIN_ENV, "").strip()
    candidates = [Path(env)] if env else []
    on_path = shutil.which("pg_ctl")
    if on_path:
        candidates.append(Path(on_path).parent)

    def version(p: str) -> tuple:
        v = Path(p).parent.name
        return tuple(int(x) for x in v.split(".") if x.isdigit())

    candidates += [Path(p) for p in sorted(glob.glob("/usr/lib/postgresql/*/bin"), key=version, reverse=True)]
    for c in candidates:
        if (c / "initdb").is_file() and (c / "pg_ctl").is_file():
            return c
    return None


def unavailable_reason() -> str | None:
    """Why a throwaway cluster cannot run here (None: it can)."""
    if pg_bin_dir() is None:
        return (f"PostgreSQL server binaries (initdb, pg_ctl) not found on PATH, in ${PG_BIN_ENV} or in "
                "/usr/lib/postgresql/*/bin")
    if os.name == "posix" and os.geteuid() == 0:
        try:
            import pwd

            pwd.getpwnam("postgres")
        except KeyError:
            return "running as root and there is no 'postgres' system user to run initdb as"
        if shutil.which("runuser") is None:
            return "running as root and runuser is missing"
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ThrowawayPostgres:
    """``with ThrowawayPostgres() as pg: url = pg.create_database()``.

    ``durable=False`` (tests) turns ``fsync`` off: fast, and a crash of the *server* may
    lose data, which no test provokes. Benchmarks use ``durable=True`` (the defaults).
    """

    def __init__(self, durable: bool = False, user: str = "trunkplan"):
        self.bin = pg_bin_dir()
        self.durable = durable
        self.user = user
        self.password = secrets.token_hex(16)
        self.port: int | None = None
        self.dir: Path | None = None
        self._as: list[str] = []

    def _run(self, *cmd: str, timeout: float = 120) -> subprocess.CompletedProcess:
        proc = subprocess.run([*self._as, *cmd], capture_output=True, text=True, timeout=timeout)
        if proc.returncode != 0:
            raise RuntimeError(f"{Path(cmd[0]).name} failed ({proc.returncode}): "
                               f"{(proc.stderr or proc.stdout).strip()[-2000:]}")
        return proc

    def start(self) -> ThrowawayPostgres:
        reason = unavailable_reason()
        if reason:
            raise RuntimeError(f"cannot start a throwaway PostgreSQL: {reason}")
        self.dir = Path(tempfile.mkdtemp(prefix="trunkplan-pg-"))
        try:
            if os.name == "posix" and os.geteuid() == 0:
                import pwd

                pw = pwd.getpwnam("postgres")
                os.chown(self.dir, pw.pw_uid, pw.pw_gid)
                self._as = ["runuser", "-u", "postgres", "--"]
            pwfile = self.dir / "pw"
            pwfile.write_text(self.password + "\n")
            if self._as:
                os.chown(pwfile, pw.pw_uid, pw.pw_gid)
            (self.dir / "sock").mkdir()
            if self._as:
                os.chown(self.dir / "sock", pw.pw_uid, pw.pw_gid)
            self._run(str(self.bin / "initdb"), "-D", str(self.dir / "data"), "-U", self.user,
                      f"--pwfile={pwfile}", "--auth-host=scram-sha-256", "--auth-local=scram-sha-256",
                      "-E", "UTF8", "--locale=C", "--no-instructions", "--no-sync")
            pwfile.unlink()
            settings = ["-c listen_addresses=127.0.0.1", f"-c unix_socket_directories={self.dir / 'sock'}",
                        "-c max_connections=200", "-c shared_buffers=64MB"]
            if not self.durable:
                settings += ["-c fsync=off", "-c full_page_writes=off"]
            for attempt in range(5):
                self.port = _free_port()
                try:
                    self._run(str(self.bin / "pg_ctl"), "-D", str(self.dir / "data"), "-l",
                              str(self.dir / "server.log"), "-w", "-t", "60",
                              "-o", " ".join([f"-p {self.port}", *settings]), "start")
                    break
                except RuntimeError:
                    if attempt == 4:
                        raise
        except BaseException:
            self._remove()
            raise
        return self

    def url(self, database: str = "postgres") -> str:
        return f"postgresql://{self.user}:{self.password}@127.0.0.1:{self.port}/{database}"

    def create_database(self, name: str | None = None) -> str:
        """A new empty database; returns its URL."""
        import psycopg

        name = name or "t_" + uuid.uuid4().hex[:16]
        with psycopg.connect(self.url(), autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def drop_database(self, name: str) -> None:
        import psycopg

        with psycopg.connect(self.url(), autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')

    def stop(self) -> None:
        if self.dir is None:
            return
        if (self.dir / "data" / "postmaster.pid").exists():
            with contextlib.suppress(RuntimeError, subprocess.TimeoutExpired):
                self._run(str(self.bin / "pg_ctl"), "-D", str(self.dir / "data"), "-m", "immediate", "-w",
                          "stop", timeout=60)
        self._remove()

    def _remove(self) -> None:
        if self.dir is not None:
            for _ in range(3):
                shutil.rmtree(self.dir, ignore_errors=True)
                if not self.dir.exists():
                    break
                time.sleep(0.2)
            self.dir = None

    def __enter__(self) -> ThrowawayPostgres:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
