"""``trunkplan serve``: the planning service (embedded simulated controller by default)."""

from __future__ import annotations

import argparse
import ipaddress
import os
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default=None, help="bind address (default 127.0.0.1, or TRUNKPLAN_HOST)")
    parser.add_argument("--port", type=int, default=None, help="port (default 8000, or TRUNKPLAN_PORT)")
    parser.add_argument("--controller", default=None, metavar="tcp://HOST:PORT",
                        help="drive this controller instead of the embedded simulator")
    parser.add_argument("--scenes-dir", type=Path, default=None,
                        help="scenes folder (default: the shipped scenes, or TRUNKPLAN_SCENES_DIR)")
    parser.add_argument("--workers", type=int, default=None, help="planning processes (default 2)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--data-dir", default=None, metavar="DIR",
                       help="keep scenes, plans, executions and logs in DIR/trunkplan.sqlite3 (default: "
                            "$TRUNKPLAN_DATA_DIR, else the per-user data folder)")
    where.add_argument("--database-url", default=None, metavar="URL",
                       help="postgresql://USER:PASSWORD@HOST:PORT/DB instead (default: $TRUNKPLAN_DATABASE_URL); "
                            "migrate it first with `trunkplan db upgrade`")
    parser.add_argument("--public-url", default=None, metavar="URL",
                        help="where this process answers, named to clients of other processes sharing the "
                             "database (default http://HOST:PORT)")
    parser.add_argument("--planner", choices=("local", "ray"), default=None,
                        help="where plans run: local worker processes (default) or actors on a Ray cluster "
                             "(TRUNKPLAN_PLANNER; needs the [ray] extra)")
    parser.add_argument("--ray-address", default=None, metavar="auto|HOST:PORT|ray://HOST:PORT",
                        help="the Ray cluster for --planner ray (default auto: RAY_ADDRESS or a head on this "
                             "machine; TRUNKPLAN_RAY_ADDRESS)")
    parser.add_argument("--ray-actors", type=int, default=None,
                        help="planner actors on the cluster (default: one per cluster CPU)")


#: the command-line option of each setting ``serve`` takes one for
_OPTIONS = {"host": "--host", "port": "--port", "controller": "--controller", "scenes_dir": "--scenes-dir",
            "pool_size": "--workers", "data_dir": "--data-dir", "database_url": "--database-url",
            "public_url": "--public-url", "planner": "--planner", "ray_address": "--ray-address",
            "ray_actors": "--ray-actors"}


