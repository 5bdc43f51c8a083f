"""TCP backend: ``tcp://HOST:PORT``, a blocking socket and one receiving thread."""

from __future__ import annotations

import contextlib
import socket
import threading

from trunkplan.kinematics import Robot

from .controller import Controller
from .errors import ConnectionLost, ProtocolError
from .protocol import tcp_url
from .tolerances import IDLE_READ


class TcpController(Controller):
    """A controller over TCP.

    host, port : where the controller listens
    send_timeout : float — a send blocked this long (controller not reading) breaks the link [s]
    """

    scheme = "tcp"

    def __init__(self, robot: Robot, host: str, port: int, *, send_timeout: float = 0.02, **kw) -> None:
        super().__init__(robot, **kw)
        self.host, self.port = host, int(port)
        self.send_timeout = send_timeout
        self._sock: socket.socket | None = None
        self._reader: threading.Thread | None = None

    @staticmethod
    def address(rest: str) -> tuple[str, int]:
        """``(host, port)`` of the part of a URL after ``tcp://``; ValueError naming ``controller``."""
        host, sep, port = rest.rpartition(":")
        bracketed = host.startswith("[") or host.endswith("]")
        if (not sep or not port.isdigit() or not host or not 1 <= int(port) <= 65535
                or (bracketed and not (host.startswith("[") and host.endswith("]") and len(host) > 2))
                or (not bracketed and ":" in host)):  # an IPv6 address goes in brackets: tcp://[::1]:9750
            raise ValueError(f"controller: expected tcp://HOST:PORT (port 1..65535; an IPv6 address in brackets, "
                             f"tcp://[::1]:9750), got tcp://{rest[:80]}")
        return (host[1:-1] if bracketed else host), int(port)

    @classmethod
    def from_url(cls, rest: str, robot: Robot, **kw) -> TcpController:
        return cls(robot, *cls.address(rest), **kw)

    @property
    def url(self) -> str:
        return tcp_url(self.host, self.port)

    def _open(self) -> None:
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
        except OSError as exc:
            raise ConnectionLost(f"controller {self.url}: cannot connect: {exc}") from exc
        # Setpoints are small and latency matters more than packet count.
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(self.send_timeout)
        self._sock = sock
        self._reader = threading.Thread(target=self._read_loop, name=f"tcp-reader-{self.port}", daemon=True)
        self._reader.start()

    def _read_loop(self) -> None:
        sock = self._sock
        while not self._closed:
            try:
                data = sock.recv(65536)
            except TimeoutError:
                continue
            except OSError as exc:
                self._link_down(f"connection lost: {exc}")
                return
            if not data:
                try:
                    self._decoder.close()
                    self._link_down("connection closed by the controller")
                except ProtocolError as exc:
                    self._link_down(f"connection closed by the controller mid-frame: {exc}")
                return
            self._deliver(data)
            if self._lost is not None:
                return
            self._wake.clear()
            if self.idle_reads():  # idle: let a few frames gather (a command or a waiter wakes it at once)
                self._wake.wait(IDLE_READ)

    def receiver_threads(self) -> list[int]:
        return [self._reader.native_id] if self._reader is not None and self._reader.native_id else []

    def _send(self, data: bytes) -> None:
        if self._sock is None:
            raise OSError("not connected")
        # A timeout mid-frame leaves the stream unframed: the link is then unusable (OSError subclass).
        self._sock.sendall(data)

    def _close(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.shutdown(socket.SHUT_RDWR)
            self._sock.close()
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(timeout=1.0)
