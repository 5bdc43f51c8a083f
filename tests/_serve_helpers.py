"""Real `trunkplan serve` processes for the store tests: start, wait for health, stop or kill -9."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Serve:
    def __init__(self, *args: str, env: dict | None = None, port: int | None = None):
        self.port = port or free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.args = ["serve", "--port", str(self.port), "--workers", "1", *args]
        self.env = {**os.environ}
        self.env.pop("TRUNKPLAN_API_TOKEN", None)  # only a token the test gives
        self.env.update(env or {})
        self.token = self.env.get("TRUNKPLAN_API_TOKEN")  # sent with every request
        self.proc: subprocess.Popen | None = None
        self.err = ""

    def start(self, timeout: float = 90.0, new_session: bool = False) -> Serve:
        """``new_session``: serve leads a process group of its own (its workers' too), which a test
        can signal as systemd or ``timeout`` would."""
        self.proc = subprocess.Popen([sys.executable, "-m", "trunkplan.cli", *self.args], env=self.env,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                     start_new_session=new_session)
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.get("/v1/health")
                return self
            except OSError:
                if self.proc.poll() is not None:
                    raise AssertionError(f"serve exited {self.proc.returncode}: {self.proc.stderr.read()}") from None
                if time.monotonic() > deadline:
                    raise AssertionError("serve did not start") from None
                time.sleep(0.2)

    def request(self, method: str, path: str, body=None, timeout: float = 60.0) -> tuple[int, dict | str]:
        data = None if body is None else json.dumps(body).encode()
        headers = {"Content-Type": "application/json"} if data else {}
        if self.token is not None:
            headers["Authorization"] = f"Bearer {self.token}"
        req = urllib.request.Request(self.base + path, data=data, method=method, headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=timeout) as r:
                status, text, ctype = r.status, r.read().decode(), r.headers.get("content-type", "")
        except urllib.error.HTTPError as e:
            status, text, ctype = e.code, e.read().decode(), e.headers.get("content-type", "")
        return status, (json.loads(text) if "json" in ctype and "ndjson" not in ctype else text)

    def get(self, path: str, **kw):
        status, body = self.request("GET", path, **kw)
        if status >= 500:
            raise AssertionError(f"GET {path}: {status} {body}")
        return status, body

    def stop(self) -> str:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                _, self.err = self.proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                _, self.err = self.proc.communicate()
        return self.err

    def __enter__(self) -> Serve:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def kill9(self) -> float:
        """SIGKILL now; returns the wall-clock time it was sent."""
        t = time.time()
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)
        self.proc.stderr.close()
        return t


@contextlib.contextmanager
def controller_sim_process():
    """``trunkplan controller-sim`` in a process of its own (as hardware would be): its URL once it
    listens; ended on the way out."""
    port = free_port()
    sim = subprocess.Popen([sys.executable, "-m", "trunkplan.cli", "controller-sim", "--port", str(port)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = sim.stdout.readline()  # it prints its URL once it listens
        assert line.strip().endswith(f"tcp://127.0.0.1:{port}"), (line, sim.poll())
        yield f"tcp://127.0.0.1:{port}"
    finally:
        sim.terminate()
        sim.communicate(timeout=20)


def wait_status(serve: Serve, eid: str, statuses, timeout: float = 30.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        _, ex = serve.get(f"/v1/executions/{eid}")
        if ex["status"] in statuses:
            return ex
        assert time.monotonic() < deadline, f"execution stayed {ex['status']}"
        time.sleep(0.05)


def ndjson(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.strip()]
