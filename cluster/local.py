"""A throwaway Ray cluster on loopback: a head and N worker node processes in a fresh network namespace.

Ray advertises the machine's interface address even when told ``--node-ip-address 127.0.0.1``;
inside a new network namespace the only interface is loopback, so every node, driver and
client uses 127.0.0.1 and no traffic leaves the machine. The namespace is also a new PID and
mount namespace (``unshare --net --pid --fork --mount-proc --kill-child``): when its holder
process ends, the kernel ends every process left inside, so a crashed test leaves no Ray
processes behind. Each node is its own ``ray start --block`` process group and is ended by
killing that group (never ``ray stop``, which ends every Ray process on the machine).

Token authentication stays on: a fresh token file, ``RAY_AUTH_MODE=token`` and
``RAY_AUTH_TOKEN_PATH`` for every node and client.

Code reaches the namespace as a subprocess: :meth:`LocalCluster.call` runs a module-level
function (``"package.module:function"``) in a new Python process inside the namespace, already
connected to the cluster, and returns its JSON result; :meth:`LocalCluster.popen` starts any
command there (a ``trunkplan serve``, a benchmark). Needs root (or user namespaces) and
``unshare``/``nsenter`` from util-linux.

    with LocalCluster(workers=1) as cluster:
        result = cluster.call("tests.cluster_bodies:plans_equal", {"n": 3})
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

HEAD_PORT = 6379  # the namespace is private: fixed ports cannot collide with anyone else's
RESULT_MARK = "TRUNKPLAN-CLUSTER-RESULT "


class ClusterStartError(RuntimeError):
    """The local cluster could not be started (with the tail of the failing node's log)."""


def _die_with_parent() -> None:
    """preexec_fn: SIGKILL this child when the process that started it dies (PR_SET_PDEATHSIG)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)


def auth_env(token_path: Path | str) -> dict[str, str]:
    """The environment every Ray node and client of a token-authenticated cluster needs."""
    return {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(token_path)}


def write_token(path: Path) -> Path:
    """A new random token (what ``ray get-auth-token --generate`` makes), readable by the owner only."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32))
    return path


@dataclass
class Node:
    name: str
    proc: subprocess.Popen
    log: Path

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None


@dataclass
class LocalCluster:
    """A head and ``workers`` worker nodes, each with ``num_cpus`` CPUs, inside a private namespace."""

    workers: int = 1
    num_cpus: int = 1
    object_store_mb: int = 100
    head_cpus: int | None = None  # default: num_cpus
    start_timeout: float = 60.0
    extra_env: dict[str, str] = field(default_factory=dict)
    root: Path | None = None
    nodes: list[Node] = field(default_factory=list, init=False)
    startup_s: float | None = field(default=None, init=False)
    _holder: subprocess.Popen | None = field(default=None, init=False)
    _ns_pid: int | None = field(default=None, init=False)
    _own_root: bool = field(default=False, init=False)

    # ------------------------------------------------------------ life cycle
    def __enter__(self) -> LocalCluster:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def address(self) -> str:
        return f"127.0.0.1:{HEAD_PORT}"

    @property
    def token_path(self) -> Path:
        assert self.root is not None
        return self.root / "auth_token"

    @property
    def env(self) -> dict[str, str]:
        """Environment for processes in the namespace: the cluster address and the token."""
        env = {k: v for k, v in os.environ.items() if k not in ("RAY_AUTH_TOKEN", "RAY_ADDRESS")}
        env.update(auth_env(self.token_path))
        env.update({
            "RAY_ADDRESS": self.address,
            "RAY_USAGE_STATS_ENABLED": "0",
            # find a dead node in ~1.5 s instead of Ray's default ~15 s (tests kill nodes)
            "RAY_health_check_period_ms": "500",
            "RAY_health_check_timeout_ms": "500",
            "RAY_health_check_failure_threshold": "3",
        })
        env.update(self.extra_env)
        return env

    def start(self) -> LocalCluster:
        t0 = time.perf_counter()
        if self.root is None:
            # short: Ray's unix socket paths live below it (108-byte limit)
            self.root = Path(tempfile.mkdtemp(prefix="tp-ray-", dir="/tmp"))
            self._own_root = True
        write_token(self.token_path)
        for tool in ("unshare", "nsenter", "ip"):
            if shutil.which(tool) is None:
                raise ClusterStartError(f"{tool} (util-linux/iproute2) is needed for a local test cluster")
        self._holder = subprocess.Popen(
            ["unshare", "--net", "--pid", "--fork", "--mount-proc", "--kill-child", "--",
             "sh", "-c", "ip link set lo up && echo ready && exec sleep 2147483647"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
            preexec_fn=_die_with_parent,
        )
        line = self._holder.stdout.readline().strip()
        if line != "ready":
            err = self._holder.stderr.read() if self._holder.poll() is not None else ""
            self.stop()
            raise ClusterStartError(f"could not create a network namespace (needs root): {err.strip() or line}")
        children = Path(f"/proc/{self._holder.pid}/task/{self._holder.pid}/children").read_text().split()
        self._ns_pid = int(children[0])
        try:
            self._start_node("head", head=True)
            for _ in range(self.workers):
                self.add_worker(wait=False)
            self._wait_started(self.nodes)
        except BaseException:
            self.stop()
            raise
        self.startup_s = time.perf_counter() - t0
        return self

    def stop(self) -> None:
        for node in reversed(self.nodes):
            _kill_group(node.proc)
        self.nodes.clear()
        if self._holder is not None:
            _kill_group(self._holder)  # the namespace's init dies with it: the kernel ends the rest
            for stream in (self._holder.stdout, self._holder.stderr):
                if stream:
                    stream.close()
            self._holder = None
        if self._own_root and self.root is not None:
            shutil.rmtree(self.root, ignore_errors=True)
            self.root = None

    # ------------------------------------------------------------ nodes
    def _enter(self) -> list[str]:
        if self._ns_pid is None:
            raise RuntimeError("the local cluster is not running")
        return ["nsenter", "-t", str(self._ns_pid), "--net", "--pid", "--mount", "--"]

    def _start_node(self, name: str, head: bool = False) -> Node:
        assert self.root is not None
        cpus = (self.head_cpus if self.head_cpus is not None else self.num_cpus) if head else self.num_cpus
        argv = [str(Path(sys.executable).parent / "ray"), "start", "--block", "--node-ip-address", "127.0.0.1",
                "--num-cpus", str(cpus), "--object-store-memory", str(self.object_store_mb * 1024 * 1024),
                "--disable-usage-stats", "--include-log-monitor", "false"]
        if head:
            # no dashboard and no autoscaler monitor: a fixed cluster needs neither (one Python process less)
            argv += ["--head", "--port", str(HEAD_PORT), "--include-dashboard", "false", "--no-monitor",
                     "--temp-dir", str(self.root / "ray")]
        else:
            argv += ["--address", self.address]
        log = self.root / f"{name}.log"
        with open(log, "w") as out:
            proc = subprocess.Popen(self._enter() + argv, env=self.env, stdout=out, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True, preexec_fn=_die_with_parent)
        node = Node(name, proc, log)
        self.nodes.append(node)
        return node

    def add_worker(self, wait: bool = True) -> Node:
        node = self._start_node(f"worker{len(self.nodes)}")
        if wait:
            self._wait_started([node])
        return node

    def kill_node(self, node: Node) -> None:
        """End a node abruptly (SIGKILL to its process group): its raylet and the workers it started die."""
        _kill_group(node.proc, grace=0.0)
        if node in self.nodes:
            self.nodes.remove(node)

    def _wait_started(self, nodes: list[Node]) -> None:
        deadline = time.monotonic() + self.start_timeout
        waiting = list(nodes)
        while waiting:
            for node in list(waiting):
                text = node.log.read_text(errors="replace")
                if "Ray runtime started" in text:
                    waiting.remove(node)
                elif not node.alive:
                    raise ClusterStartError(f"ray node {node.name} exited: {_tail(text)}")
            if time.monotonic() > deadline:
                raise ClusterStartError(f"ray nodes {[n.name for n in waiting]} did not start within "
                                        f"{self.start_timeout:.0f} s")
            time.sleep(0.05)

    # ------------------------------------------------------------ code in the namespace
    def popen(self, argv: list[str], env: dict[str, str] | None = None, **kwargs) -> subprocess.Popen:
        """Start ``argv`` inside the namespace with the cluster's environment (its own process group)."""
        kwargs.setdefault("start_new_session", True)
        return subprocess.Popen(self._enter() + list(argv), env={**self.env, **(env or {})},
                                preexec_fn=_die_with_parent, **kwargs)

    def call(self, target: str, kwargs: dict | None = None, timeout: float = 120.0,
             env: dict[str, str] | None = None, connect: bool = True):
        """Run ``module:function(**kwargs)`` in a new Python process inside the namespace; return its JSON result.

        The process is connected to the cluster (``ray.init(address=...)``) before the function runs,
        unless ``connect=False`` (a function that only starts other processes: no driver, so Ray
        starts no worker processes for it); the function may use ``trunkplan.cluster.local.current()``
        for node control (kill a node).
        """
        argv = [sys.executable, "-m", "trunkplan.cluster.local", target, json.dumps(kwargs or {})]
        if not connect:
            argv.append("--no-connect")
        extra = {"TRUNKPLAN_CLUSTER_CONTROL": str(self.root / "control")} if self.root else {}
        proc = self.popen(argv, env={**extra, **(env or {})}, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True)
        with _Controller(self, self.root / "control"):
            try:
                out, err = proc.communicate(timeout=timeout)
            except subprocess.TimeoutExpired:
                _kill_group(proc, grace=0.0)
                out, err = proc.communicate()
                raise TimeoutError(f"{target} did not finish within {timeout:.0f} s: {_tail(err)}") from None
        for line in reversed(out.splitlines()):
            if line.startswith(RESULT_MARK):
                doc = json.loads(line[len(RESULT_MARK):])
                if "error" in doc:
                    raise RuntimeError(f"{target} failed in the cluster namespace:\n{doc['error']}")
                return doc["result"]
        raise RuntimeError(f"{target} exited with {proc.returncode} and no result: {_tail(err)}")


class _Controller:
    """Lets code in the namespace ask the fixture to kill or add a node (files in a control directory).

    Requests are ``<n>.req`` files with a JSON command; the answer is ``<n>.ans``. Polled by a thread.
    """

    def __init__(self, cluster: LocalCluster, folder: Path):
        import threading

        self.cluster, self.folder = cluster, folder
        folder.mkdir(exist_ok=True)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    def _serve(self) -> None:
        while not self._stop.wait(0.02):
            for req in sorted(self.folder.glob("*.req")):
                cmd = json.loads(req.read_text())
                try:
                    answer = {"ok": True, **self._do(cmd)}
                except Exception as exc:  # reported to the caller in the namespace
                    answer = {"ok": False, "error": str(exc)}
                tmp = req.with_suffix(".tmp")
                tmp.write_text(json.dumps(answer))
                req.unlink()
                tmp.rename(req.with_suffix(".ans"))

    def _do(self, cmd: dict) -> dict:
        workers = [n for n in self.cluster.nodes if n.name != "head"]
        if cmd["op"] == "kill_worker":
            node = workers[cmd.get("index", -1)]
            self.cluster.kill_node(node)
            return {"killed": node.name}
        if cmd["op"] == "add_worker":
            return {"added": self.cluster.add_worker().name}
        if cmd["op"] == "workers":
            return {"workers": [n.name for n in workers]}
        raise ValueError(f"unknown op {cmd['op']!r}")


class Control:
    """The namespace side of :class:`_Controller` (from :func:`current`)."""

    def __init__(self, folder: Path):
        self.folder, self._n = folder, 0

    def request(self, op: str, timeout: float = 60.0, **args) -> dict:
        self._n += 1
        name = f"{os.getpid()}-{self._n}"
        tmp = self.folder / f"{name}.tmp-req"
        tmp.write_text(json.dumps({"op": op, **args}))
        tmp.rename(self.folder / f"{name}.req")
        ans = self.folder / f"{name}.ans"
        deadline = time.monotonic() + timeout
        while not ans.exists():
            if time.monotonic() > deadline:
                raise TimeoutError(f"the cluster fixture did not answer {op!r}")
            time.sleep(0.01)
        doc = json.loads(ans.read_text())
        ans.unlink()
        if not doc.pop("ok"):
            raise RuntimeError(doc["error"])
        return doc

    def kill_worker(self, index: int = -1) -> str:
        return self.request("kill_worker", index=index)["killed"]

    def add_worker(self) -> str:
        return self.request("add_worker")["added"]


def current() -> Control:
    """Node control for code run by :meth:`LocalCluster.call`."""
    folder = os.environ.get("TRUNKPLAN_CLUSTER_CONTROL")
    if not folder:
        raise RuntimeError("not running under LocalCluster.call")
    return Control(Path(folder))


def _kill_group(proc: subprocess.Popen, grace: float = 0.0) -> None:
    """SIGKILL ``proc``'s process group (it was started with its own session) and reap it."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM if grace else signal.SIGKILL)
            if grace:
                proc.wait(grace)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(10)


def _tail(text: str | None, n: int = 2000) -> str:
    return (text or "")[-n:]


def _main(argv: list[str]) -> int:
    """``python -m trunkplan.cluster.local module:function KWARGS_JSON [--no-connect]`` (:meth:`LocalCluster.call`)."""
    import importlib
    import traceback

    target, kwargs = argv[0], json.loads(argv[1]) if len(argv) > 1 else {}
    try:
        if "--no-connect" not in argv[2:]:
            import ray

            ray.init(address=os.environ["RAY_ADDRESS"], log_to_driver=False, logging_level="ERROR")
        module, _, name = target.partition(":")
        fn = getattr(importlib.import_module(module), name)
        doc = {"result": fn(**kwargs)}
    except BaseException:
        doc = {"error": traceback.format_exc()}
    sys.stdout.write("\n" + RESULT_MARK + json.dumps(doc) + "\n")
    sys.stdout.flush()
    os._exit(0)  # skip interpreter teardown (nanobind leak reports, Ray's atexit disconnect)


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