def _cannot_listen(host: str, port: int) -> str | None:
    """Why ``host:port`` cannot be listened on now (in use, no such address), or None."""
    import socket

    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
        family, kind, proto, _, addr = infos[0]
        with socket.socket(family, kind, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn binds
            s.bind(addr)
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def run(args: argparse.Namespace) -> int:
    from trunkplan.service.settings import Settings  # light: bad settings are refused before the heavy imports

    if args.data_dir is not None and not args.data_dir.strip():  # an unset shell variable: not the working folder
        print("trunkplan serve: --data-dir: expected a folder, got ''", file=sys.stderr)
        return 2

    overrides = {k: v for k, v in {"host": args.host, "port": args.port, "controller": args.controller,
                                   "scenes_dir": args.scenes_dir, "pool_size": args.workers,
                                   "data_dir": args.data_dir, "database_url": args.database_url,
                                   "public_url": args.public_url, "planner": args.planner,
                                   "ray_address": args.ray_address, "ray_actors": args.ray_actors}.items()
                 if v is not None}
    if "TRUNKPLAN_SIMULATOR" not in os.environ:  # the embedded controller's 500 Hz loop off the API's GIL
        overrides["simulator"] = "process"
    if args.data_dir is not None:   # an explicit folder wins over $TRUNKPLAN_DATABASE_URL
        overrides["database_url"] = None
    from pydantic import ValidationError

    try:
        settings = Settings(**overrides)
    except ValidationError as exc:  # one short line a problem, naming the setting (never a token's value)
        for err in exc.errors(include_url=False, include_input=False):
            name = ".".join(str(x) for x in err["loc"])
            msg = err["msg"].removeprefix("Value error, ")
            # the option the user typed, else the environment variable the value came from
            where = _OPTIONS.get(name, "") if name in overrides else ""
            print(f"trunkplan serve: {where or 'TRUNKPLAN_' + name.upper()}: {msg.removeprefix(name + ': ')}",
                  file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"trunkplan serve: {exc}", file=sys.stderr)
        return 2
    if settings.planner != "ray" and (args.ray_actors is not None or args.ray_address is not None):
        option = "--ray-actors" if args.ray_actors is not None else "--ray-address"
        print(f"trunkplan serve: {option}: plans run on a Ray cluster only with --planner ray", file=sys.stderr)
        return 2
    if settings.database_url is not None:  # said before the heavy imports, naming where the URL came from
        from trunkplan.store import InvalidInput, database_url

        try:
            database_url(settings.database_url.get_secret_value(),
                         "--database-url" if args.database_url is not None else "TRUNKPLAN_DATABASE_URL")
        except InvalidInput as exc:
            print(f"trunkplan serve: {exc}", file=sys.stderr)
            return 2
    if not is_loopback(settings.host):  # planning off loopback needs a token too
        settings = settings.model_copy(update={"open_planning": False})
    if not is_loopback(settings.host) and settings.api_token is None:
        print(f"trunkplan serve: refusing to listen on {settings.host}, which is not a loopback address, without "
              "an API token: set TRUNKPLAN_API_TOKEN (commanding hardware needs it)", file=sys.stderr)
        return 2
    if settings.controller is not None and not settings.controller.startswith("sim://") \
            and settings.api_token is None:  # every process of this machine reaches a loopback port
        where = "--controller" if args.controller is not None else "TRUNKPLAN_CONTROLLER"
        print(f"trunkplan serve: {where}: refusing to drive {settings.controller}, which may be hardware, without an "
              "API token: set TRUNKPLAN_API_TOKEN (without one, any process that reaches the port could move the "
              "trunk)", file=sys.stderr)
        return 2
    if not settings.scenes_dir.is_dir():
        print(f"trunkplan serve: scenes folder {settings.scenes_dir} does not exist (--scenes-dir)", file=sys.stderr)
        return 2
    from trunkplan import locations
    from trunkplan.formats import robot_names

    robots = locations.robots_dir(settings.scenes_dir)
    if settings.robot not in robot_names(robots):  # the controller's robot: said now, not as a startup traceback
        print(f"trunkplan serve: TRUNKPLAN_ROBOT: no robot {settings.robot!r} in {robots} (known: "
              f"{robot_names(robots)}); a scenes folder keeps its robots in robots/ (or set TRUNKPLAN_ROBOTS_DIR)",
              file=sys.stderr)
        return 2
    busy = _cannot_listen(settings.host, settings.port)
    if busy:  # said before the service starts (uvicorn would print its own error, then exit 3)
        print(f"trunkplan serve: cannot listen on {settings.host}:{settings.port}: {busy}", file=sys.stderr)
        return 1
    import uvicorn
    from trunkplan.service.app import create_app, open_service_store
    from trunkplan.store import StoreError

    if settings.planner == "ray":  # reachable: else one line (no CPUs for its actors: below, as they start)
        problem = connect_ray(settings.ray_address)
        if problem:
            print(f"trunkplan serve: {problem}", file=sys.stderr)
            return 2
        import signal

        # ray.init installed a SIGTERM handler that exits 15; uvicorn raises the signal again once it
        # has shut down, and the service then ended 15 on Ray, 143 (killed by SIGTERM) on the local planner
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    store = None
    try:   # before serving: an outdated PostgreSQL schema (or a bad URL) refuses to start, and so does a
        # store that cannot take the shipped scenes (a full or read-only disk): said, not a traceback
        store = open_service_store(settings)
        store.seed_scenes(settings.scenes_dir)
    except StoreError as exc:
        print(f"trunkplan serve: {exc}", file=sys.stderr)
        return _closed(store, 2)
    except OSError as exc:
        where = "--data-dir" if args.data_dir is not None else (
            "TRUNKPLAN_DATA_DIR" if os.environ.get("TRUNKPLAN_DATA_DIR", "").strip() else "the data folder")
        print(f"trunkplan serve: {where}: cannot create the data folder {exc.filename or ''}: {exc.strerror}",
              file=sys.stderr)
        return _closed(store, 2)
    except Exception as exc:   # the database is unreachable, full or read-only
        import sqlalchemy as sa

        if not isinstance(exc, sa.exc.SQLAlchemyError):
            raise
        reason = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
        print(f"trunkplan serve: the database is not usable: {reason}{_sqlite_hint(settings)}",
              file=sys.stderr)
        return _closed(store, 2)
    pool = None
    if settings.planner == "ray":  # the actors start before "serving on": a failure is one line, not
        from trunkplan.cluster.pool import ClusterError  # uvicorn's startup traceback
        from trunkplan.service.app import make_pool

        pool = make_pool(settings)
        try:
            pool.backend.start()
        except ClusterError as exc:  # (no CPUs for the actors: capacity_problem's sentence names --ray-actors)
            print(f"trunkplan serve: {exc}", file=sys.stderr)
            return _closed(store, 2)
    app = create_app(settings, store=store, seeded=True, pool=pool)
    where = f"Ray cluster {settings.ray_address}" if settings.planner == "ray" else f"{settings.pool_size} processes"
    print(f"trunkplan: serving on http://{settings.host}:{settings.port} (docs at /docs); scenes from "
          f"{settings.scenes_dir}; stored state in {store.url}; planning on {where}", file=sys.stderr)
    # X-Forwarded-For only from the proxies named (uvicorn would trust it from 127.0.0.1 by default:
    # any local caller could pick the address the back-off and the log see); a WebSocket message is
    # at most 1 MiB (the live route's own limit is lower)
    proxies = settings.forwarded_allow_ips
    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_level="warning",
                            proxy_headers=proxies is not None, forwarded_allow_ips=proxies or "", ws_max_size=1 << 20,
                            timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S)
    import contextlib

    with contextlib.suppress(KeyboardInterrupt):  # uvicorn raises a captured SIGINT again once it has shut down
        _Server(config, app).run()                # (uvicorn.run swallows it the same way)
    _exit_after_shutdown()
    return 0


