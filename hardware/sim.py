"""The simulated OctArm controller as an asyncio TCP server (one client at a time).

:class:`SimulatorThread` runs one in a background thread: the embedded controller of
``trunkplan execute`` and ``serve``, the tests, and ``trunkplan controller-sim`` (its command
line is :mod:`trunkplan.cli.controller_sim`; hardware has none of its own).
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time

from trunkplan.kinematics import Robot

from .protocol import tcp_url
from .realtime import make_thread_realtime
from .simcore import SimCore

#: Unsent feedback kept for a client that stopped reading [bytes]: ~12 s at 500 Hz (175-byte frames).
_WRITE_BUFFER_LIMIT = 1 << 20
HANDSHAKE_TIMEOUT_S = 1.0  #: a client must send HELLO this soon after connecting
FRAME_TIMEOUT_S = 1.0  #: a started frame must be complete this soon (else BAD_FRAME, truncated)
IDLE_TIMEOUT_S = 10.0  #: a handshaken client sends something (a HEARTBEAT at least) this often
#: A client arriving while the slot is held waits this long for it before BUSY: the previous
#: client's close and the next one's connect can reach the event loop in either order.
BUSY_WAIT_S = 0.5


class SimulatedController:
    """asyncio server around a :class:`SimCore`.

    core : SimCore
    host, port : where to listen; port 0 picks a free one (see :attr:`port` after :meth:`start`)
    """

    def __init__(self, core: SimCore, host: str = "127.0.0.1", port: int = 9750, *,
                 handshake_timeout_s: float = HANDSHAKE_TIMEOUT_S, frame_timeout_s: float = FRAME_TIMEOUT_S,
                 idle_timeout_s: float = IDLE_TIMEOUT_S, busy_wait_s: float = BUSY_WAIT_S) -> None:
        self.core = core
        self.busy_wait_s = busy_wait_s
        self.handshake_timeout_s, self.frame_timeout_s = handshake_timeout_s, frame_timeout_s
        self.idle_timeout_s = idle_timeout_s
        self.host, self.port = host, port
        self._server: asyncio.Server | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._ticker: asyncio.TimerHandle | None = None  # the next tick
        self._next_t = 0.0
        self._clients: set[asyncio.Task] = set()
        self._writers: set[asyncio.StreamWriter] = set()
        self._slot_free: asyncio.Event | None = None  # set while no client holds the slot

    async def start(self) -> None:
        self._slot_free = asyncio.Event()
        self._slot_free.set()
        self._server = await asyncio.start_server(self._client, self.host, self.port)
        self.port = self._server.sockets[0].getsockname()[1]
        loop = asyncio.get_running_loop()
        self._next_t = loop.time()
        self._ticker = loop.call_soon(self._tick, loop)

    async def stop(self) -> None:
        if self._ticker is not None:
            self._ticker.cancel()
        # Closing the transports ends each session's read loop; cancelling the tasks instead
        # makes asyncio's stream callback log the CancelledError.
        for writer in list(self._writers):
            writer.transport.abort()
        if self._clients:
            await asyncio.wait(list(self._clients), timeout=2.0)
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()

    def _tick(self, loop: asyncio.AbstractEventLoop) -> None:
        """One control period, then the next one scheduled: deadlines on a fixed grid so the control rate
        does not drift with processing time. A loop callback rescheduling itself (``call_at``), not a task
        awaiting ``asyncio.sleep``: no future and no task step a tick (measured ~40 % less of the loop's own
        CPU at 500 Hz)."""
        writer = self._writer
        for data in self.core.tick(time.monotonic()):
            if writer is not None and not writer.is_closing():
                writer.write(data)
        if writer is not None and writer.transport.get_write_buffer_size() > _WRITE_BUFFER_LIMIT:
            writer.transport.abort()  # the client stopped reading: drop it (the session then holds)
        self._next_t += 1.0 / self.core.rate_hz
        now = loop.time()
        if self._next_t < now:  # fell behind (machine busy): skip ticks rather than burst
            self._next_t = now
        self._ticker = loop.call_at(self._next_t, self._tick, loop)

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
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._slot_free.wait(), self.busy_wait_s)
        if self._writer is not None:  # still held (or taken by another waiter first)
            writer.write(self.core.busy_reply())
            await self._shut(writer)
            return
        self._writer = writer
        self._slot_free.clear()
        self.core.connect()
        connected_at, partial_since = time.monotonic(), None
        try:
            while True:
                # the one client slot is not held by a silent client: HELLO within the handshake
                # timeout of the connect, a started frame finished within the frame timeout of its
                # start (deadlines: a client dribbling a byte at a time does not restart them), some
                # bytes (a HEARTBEAT at least) within the idle timeout
                now = time.monotonic()
                if not self.core.handshaken:
                    wait = connected_at + self.handshake_timeout_s - now
                elif self.core.partial_frame:
                    wait = partial_since + self.frame_timeout_s - now
                else:
                    wait = self.idle_timeout_s
                try:
                    if wait <= 0:
                        raise TimeoutError
                    data = await asyncio.wait_for(reader.read(65536), wait)
                except TimeoutError:
                    for r in self.core.end_of_stream():  # a partial frame: BAD_FRAME
                        writer.write(r)
                    if not self.core.handshaken:
                        writer.write(self.core.timeout_reply(f"no HELLO within {self.handshake_timeout_s:g} s"))
                    break
                if not data:
                    for r in self.core.end_of_stream():
                        writer.write(r)
                    break
                read_at, frames = time.monotonic(), self.core.frames_received
                replies, close = self.core.receive(data, read_at)
                if not self.core.partial_frame:
                    partial_since = None
                elif partial_since is None or self.core.frames_received != frames:  # a new frame started here
                    partial_since = read_at
                for r in replies:
                    writer.write(r)
                if close:
                    break
        except (ConnectionError, OSError):  # reset: what was read of a frame is still a truncated frame
            self.core.end_of_stream()
        finally:
            self._writer = None
            self._slot_free.set()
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
        self.realtime = False

    @property
    def url(self) -> str:
        return tcp_url(self.server.host, self.server.port)

    def start(self) -> SimulatorThread:
        """Listen (OSError when the address is taken) and tick; :attr:`realtime` says whether SCHED_FIFO took."""
        self._thread.start()

        async def start() -> None:
            self.realtime = make_thread_realtime(self.realtime_priority)
            await self.server.start()

        asyncio.run_coroutine_threadsafe(start(), self._loop).result(timeout=5)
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


#: Seconds a simulator process gets to start listening, and to exit when stopped [s].
PROCESS_START_S = 30.0
PROCESS_STOP_S = 5.0


class SimulatorProcess:
    """A :class:`SimulatorThread` in a process of its own (``trunkplan serve``'s embedded
    controller): its 500 Hz loop then neither takes the service's GIL nor preempts its requests,
    as a real controller would not. Same ``url``, ``start``, ``stop`` as :class:`SimulatorThread`.

    The process is a fresh interpreter (multiprocessing's ``spawn``: safe from a threaded
    parent), gets the robot pickled, and dies with its parent (``PR_SET_PDEATHSIG``) or when
    the pipe to it closes; :attr:`alive` says whether it still runs.
    """

    def __init__(self, robot: Robot, start=None, *, host: str = "127.0.0.1", port: int = 0,
                 realtime_priority: int | None = None, **core_options) -> None:
        self._args = (robot, start, host, port, realtime_priority, core_options)
        self._proc = None
        self._conn = None
        self._url = ""
        self.realtime = False

    @property
    def url(self) -> str:
        return self._url

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def start(self) -> SimulatorProcess:
        """Start the process and wait until it listens (OSError when it cannot, RuntimeError when it
        died or did not answer within :data:`PROCESS_START_S`)."""
        import multiprocessing
        import os

        ctx = multiprocessing.get_context("spawn")
        mine, theirs = ctx.Pipe()
        self._proc = ctx.Process(target=_simulator_main, args=(os.getpid(), theirs, *self._args),
                                 name="controller-sim", daemon=True)
        self._proc.start()
        theirs.close()
        self._conn = mine
        try:
            if not mine.poll(PROCESS_START_S):
                raise RuntimeError(f"the simulated controller's process did not start within {PROCESS_START_S:.0f} s")
            kind, value, realtime = mine.recv()
        except (EOFError, OSError) as exc:
            self.stop()
            raise RuntimeError("the simulated controller's process ended while starting") from exc
        except RuntimeError:
            self.stop()
            raise
        if kind == "error":
            self.stop()
            raise OSError(value)
        self._url, self.realtime = value, realtime
        return self

    def stop(self) -> None:
        """Ask the process to stop (closing the pipe), then kill it if it has not exited in time."""
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.close()
            self._conn = None
        if self._proc is not None:
            self._proc.join(PROCESS_STOP_S)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(PROCESS_STOP_S)
            self._proc = None

    def __enter__(self) -> SimulatorProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def _simulator_main(parent: int, conn, robot, start, host, port, realtime_priority, core_options) -> None:
    """The simulator process: listen, say where, serve until the pipe closes (or the parent dies)."""
    import signal

    from trunkplan.lifetime import die_with_parent

    die_with_parent(parent)
    # A terminal's Ctrl+C, and a SIGTERM sent to the process group (systemd, `timeout`), are the
    # service's to handle: it stops the trunk first, then this process (which dies with it anyway).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        sim = SimulatorThread(robot, start, host=host, port=port, realtime_priority=realtime_priority,
                              **core_options).start()
    except OSError as exc:
        conn.send(("error", f"the simulated controller cannot listen on {host}:{port}: {exc.strerror or exc}", False))
        return
    try:
        conn.send(("url", sim.url, sim.realtime))
        with contextlib.suppress(EOFError, OSError):
            conn.recv()  # blocks until the service stops us (or exits: the pipe closes)
    finally:
        sim.stop()
