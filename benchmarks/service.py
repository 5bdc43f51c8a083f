"""HTTP service latency and throughput on loopback, measured by wrk in its own process.

Side by side in one run against one server process: the trivial ``GET /v1/health`` route
(the baseline: what FastAPI itself costs on this machine) and ``POST /v1/kinematics/endpoints``
at 1 and 32 concurrent connections; then ``POST /v1/plans`` with 1 and 2 planning workers
(throughput should scale until the cores are busy) and an overload run far beyond the pool's
capacity, which must answer 503 quickly instead of queueing without bound. The servers run with the
per-client rate limit of ``POST /v1/plans`` raised (wrk is one client; 429s are not plans).

``/v1/kinematics/endpoints`` against a trivial FastAPI app (one echo route with a pydantic body,
:mod:`benchmarks._trivial_app`), each run paired with a run of the trivial app just before it, for
three ways of serving: as ``trunkplan serve`` starts (the embedded simulated controller streams
500 Hz feedback inside the service process), with the controller in its own process
(``trunkplan controller-sim``, as with hardware: the service still receives and decodes the
feedback) and with no controller connected (a controller URL nobody answers: executions 503,
planning and kinematics as usual).
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

from trunkplan.benchmarks.common import Report, make_progress, parser

ENDPOINTS_BODY = {"tip": [0.1, 0.05, 0.8], "links": [0.36, 0.31, 0.27], "r1": 0.626, "theta1": -3.0, "theta2": -3.0}
PLAN_BODY = {"scene": "fig1-hold-tip", "mode": "posture", "goal": {"tip": [0.12, 0.0, 1.0], "tolerance": 0.002},
             "time_limit": 0.5, "seed": 1}

LUA = r"""
wrk.method = "{method}"
wrk.body = {body}
wrk.headers["Content-Type"] = "application/json"
local counts = {{}}
response = function(status, headers, body)
  counts[status] = (counts[status] or 0) + 1
end
done = function(summary, latency, requests)
  local e = summary.errors
  io.write(string.format('@@{{"requests":%d,"duration_us":%d,"socket_errors":%d,"non2xx":%d,' ..
    '"p50_us":%d,"p90_us":%d,"p99_us":%d,"max_us":%d}}\n', summary.requests, summary.duration,
    e.connect + e.read + e.write + e.timeout, e.status, latency:percentile(50), latency:percentile(90),
    latency:percentile(99), latency.max))
end
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``trunkplan serve`` in a subprocess on a free loopback port."""

    def __init__(self, workers: int, queue: int = 8, controller: str | None = None):
        self.port = _free_port()
        # wrk is one client: the per-client rate limit of POST /v1/plans (5/s) would answer 429 instead of planning
        env = {**os.environ, "TRUNKPLAN_POOL_SIZE": str(workers), "TRUNKPLAN_QUEUE_SIZE": str(queue),
               "TRUNKPLAN_PLAN_RATE_PER_S": "100000", "TRUNKPLAN_PLAN_BURST": "100000"}
        if controller is not None:  # (serve drives a controller that may be hardware only with a token)
            env["TRUNKPLAN_CONTROLLER"] = controller
            env.setdefault("TRUNKPLAN_API_TOKEN", "bench-" + secrets.token_hex(16))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "trunkplan.cli", "serve", "--port", str(self.port)], env=env,
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )
        self.url = f"http://127.0.0.1:{self.port}"
        deadline = time.monotonic() + 300  # the workers' warm-up takes seconds, minutes on a loaded machine
        while time.monotonic() < deadline:
            try:
                # ready: every planning worker warm (before, plans would queue behind the warm-up)
                urllib.request.urlopen(self.url + "/v1/health/ready", timeout=1).read()
                return
            except OSError:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"server exited: {self.proc.stderr.read()}") from None
                time.sleep(0.2)
        raise RuntimeError("server was not ready within 300 s")

    def post(self, path: str, body: dict) -> tuple[int, dict]:
        req = urllib.request.Request(self.url + path, json.dumps(body).encode(), {"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=60) as r:
                return r.status, json.loads(r.read())
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read() or b"{}")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far, from /proc [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def wrk_cpu(server: Server, path: str, body: dict | None, connections: int, seconds: float, threads: int) -> dict:
    """:func:`wrk`, plus the server process's CPU time a request (robust to other load on the machine)."""
    c0 = cpu_seconds(server.proc.pid)
    r = wrk(server.url, path, body, connections, seconds, threads=threads)
    r["server_cpu_us_per_request"] = (cpu_seconds(server.proc.pid) - c0) / max(r["requests"], 1) * 1e6
    return r


