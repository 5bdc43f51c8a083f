"""`trunkplan serve` as a user runs it: a real uvicorn server on loopback."""

import http.client
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_serve_binds_loopback_and_answers():
    port = _free_port()
    # its own process group, stopped below as a terminal's Ctrl-C stops it: SIGINT to the whole group
    proc = subprocess.Popen([sys.executable, "-m", "trunkplan.cli", "serve", "--port", str(port), "--workers", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "TRUNKPLAN_WARM_UP": "0"})
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/v1/health", timeout=1) as r:
                    assert json.loads(r.read())["status"] == "ok"
                break
            except OSError:
                assert proc.poll() is None, proc.stderr.read()
                assert time.monotonic() < deadline, "server did not start"
                time.sleep(0.2)
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/v1/controller", timeout=5) as r:
            ctl = json.loads(r.read())
        assert ctl["embedded"] and ctl["connected"] and ctl["url"].startswith("tcp://127.0.0.1:")
        # HEAD through uvicorn: the GET's headers, no body, and the kept-alive connection still in step
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
        conn.request("HEAD", "/v1/health")
        head = conn.getresponse()
        assert head.status == 200 and head.read() == b"" and int(head.getheader("content-length")) > 0
        conn.request("GET", "/v1/health")
        assert json.loads(conn.getresponse().read())["status"] == "ok"
        conn.close()
        # bound to loopback only: the listening socket is 127.0.0.1, not 0.0.0.0
        out = subprocess.run(["ss", "-ltn"], capture_output=True, text=True).stdout if os.path.exists(
            "/usr/bin/ss") or os.path.exists("/bin/ss") else f"127.0.0.1:{port}"
        assert f"127.0.0.1:{port}" in out and f"0.0.0.0:{port}" not in out
        req = urllib.request.Request(f"http://127.0.0.1:{port}/v1/plans", json.dumps(
            {"scene": "fig1-hold-tip", "query": "hold-tip-bend-section-2", "seed": 1}).encode(),
            {"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=120) as r:  # a planning worker now waits on its pipe
            assert json.loads(r.read())["status"] == "SUCCESS"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            raise
    assert proc.returncode == 0, err
    assert "leaked" not in err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err


def test_serve_refuses_public_host_without_token():
    env = {k: v for k, v in os.environ.items() if k != "TRUNKPLAN_API_TOKEN"}
    proc = subprocess.run([sys.executable, "-m", "trunkplan.cli", "serve", "--host", "0.0.0.0"], capture_output=True,
                          text=True, timeout=60, env=env)
    assert proc.returncode == 2
    assert "TRUNKPLAN_API_TOKEN" in proc.stderr


def test_serve_without_the_controllers_robot_says_so_in_one_line(tmp_path):
    """A scenes folder without robots/ used to start, then end in a 60-line startup traceback."""
    (tmp_path / "scenes").mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("TRUNKPLAN_ROBOTS_DIR", "TRUNKPLAN_ROBOT")}
    proc = subprocess.run([sys.executable, "-m", "trunkplan.cli", "serve", "--scenes-dir", str(tmp_path / "scenes"),
                           "--data-dir", str(tmp_path / "data")], capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr == (f"trunkplan serve: TRUNKPLAN_ROBOT: no robot 'octarm-vi' in {tmp_path / 'scenes' / 'robots'}"
                           " (known: []); a scenes folder keeps its robots in robots/ (or set TRUNKPLAN_ROBOTS_DIR)\n")
    assert not (tmp_path / "data").exists()


def test_serve_names_the_option_and_says_when_the_port_is_taken():
    def serve(*args):
        env = {k: v for k, v in os.environ.items() if k != "TRUNKPLAN_API_TOKEN"}
        return subprocess.run([sys.executable, "-m", "trunkplan.cli", "serve", *args], capture_output=True, text=True,
                              timeout=60, env={**env, "TRUNKPLAN_WARM_UP": "0"})

    p = serve("--port", "70000")
    assert p.returncode == 2 and p.stderr.startswith("trunkplan serve: --port: ") and "Traceback" not in p.stderr
    for url in ("tcp://127.0.0.1", "foo://x", "tcp://127.0.0.1:99999"):
        p = serve("--controller", url)
        assert p.returncode == 2 and p.stderr.startswith("trunkplan serve: --controller: "), p.stderr
    # every setting is bounded (1000 warm workers were started on 2 cores; inf switched the kill backstop off)
    p = serve("--workers", "1000")
    assert p.returncode == 2 and p.stderr.startswith("trunkplan serve: --workers: "), p.stderr
    p = serve("--data-dir", "")  # an unset shell variable: not the working folder's database
    assert p.returncode == 2 and p.stderr == "trunkplan serve: --data-dir: expected a folder, got ''\n", p.stderr
    # a controller that may be hardware is driven only with a token, on loopback too (any process of the
    # machine reaches a loopback port); the embedded simulator needs none
    p = serve("--controller", "tcp://127.0.0.1:9")
    assert p.returncode == 2 and p.stderr == (
        "trunkplan serve: --controller: refusing to drive tcp://127.0.0.1:9, which may be hardware, without an API "
        "token: set TRUNKPLAN_API_TOKEN (without one, any process that reaches the port could move the trunk)\n"), \
        p.stderr
    with socket.socket() as free:
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    # a bad database URL names the option typed, or the variable it came from (not `database_url:`)
    p = serve("--port", str(port), "--database-url", "foo://x")
    assert p.returncode == 2 and p.stderr.startswith("trunkplan serve: --database-url: unsupported database"), p.stderr
    p = subprocess.run([sys.executable, "-m", "trunkplan.cli", "serve", "--port", str(port)], capture_output=True,
                       text=True, timeout=60, env={**os.environ, "TRUNKPLAN_DATABASE_URL": "bogus"})
    assert p.returncode == 2 and p.stderr.startswith("trunkplan serve: TRUNKPLAN_DATABASE_URL: expected"), p.stderr
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        p = serve("--port", str(port))
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip() == f"trunkplan serve: cannot listen on 127.0.0.1:{port}: Address already in use"
