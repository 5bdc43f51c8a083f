"""The built wheel, installed non-editable into a fresh virtual environment, used from an empty folder.

How the fresh environment gets its dependencies, fast and honestly: ``python -m venv`` (no
system site-packages, no ``PYTHONPATH``), then ``pip install --no-index --find-links WHEELHOUSE
trunkplan-*.whl``. The wheelhouse (tests/wheelhouse.py) holds wheels repacked from the
distributions this test environment runs; pip resolves the wheel's declared dependencies from
their metadata and installs those and nothing else, so a module that trunkplan imports but
pyproject.toml does not declare is missing there and a step below fails. No network, no
download: about 15 s for the build and the install, the rest is the commands themselves (the
quick benchmark runs beside ``scenes check``; the timing-sensitive executions run alone).

Marked ``install``: ``python -m pytest -m install`` runs only these, ``-m "not install"`` skips them.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import tomllib
import urllib.error
import urllib.request
import zipfile
from pathlib import Path

import pytest
import yaml
from tests import wheelhouse

pytestmark = [pytest.mark.install, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
TOKEN = "install-test-token"
JUNK = (".git", ".ci-venv", ".venv", "venv", "__pycache__", "build", "dist", "*.egg-info", ".pytest_cache",
        "bench-results", ".ruff_cache", ".hypothesis")


def _setuptools_builds() -> bool:
    """Whether this environment's setuptools can build the project without an isolated build env."""
    try:
        import setuptools
    except ImportError:
        return False
    return int(setuptools.__version__.split(".")[0]) >= 77