#: After a stop signal, how long the service waits for a canceled execution or a stopped live
#: session to end (the trunk holding) before it closes connections [s]
MOTION_END_S = 3.0
#: After a stop signal, how long open requests (a plan being made, a client following events)
#: may take before they are cancelled [s]; motion has been stopped before this starts.
GRACEFUL_SHUTDOWN_S = 10.0


def _server_class():
    import asyncio
    import signal

    import uvicorn

    class Server(uvicorn.Server):
        """uvicorn's server, but a stop signal first stops the trunk: a running execution is
        canceled and a live session stopped (the controller holds) before connections drain, so
        a client following an execution's events cannot keep the trunk moving through a shutdown.
        A second SIGTERM ends the wait as a second Ctrl-C does."""

        def __init__(self, config, app) -> None:
            super().__init__(config)
            self.app = app

        def handle_exit(self, sig, frame) -> None:
            if not self.should_exit:
                pool = getattr(self.app.state, "pool", None)
                if pool is not None and hasattr(pool, "stopping"):
                    pool.stopping = True  # workers ended by the same signal (a process group's) are not replaced
                link = getattr(self.app.state, "link", None)
                if link is not None:
                    # not in the handler itself: it interrupts this thread anywhere, even inside an
                    # Event.set() of the same event (its lock is not reentrant); the loop runs it next
                    why = f"the service is stopping: {signal.Signals(sig).name}"
                    try:
                        asyncio.get_running_loop().call_soon_threadsafe(link.stop_motion, why)
                    except RuntimeError:  # no loop running (start-up): nothing streams yet
                        link.stopping = why
            elif sig == signal.SIGTERM:
                self.force_exit = True
            super().handle_exit(sig, frame)

        async def shutdown(self, sockets=None) -> None:
            # motion ends first (stop_motion is queued): a live client gets its final message
            # before uvicorn closes the connections (1012), an execution's follower its final event
            link = getattr(self.app.state, "link", None)
            deadline = asyncio.get_running_loop().time() + MOTION_END_S
            while link is not None and not link.motion_ended() and not self.force_exit \
                    and asyncio.get_running_loop().time() < deadline:
                await asyncio.sleep(0.02)
            await super().shutdown(sockets)

    return Server


def _Server(config, app):  # noqa: N802 (a class made on first use: uvicorn is imported only here)
    return _server_class()(config, app)


def _closed(store, code: int) -> int:
    if store is not None:
        store.close()
    return code


def _sqlite_hint(settings) -> str:
    """Where an SQLite store is (the store's own resolution of it), and whether its file or folder
    can be written (a read-only data folder said only "unable to open database file")."""
    from trunkplan.store import resolve_url
    from trunkplan.store.sql import sqlite_writable

    if settings.database_url is not None:
        return ""
    try:
        db = resolve_url(None, settings.data_dir)[0].database
    except OSError:  # (the folder cannot even be made: said by the caller's own branch)
        return ""
    return f" ({db}: the file or its folder is read-only)" if not sqlite_writable(db) else f" ({db})"


def _exit_after_shutdown() -> None:
    """End the process once uvicorn has returned: the service's own shutdown (the lifespan's) has
    closed the controller link, stopped the planning workers and closed the store by then. What is
    left is the interpreter's finalization, which took 0.7–1 s (freeing the loaded scenes and the
    native libraries' objects) after a Ctrl-C: logs and output are flushed, a Ray connection is
    closed, and the process exits 0 without it."""
    import logging
    import os

    if "ray" in sys.modules:
        ray = sys.modules["ray"]
        if ray.is_initialized():
            ray.shutdown()
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def connect_ray(address: str) -> str | None:
    """Connect this process to the Ray cluster before serving; a sentence on failure (no traceback)."""
    from trunkplan.cluster.sweep import ClusterUnreachable, connect

    try:
        connect(address, "--ray-address")
    except ClusterUnreachable as exc:
        return "--planner ray needs Ray: pip install 'trunkplan[ray]'" if "not installed" in str(exc) else str(exc)
    return None