class TrivialServer(Server):
    """The baseline: :mod:`benchmarks._trivial_app` under uvicorn, the same way ``trunkplan serve`` runs."""

    def __init__(self):
        self.port = _free_port()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "trunkplan.benchmarks._trivial_app:app", "--port", str(self.port),
             "--log-level", "warning"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.url = f"http://127.0.0.1:{self.port}"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                self.post("/echo", ENDPOINTS_BODY)
                return
            except OSError:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"baseline server exited: {self.proc.stderr.read()}") from None
                time.sleep(0.2)
        raise RuntimeError("baseline server did not start within 60 s")


class ControllerProcess:
    """``trunkplan controller-sim`` in its own process on a free loopback port (as a controller on its own
    hardware would be), listening once its port accepts connections."""

    def __init__(self):
        self.port = _free_port()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "trunkplan.cli", "controller-sim", "--port", str(self.port)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.url = f"tcp://127.0.0.1:{self.port}"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=1).close()
                return
            except OSError:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"controller-sim exited: {self.proc.stderr.read()}") from None
                time.sleep(0.2)
        raise RuntimeError("controller-sim did not listen within 60 s")

    def stop(self) -> None:
        Server.stop(self)


def paired(trivial: Server, server: Server, secs: float, pairs: int) -> tuple[dict, dict, float]:
    """``pairs`` runs of the endpoints route at 32 clients, each right after a run of the trivial route (the
    machine's load drifts between runs): the last pair's rows and the median ratio of throughputs."""
    ratios = []
    for _ in range(pairs):
        t = wrk_cpu(trivial, "/echo", ENDPOINTS_BODY, 32, secs, threads=2)
        e = wrk_cpu(server, "/v1/kinematics/endpoints", ENDPOINTS_BODY, 32, secs, threads=2)
        ratios.append(e["rps"] / t["rps"])
    ratios.sort()
    mid = len(ratios) // 2
    return t, e, ratios[mid] if len(ratios) % 2 else (ratios[mid - 1] + ratios[mid]) / 2


def idle_share(server: Server, secs: float) -> float:
    """The share of a core the service process uses while nothing asks it anything."""
    c0 = cpu_seconds(server.proc.pid)
    time.sleep(secs)
    return (cpu_seconds(server.proc.pid) - c0) / secs


def wrk(url: str, path: str, body: dict | None, connections: int, seconds: float, threads: int = 1) -> dict:
    with tempfile.NamedTemporaryFile("w", suffix=".lua", delete=False) as fh:
        fh.write(LUA.format(method="POST" if body is not None else "GET",
                            body=json.dumps(json.dumps(body)) if body is not None else "nil"))
        script = fh.name
    try:
        out = subprocess.run(
            ["wrk", "-t", str(min(threads, connections)), "-c", str(connections), "-d", f"{max(1, round(seconds))}s",
             "--timeout", "30s", "-s", script, url + path],
            capture_output=True, text=True, timeout=seconds + 60, check=True,
        ).stdout
    finally:
        Path(script).unlink(missing_ok=True)
    line = next(x for x in out.splitlines() if x.startswith("@@"))
    r = json.loads(line[2:])
    secs = r["duration_us"] / 1e6
    return {"requests": r["requests"], "rps": r["requests"] / secs, "p50_ms": r["p50_us"] / 1e3,
            "p90_ms": r["p90_us"] / 1e3, "p99_ms": r["p99_us"] / 1e3, "max_ms": r["max_us"] / 1e3,
            "non2xx": r["non2xx"], "socket_errors": r["socket_errors"]}