class Installed:
    """The fresh environment, an empty working folder and an environment for its commands."""

    def __init__(self, venv: Path, wheel: Path, work: Path, home: Path):
        self.venv, self.wheel, self.work = venv, wheel, work
        self.bin = venv / "bin"
        keep = {k: v for k, v in os.environ.items()
                if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV") and not k.startswith(("TRUNKPLAN_", "XDG_"))}
        # a new user's home: the data folder and the cache of built scenes start empty, and the
        # commands write nothing into the home of whoever runs the tests
        self.env = keep | {"PATH": f"{self.bin}{os.pathsep}{keep.get('PATH', '')}", "PYTHONNOUSERSITE": "1",
                           "HOME": str(home)}

    def run(self, *args, timeout=120, env=None, cwd=None) -> subprocess.CompletedProcess:
        return subprocess.run([str(self.bin / args[0]), *args[1:]], capture_output=True, text=True,
                              cwd=cwd or self.work, env=self.env | (env or {}), timeout=timeout)

    def popen(self, *args, env=None) -> subprocess.Popen:
        return subprocess.Popen([str(self.bin / args[0]), *args[1:]], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, cwd=self.work, env=self.env | (env or {}))


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src" / "trunkplan"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(*JUNK))  # the working tree, built outside the clone
    build = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp / "dist"), str(src)]
    if _setuptools_builds():
        build.insert(5, "--no-build-isolation")  # offline; else pip fetches setuptools for the build
    p = subprocess.run(build, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    (wheel,) = (tmp / "dist").glob("trunkplan-*.whl")
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    house = tmp / "wheelhouse"
    wheelhouse.build(deps, house, exclude=("trunkplan",))  # about 550 MB, a few seconds: not kept
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    p = subprocess.run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "-q",
                        "--no-index", "--find-links", str(house), "--no-compile", str(wheel)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    shutil.rmtree(house)
    work, home = tmp / "empty", tmp / "home"
    work.mkdir()
    home.mkdir()
    inst = Installed(venv, wheel, work, home)
    # README "Install": the collision kernels, compiled ahead of time right after the install (the
    # declared dependencies suffice: numba.pycc needs setuptools at run time, else this prints jit)
    p = inst.run("python", "-c", "import trunkplan.planner.kernels as k; print(k.MODE)", timeout=300)
    assert (p.returncode, p.stdout.strip()) == (0, "aot"), p.stdout + p.stderr
    yield inst
    shutil.rmtree(tmp, ignore_errors=True)  # the environment is about 600 MB


def _site_packages(inst: Installed) -> Path:
    (sp,) = (inst.venv / "lib").glob("python3*/site-packages")
    return sp


def test_the_wheel_installs_one_top_level_package_and_the_shipped_data(installed):
    with zipfile.ZipFile(installed.wheel) as zf:
        names = zf.namelist()
        info = next(n.split("/")[0] for n in names if n.split("/")[0].endswith(".dist-info"))
        top_level = zf.read(f"{info}/top_level.txt").decode().split() if f"{info}/top_level.txt" in names else None
    assert {n.split("/")[0] for n in names} == {"trunkplan", info}
    assert top_level in (None, ["trunkplan"])
    for shipped in ("trunkplan/scenes/fig1-hold-tip.yaml", "trunkplan/scenes/robots/octarm-vi.yaml",
                    "trunkplan/kinematics/__init__.py", "trunkplan/cli/__init__.py"):
        assert shipped in names
    assert any(n.startswith("trunkplan/scenes/meshes/") for n in names)
    assert not any(n.startswith(("trunkplan/tests/", "trunkplan/docs/", "trunkplan/.ci/")) for n in names)
    # the licence travels with it, type checkers read its hints; the 190 kB README is not package data
    assert f"{info}/licenses/LICENSE" in names and "trunkplan/py.typed" in names
    assert "trunkplan/README.md" not in names and "trunkplan/hardware/PROTOCOL.md" in names
    with zipfile.ZipFile(installed.wheel) as zf:
        meta = zf.read(f"{info}/METADATA").decode()
    from trunkplan import __version__
    assert f"\nVersion: {__version__}\n" in meta and "License-File: LICENSE" in meta
    for how in (["trunkplan", "--version"], ["python", "-m", "trunkplan", "--version"]):
        p = installed.run(*how)
        assert (p.returncode, p.stdout.strip()) == (0, f"trunkplan {__version__}"), (how, p.stdout, p.stderr)
    # what the fresh environment holds from trunkplan's own distribution: the package, its metadata, the script
    p = installed.run("python", "-c", "import importlib.metadata as m, json; "
                      "print(json.dumps(sorted({str(f).split('/')[0] for f in m.distribution('trunkplan').files})))")
    assert p.returncode == 0, p.stderr
    assert [x for x in json.loads(p.stdout) if x != ".."] == sorted(["trunkplan", info])
    sp = _site_packages(installed)
    for generic in ("kinematics", "planner", "hardware", "service", "benchmarks", "scenes", "cli", "viewer"):
        assert not (sp / generic).exists() and not (sp / f"{generic}.py").exists()


def test_import_from_an_empty_folder_uses_the_installed_package(installed):
    p = installed.run("python", "-c", "import trunkplan, trunkplan.kinematics; print(trunkplan.__file__)")
    assert p.returncode == 0, p.stderr
    assert Path(p.stdout.strip()).is_relative_to(_site_packages(installed))
    p = installed.run("python", "-c", "import kinematics")  # no generic top-level name
    assert p.returncode == 1 and "ModuleNotFoundError" in p.stderr


@pytest.mark.usefixtures("quick_bench")  # the quick benchmark runs meanwhile, on the other core
def test_scenes_check_checks_the_shipped_scenes_by_default(installed):
    p = installed.run("trunkplan", "scenes", "check", "--json", timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    doc = json.loads(p.stdout)
    assert doc["ok"] and doc["planned"]
    assert Path(doc["dir"]).is_relative_to(_site_packages(installed))
    names = {Path(f["path"]).name for f in doc["files"]}
    assert {"fig1-hold-tip.yaml", "octarm-vi.yaml", "mesh-obstacles.yaml"} <= names
    assert list(installed.work.iterdir()) == []


@pytest.fixture(scope="module")
def quick_bench(installed):
    """``trunkplan bench planning --quick`` from an empty folder of its own, started in the background."""
    folder = installed.work.parent / "bench"
    folder.mkdir()
    # three of the shipped scenes (each scene's queries, all planners, the baseline): the whole quick
    # run takes a minute, and tests/test_bench_planning.py runs the benchmark itself
    proc = subprocess.Popen([str(installed.bin / "trunkplan"), "bench", "planning", "--quick", "--json",
                             "--only", "fig1-hold-tip,narrow-window,quad-curl"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=folder,
                            env=installed.env)
    yield proc, folder
    if proc.poll() is None:
        proc.kill()
        proc.communicate(timeout=10)


def test_bench_planning_quick_runs_the_shipped_scenes(quick_bench):
    proc, folder = quick_bench
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-3000:]
    doc = json.loads(out)
    assert doc["results"], "bench planning found the shipped scenes"
    scenes = {r["scene"] for r in doc["results"]}
    assert {"fig1-hold-tip", "narrow-window", "quad-curl"} <= scenes
    assert {r["planner"] for r in doc["results"]} == {"RRTConnect", "KPIECE1"}
    assert {r["runs"] for r in doc["results"]} == {2}
    logs = list((folder / "bench-results" / "planning").glob("*.log"))  # results go where the user is
    assert len(logs) == len({(r["scene"], r["query"]) for r in doc["results"]})
    for log in logs:
        text = log.read_text()
        assert "; inf" not in text and " inf;" not in text and "2 runs per planner" in text


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _http(method: str, url: str, body: dict | None = None, token: str | None = None, timeout: float = 60):
    headers = {"Content-Type": "application/json"} | ({"Authorization": f"Bearer {token}"} if token else {})
    data = json.dumps(body).encode() if body is not None else None
    req = urllib.request.Request(url, data=data, headers=headers, method=method)
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def _stop(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.terminate()
    try:
        _, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate(timeout=5)
    return err


def test_serve_plans_a_shipped_scene_and_executes_it_on_the_embedded_controller(installed):
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    proc = installed.popen("trunkplan", "serve", "--port", str(port), "--workers", "1",
                           env={"TRUNKPLAN_API_TOKEN": TOKEN})
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                status, health = _http("GET", f"{base}/v1/health", timeout=1)
                break
            except OSError:
                assert proc.poll() is None, proc.stderr.read()
                assert time.monotonic() < deadline, "the server did not start"
                time.sleep(0.2)
        assert status == 200 and health["status"] == "ok"
        while True:  # the documented start: plan once the workers are warm (their warm-up takes the CPUs)
            try:
                status, _ = _http("GET", f"{base}/v1/health/ready", timeout=1)
            except OSError:
                status = None
            if status == 200:
                break
            assert time.monotonic() < deadline + 120, "the workers did not get ready"
            time.sleep(0.5)
        status, plan = _http("POST", f"{base}/v1/plans", {"scene": "fig1-hold-tip", "query": "hold-tip-bend-section-2",
                                                           "start": "current", "seed": 1})
        assert status == 200 and plan["status"] == "SUCCESS", plan
        status, problem = _http("POST", f"{base}/v1/executions", {"plan_id": plan["id"]})
        assert status == 401 and problem["code"] == "UNAUTHORIZED"
        status, execution = _http("POST", f"{base}/v1/executions", {"plan_id": plan["id"], "rate_hz": 100}, TOKEN)
        assert status == 202, execution
        deadline = time.monotonic() + 60
        while execution["status"] in ("PENDING", "RUNNING"):
            assert time.monotonic() < deadline, execution
            time.sleep(0.2)
            _, execution = _http("GET", f"{base}/v1/executions/{execution['id']}")
        assert (execution["status"], execution["code"]) == ("SUCCEEDED", "OK"), json.dumps(execution)
        assert execution["setpoints_sent"] >= 2
        # the live WebSocket works on a plain install (uvicorn serves WebSockets only with a library for them)
        from websockets.sync.client import connect

        with connect(f"ws://127.0.0.1:{port}/v1/live", additional_headers={"Authorization": f"Bearer {TOKEN}"},
                     open_timeout=10) as ws:
            ws.send(json.dumps({"type": "start", "scene": "fig1-hold-tip", "query": "live-ball-crossing"}))
            assert json.loads(ws.recv(timeout=30))["type"] == "started"
            ws.send(json.dumps({"type": "stop"}))
            msg = json.loads(ws.recv(timeout=30))
            while msg["type"] != "final":
                msg = json.loads(ws.recv(timeout=30))
        from websockets.exceptions import ConnectionClosed

        with connect(f"ws://127.0.0.1:{port}/v1/live", open_timeout=10) as ws:  # no token: a message, then 1008
            assert json.loads(ws.recv(timeout=10))["code"] == "UNAUTHORIZED"
            with pytest.raises(ConnectionClosed) as closed:
                ws.recv(timeout=10)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008
    finally:
        err = _stop(proc)
    assert "Traceback" not in err
    assert list(installed.work.iterdir()) == []


def _inline_robot_scene(installed: Installed) -> tuple[Path, Path]:
    """A user's scene with its robot inline (a robot of its own name, in no robots folder) and the
    same robot as the simulated controller's own configuration, in a folder of its own."""
    p = installed.run("python", "-c", "from trunkplan import locations; print(locations.shipped_scenes_dir())")
    shipped = Path(p.stdout.strip())
    robot = yaml.safe_load((shipped / "robots" / "octarm-vi.yaml").read_text())
    robot["name"] = "my-inline-trunk"
    scene = yaml.safe_load((shipped / "fig1-hold-tip.yaml").read_text())
    scene["name"], scene["robot"] = "my-inline-scene", robot
    scene_file = installed.work / "my-inline-scene.yaml"
    scene_file.write_text(yaml.safe_dump(scene, sort_keys=False))
    controller = installed.work.parent / "controller"
    controller.mkdir(exist_ok=True)
    robot_file = controller / "my-inline-trunk.yaml"
    robot_file.write_text(yaml.safe_dump(robot, sort_keys=False))
    return scene_file, robot_file


def test_controller_sim_executes_a_plan_of_an_inline_robot_without_a_robot_file(installed):
    scene_file, robot_file = _inline_robot_scene(installed)
    try:
        p = installed.run("trunkplan", "plan", scene_file.name, "--query", "hold-tip-bend-section-2", "--seed", "4",
                          "--json")
        assert p.returncode == 0, p.stderr
        assert json.loads(p.stdout)["robot"]["name"] == "my-inline-trunk"
        (installed.work / "plan.json").write_text(p.stdout)
        sim = installed.popen("trunkplan", "controller-sim", "--port", "0", "--robot", str(robot_file),
                              "--start-plan", "plan.json")
        try:
            line = sim.stdout.readline().strip()
            assert "listening on tcp://127.0.0.1:" in line, line + sim.stderr.read()
            url = line.rsplit(" ", 1)[1]
            # the plan is self-contained: no --robot, and no robot file of that name anywhere it could look
            p = installed.run("trunkplan", "execute", "plan.json", "--controller", url, "--json", timeout=120)
            assert p.returncode == 0, p.stdout + p.stderr
            record = json.loads(p.stdout)
            assert (record["status"], record["code"]) == ("SUCCEEDED", "OK"), record
        finally:
            err = _stop(sim)
        assert "Traceback" not in err
    finally:
        for name in ("plan.json", scene_file.name):
            (installed.work / name).unlink(missing_ok=True)
