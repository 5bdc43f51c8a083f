"""The simulated OctArm controller as an asyncio TCP server (one client at a time).

Run it on its own with ``trunkplan controller-sim`` or ``python -m hardware.sim --robot FILE``;
:class:`SimulatorThread` runs one in a background thread (the embedded controller of
``trunkplan execute`` and the tests).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
import threading
import time

import numpy as np
from trunkplan import locations
from trunkplan.kinematics import Robot

from .cliargs import add_sim_arguments
from .realtime import make_thread_realtime
from .simcore import SimCore

#: Unsent feedback kept for a client that stopped reading [bytes]: ~12 s at 500 Hz (175-byte frames).
_WRITE_BUFFER_LIMIT = 1 << 20


class SimulatedController:
    """asyncio server around a :class:`SimCore`.

    core : SimCore
    host, port : where to listen; port 0 picks a free one (see :attr:`port` after :meth:`start`)
    """

    def __init__(self, core: SimCore, host: str = "127.0.0.1", port: int = 9750) -> None:
        self.core = core
        self.host, self.port = host, port
        self._server: asyncio.Server | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._ticker: asyncio.Task | None = None
        self._clients: set[asyncio.Task] = set()
        self._writers: set[asyncio.StreamWriter] = set()

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._client, self.host, self.port)
        self.port = self._server.sockets[0].getsockname()[1]
        self._ticker = asyncio.get_running_loop().create_task(self._tick_loop())

    async def stop(self) -> None:
        if self._ticker is not None:
            self._ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._ticker
        # Closing the transports ends each session's read loop; cancelling the tasks instead
        # makes asyncio's stream callback log the CancelledError.
        for writer in list(self._writers):
            writer.transport.abort()
        if self._clients:
            await asyncio.wait(list(self._clients), timeout=2.0)
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()

    async def _tick_loop(self) -> None:
        # Deadlines on a fixed grid so the control rate does not drift with processing time.
        loop = asyncio.get_running_loop()
        period = 1.0 / self.core.rate_hz
        next_t = loop.time()
        while True:
            writer = self._writer
            for data in self.core.tick(time.monotonic()):
                if writer is not None and not writer.is_closing():
                    writer.write(data)
            if writer is not None and writer.transport.get_write_buffer_size() > _WRITE_BUFFER_LIMIT:
                writer.transport.abort()  # the client stopped reading: drop it (the session then holds)
            next_t += period
            now = loop.time()
            if next_t < now:  # fell behind (machine busy): skip ticks rather than burst
                next_t = now
            await asyncio.sleep(next_t - now)

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        self._clients.add(task)
        self._writers.add(writer)
        try:
            await self._session(reader, writer)
        finally:
            self._clients.discard(task)
            self._writers.discard(writer)

    async def _session(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        sock = writer.get_extra_info("socket")
        if sock is not None:
            import socket

            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if self._writer is not None:
            writer.write(self.core.busy_reply())
            await self._shut(writer)
            return
        self._writer = writer
        self.core.connect()
        try:
            while True:
                data = await reader.read(65536)
                if not data:
                    self.core.end_of_stream()
                    break
                replies, close = self.core.receive(data, time.monotonic())
                for r in replies:
                    writer.write(r)
                if close:
                    break
        except (ConnectionError, OSError):  # reset: what was read of a frame is still a truncated frame
            self.core.end_of_stream()
        finally:
            self._writer = None
            self.core.disconnect()
            await self._shut(writer)

    @staticmethod
    async def _shut(writer: asyncio.StreamWriter) -> None:
        with contextlib.suppress(ConnectionError, OSError):
            await writer.drain()
        writer.close()
        with contextlib.suppress(ConnectionError, OSError):
            await writer.wait_closed()


class SimulatorThread:
    """A :class:`SimulatedController` on its own event loop in a daemon thread.

    Same parameters as :class:`SimCore`, plus host and port (default 0: a free port) and
    ``realtime_priority``: run the simulator's thread under SCHED_FIFO where allowed, as a real
    controller's loop would be, so a busy machine does not make it look stalled.
    """

    def __init__(self, robot: Robot, start=None, *, host: str = "127.0.0.1", port: int = 0,
                 realtime_priority: int | None = None, **core_options) -> None:
        self.core = SimCore(robot, start, **core_options)
        self.realtime_priority = realtime_priority
        self.server = SimulatedController(self.core, host, port)
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="controller-sim", daemon=True)
        self._stopped = False

    @property
    def url(self) -> str:
        return f"tcp://{self.server.host}:{self.server.port}"

    def start(self) -> SimulatorThread:
        self._thread.start()
        self._loop.call_soon_threadsafe(make_thread_realtime, self.realtime_priority)
        asyncio.run_coroutine_threadsafe(self.server.start(), self._loop).result(timeout=5)
        return self

    def stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        if self._thread.is_alive():
            asyncio.run_coroutine_threadsafe(self.server.stop(), self._loop).result(timeout=5)
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=5)
        self._loop.close()

    def stop_reading(self) -> None:
        """Fault injection: the controller stops reading its client (it still ticks and sends)."""
        def pause() -> None:
            for writer in self.server._writers:
                writer.transport.pause_reading()

        self._loop.call_soon_threadsafe(pause)

    def __enter__(self) -> SimulatorThread:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


# --- command line (also ``trunkplan controller-sim``) ---------------------------------------------
def start_from_args(args: argparse.Namespace) -> np.ndarray | None:
    """The initial posture the options ask for; InputError names the option or file."""
    if args.start:
        from trunkplan.formats import parse_json, posture_from_json

        return posture_from_json(parse_json(args.start, "--start"), "--start")
    if args.start_plan:
        from trunkplan.formats import load_plan

        from .trajectory import trajectory_from_plan

        return trajectory_from_plan(load_plan(args.start_plan), args.start_plan).sections[0]
    return None


async def _serve(core: SimCore, host: str, port: int, realtime_priority: int | None = None) -> None:
    if realtime_priority is not None and not make_thread_realtime(realtime_priority):
        print("controller-sim: SCHED_FIFO not allowed here; running at normal priority", file=sys.stderr)
    server = SimulatedController(core, host, port)
    await server.start()
    # One line on stdout so scripts (and tests) learn the port when they asked for 0.
    print(f"controller-sim: robot {core.robot.name} listening on tcp://{server.host}:{server.port}", flush=True)
    try:
        await asyncio.Event().wait()
    finally:
        await server.stop()


def run(args: argparse.Namespace) -> int:
    """``trunkplan controller-sim``: bad input raises :class:`trunkplan.formats.InputError` (the CLI prints it)."""
    from trunkplan.formats import InputError, load_robot

    robot = load_robot(args.robot or locations.robots_dir() / "octarm-vi.yaml")
    start = start_from_args(args)
    if start is not None and start.shape[0] != robot.n:
        raise InputError("--start-plan" if args.start_plan else "--start", None,
                         f"expected {robot.n} sections (robot {robot.name!r} has {robot.n}), got {start.shape[0]}")
    try:
        core = SimCore(robot, start, rate_hz=args.rate_hz, watchdog_s=args.watchdog_ms / 1e3, tau=args.tau)
    except ValueError as exc:  # LimitViolation of the start posture, or a robot without actuators
        raise InputError("--start" if start is not None else "--robot", None, str(exc)) from None
    try:
        asyncio.run(_serve(core, args.host, args.port, args.realtime_priority))
    except OSError as exc:
        print(f"trunkplan controller-sim: cannot listen on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        pass
    return 0


def main(argv: list[str] | None = None) -> int:
    from trunkplan.formats import InputError

    parser = argparse.ArgumentParser(prog="python -m hardware.sim", description="simulated OctArm controller")
    add_sim_arguments(parser)
    try:
        return run(parser.parse_args(argv))
    except InputError as exc:
        print(f"controller-sim: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
