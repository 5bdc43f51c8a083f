"""The embedded simulated controller in a process of its own (`serve`'s default): it serves like
the thread, runs outside the caller's process, dies with its parent, and `serve` restarts it."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from tests._serve_helpers import Serve
from trunkplan import locations
from trunkplan.formats import load_robot
from trunkplan.hardware.controller import controller_from_url
from trunkplan.hardware.sim import SimulatorProcess

ROBOT = load_robot(locations.robots_dir() / "octarm-vi.yaml")


def _port(url: str) -> int:
    return int(url.rsplit(":", 1)[1])


def _listener_pid(port: int) -> int | None:
    """The pid of the process with a socket listening on 127.0.0.1:port (from /proc), or None."""
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            for line in f.readlines()[1:]:
                cols = line.split()
                if int(cols[1].rsplit(":", 1)[1], 16) == port and cols[3] == "0A":  # LISTEN
                    inodes.add(f"socket:[{cols[9]}]")
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                if os.readlink(f"/proc/{pid}/fd/{fd}") in inodes:
                    return int(pid)
        except OSError:
            continue
    return None


def _refused(port: int, within: float = 10.0) -> bool:
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
        except OSError:
            return True
        time.sleep(0.1)
    return False


def test_simulator_process_serves_feedback_from_another_process_and_stops():
    with SimulatorProcess(ROBOT) as sim:
        pid = _listener_pid(_port(sim.url))
        assert pid is not None and pid != os.getpid() and sim.alive
        c = controller_from_url(sim.url, ROBOT).open()
        try:
            assert c.wait_feedback(0.0, timeout=5.0) is not None
        finally:
            c.close()
    assert not sim.alive and _refused(_port(sim.url))


def test_simulator_process_dies_with_a_killed_parent(tmp_path: Path):
    script = textwrap.dedent("""
        import sys, time
        from trunkplan import locations
        from trunkplan.formats import load_robot
        from trunkplan.hardware.sim import SimulatorProcess
        sim = SimulatorProcess(load_robot(locations.robots_dir() / "octarm-vi.yaml")).start()
        print(sim.url, flush=True)
        time.sleep(120)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        url = parent.stdout.readline().strip()
        port = _port(url)
        child = _listener_pid(port)
        assert child is not None and child != parent.pid
    finally:
        parent.kill()
        parent.wait(10)
    assert _refused(port), "the simulator outlived its SIGKILLed parent"
    assert _listener_pid(port) is None


@pytest.mark.timeout(180)
def test_serve_runs_the_simulator_in_its_own_process_and_restarts_it(tmp_path: Path):
    serve = Serve("--data-dir", str(tmp_path), env={"TRUNKPLAN_WARM_UP": "0"}).start()
    try:
        status, body = serve.request("GET", "/v1/controller")
        assert status == 200 and body["embedded"] and body["connected"], body
        port = _port(body["url"])
        sim = _listener_pid(port)
        assert sim is not None and sim != serve.proc.pid
        os.kill(sim, signal.SIGKILL)  # the controller "crashes": the link starts another one
        deadline = time.monotonic() + 30
        while True:
            status, body = serve.request("GET", "/v1/controller")
            if body["connected"] and body["url"] and _port(body["url"]) != port:
                break
            assert time.monotonic() < deadline, f"no new simulator: {body}"
            time.sleep(0.2)
        new = _listener_pid(_port(body["url"]))
        assert new not in (None, sim, serve.proc.pid)
    finally:
        serve.proc.kill()
        serve.proc.wait(10)
    assert _refused(_port(body["url"])), "the simulator outlived the killed serve"