def main(argv=None) -> int:
    args = parser("service", __doc__.splitlines()[0]).parse_args(argv)
    if shutil.which("wrk") is None:
        print("trunkplan bench service: needs wrk (Debian: apt-get install wrk)", file=sys.stderr)
        return 2
    secs = 2.0 if args.quick else 8.0
    pairs = 1 if args.quick else 3
    report = Report("service", meta={"load_generator": "wrk (separate process)", "seconds_per_run": secs,
                                     "pairs_per_comparison": pairs, "load_average_start": os.getloadavg()})
    vs: dict[str, tuple[dict, dict, float, float]] = {}  # serving -> (trivial row, endpoints row, ratio, idle share)

    def compare(key: str, label: str, server: Server) -> None:
        idle = idle_share(server, min(secs, 4.0))
        t, e, ratio = paired(trivial, server, secs, pairs)
        vs[key] = (t, e, ratio, idle)
        report.row(case=f"POST /echo, trivial FastAPI app (baseline of {label})", clients=32, workers=0, **t)
        report.row(case=f"POST /v1/kinematics/endpoints, {label}", clients=32, workers=1, ratio_to_trivial=ratio,
                   idle_cpu_share=idle, **e)

    with make_progress() as prog:
        task = prog.add_task("service benchmark", total=12)
        trivial = TrivialServer()
        try:
            server = Server(workers=1)
            try:
                report.meta["idle_server_cpu_share"] = idle_share(server, secs)
                report.row(case="idle service process (embedded simulator's feedback)", clients=0, workers=1,
                           cpu_share=report.meta["idle_server_cpu_share"])
                for conns in (1, 32):
                    for label, path, body in (("GET /v1/health (baseline)", "/v1/health", None),
                                              ("POST /v1/kinematics/endpoints", "/v1/kinematics/endpoints",
                                               ENDPOINTS_BODY)):
                        r = wrk_cpu(server, path, body, conns, secs, threads=2 if conns > 1 else 1)
                        report.row(case=label, clients=conns, workers=1, **r)
                        prog.advance(task)
                compare("embedded", "serve as started (embedded simulated controller, its own process)", server)
                prog.advance(task)
                status, first = server.post("/v1/plans", PLAN_BODY)
                report.meta["plan_check"] = {"status_code": status,
                                             "status": first.get("status") or first.get("code")}
                plan_rows = {}
                r = wrk(server.url, "/v1/plans", PLAN_BODY, 1, secs)
                plan_rows[1] = r
                report.row(case="POST /v1/plans (posture)", clients=1, workers=1, **r)
                prog.advance(task)
            finally:
                server.stop()
            ctl = ControllerProcess()
            try:
                server = Server(workers=1, controller=ctl.url)
                try:
                    compare("external", "controller in its own process (controller-sim)", server)
                    prog.advance(task)
                finally:
                    server.stop()
            finally:
                ctl.stop()
            server = Server(workers=1, controller=f"tcp://127.0.0.1:{_free_port()}")  # nobody listens there
            try:
                compare("none", "no controller connected", server)
                prog.advance(task)
            finally:
                server.stop()
        finally:
            trivial.stop()
        server = Server(workers=2)
        try:
            server.post("/v1/plans", PLAN_BODY)
            r = wrk(server.url, "/v1/plans", PLAN_BODY, 2, secs, threads=2)
            plan_rows[2] = r
            report.row(case="POST /v1/plans (posture)", clients=2, workers=2, **r)
            prog.advance(task)
        finally:
            server.stop()
        server = Server(workers=1, queue=1)
        try:
            server.post("/v1/plans", PLAN_BODY)
            r = wrk(server.url, "/v1/plans", PLAN_BODY, 32, secs, threads=2)
            report.row(case="POST /v1/plans overload (capacity 2)", clients=32, workers=1, **r)
            overload = r
            prog.advance(task)
        finally:
            server.stop()

    one = next(x for x in report.rows if x["case"].startswith("POST /v1/kin") and x["clients"] == 1)
    many = next(x for x in report.rows if x["case"].startswith("POST /v1/kin") and x["clients"] == 32)
    base = next(x for x in report.rows if x["case"].startswith("GET") and x["clients"] == 32)
    report.row(case="ratio endpoints / health throughput (32 clients)", ratio=many["rps"] / base["rps"])
    labels = {"embedded": "serve as started (embedded simulated controller, its own process)",
              "external": "controller in its own process", "none": "no controller connected"}
    for key, label in labels.items():
        t, e, ratio, idle = vs[key]
        cpu_ratio = t["server_cpu_us_per_request"] / e["server_cpu_us_per_request"]
        report.row(case=f"ratio trivial / endpoints server CPU a request (32 clients; {label})", ratio=cpu_ratio)
        report.target(f"endpoints vs a trivial FastAPI route [x], 32 clients; {label} (median of {pairs} paired runs; "
                      "baseline: the trivial route's req/s)",
                      ">= 0.9x", ratio, ratio >= 0.9, baseline=t["rps"])
    report.meta["load_average_end"] = os.getloadavg()
    one_base = next((x for x in report.rows if x["case"].startswith("GET") and x["clients"] == 1), {})
    report.target("endpoints p50, 1 client", "<= 2 ms", one["p50_ms"], one["p50_ms"] <= 2,
                  baseline=one_base.get("p50_ms"))
    report.target("endpoints p99, 1 client", "<= 5 ms", one["p99_ms"], one["p99_ms"] <= 5,
                  baseline=one_base.get("p99_ms"))
    report.target("endpoints throughput, 32 clients", ">= 1000 /s", many["rps"], many["rps"] >= 1000,
                  baseline=base["rps"])
    report.target("endpoints p99, 32 clients", "<= 100 ms", many["p99_ms"], many["p99_ms"] <= 100,
                  baseline=base["p99_ms"])
    ok = {k: (r["requests"] - r["non2xx"]) / max(r["requests"], 1) * r["rps"] for k, r in plan_rows.items()}
    scale = ok[2] / max(ok[1], 1e-9)  # plans answered 200 a second
    report.target("plans throughput 2 workers / 1 worker", "> 1.2 (2 cores)", scale, scale > 1.2)
    shed = overload["non2xx"] / max(overload["requests"], 1)
    report.target("overload answered 503 (share of responses)", "> 0, fast", shed, shed > 0)
    report.target("overload p99 latency [ms]", "bounded (< 5000)", overload["p99_ms"], overload["p99_ms"] < 5000)
    report.emit(args)
    return 0
