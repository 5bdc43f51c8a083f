"""Cold start: what a one-shot ``trunkplan plan`` imports, and warm planning workers behind /v1/health/ready."""

import gc
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from trunkplan import locations
from trunkplan.planner import checkers
from trunkplan.service import jobs
from trunkplan.service.app import create_app
from trunkplan.service.settings import Settings
from trunkplan.service.warmup import warm_worker

ROOT = Path(__file__).resolve().parents[1]
#: Only the service, the viewer, the store, the cluster backend and mesh scenes need these; numba only
#: where the collision kernels cannot be compiled ahead of time (planner/kernels.py); scipy only
#: point clouds and toppra's own scipy splines (a plan's TOPP-RA path is numpy: planner/timing.py).
NOT_ON_PLAN_PATH = {"fastapi", "starlette", "uvicorn", "viser", "matplotlib", "sqlalchemy", "alembic", "ray",
                    "trimesh", "numba", "llvmlite", "scipy"}
#: The ahead-of-time kernels need a C compiler to be built; where there is none, numba serves them.
HAVE_CC = shutil.which(os.environ.get("CC", "cc")) is not None or shutil.which("gcc") is not None

RUN_PLAN = """
import contextlib, io, json, sys
from trunkplan.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    code = main(["plan", "quad-curl", "--json", "--seed", "1", "--time-limit", "30"])
from trunkplan.planner import kernels
import os
print(json.dumps({"code": code, "status": json.loads(out.getvalue())["status"], "modules": sorted(sys.modules),
                  "kernels": kernels.MODE, "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS")}))
"""


#: What a one-shot plan of a scene in the cache of built scenes (planner/scene_cache.py) does not import:
#: the document was validated when it was stored.
NOT_ON_CACHED_PLAN_PATH = {"pydantic", "pydantic_core", "annotated_types", "yaml", "trunkplan.formats.schema",
                           "trunkplan.formats._robot_schema", "trunkplan.formats._scene_schema",
                           "trunkplan.formats._plan_schema"}


def test_one_shot_plan_imports_only_what_it_needs():
    for _ in range(2):  # the second finds the scene in the (session's) cache of built scenes
        out = subprocess.run([sys.executable, "-c", RUN_PLAN], capture_output=True, text=True, timeout=300,
                             check=True)
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    assert doc["code"] == 0 and doc["status"] == "SUCCESS", doc["status"]  # a real plan ran, time parameterized
    modules = set(doc["modules"])
    assert {"ompl", "fcl", "toppra", "trunkplan.planner.timing", "trunkplan.planner.kernels"} <= modules
    assert not {m for m in modules if m.split(".")[0] == "scipy"}  # TOPP-RA ran (SUCCESS) without it
    assert doc["blas_threads"] == "1"  # set before numpy's import (cli.one_shot_environment)
    # importlib.metadata (pydantic's plugin lookup: email, zipfile, csv) and importlib.resources
    assert not {"importlib.metadata", "email", "zipfile", "csv", "importlib.resources"} & modules
    assert not {m for m in modules if m in NOT_ON_CACHED_PLAN_PATH or m.split(".")[0] in NOT_ON_CACHED_PLAN_PATH}
    if not HAVE_CC:
        pytest.skip("no C compiler: the kernels come from numba")
    assert doc["kernels"] == "aot"
    assert not {m for m in modules if m in NOT_ON_PLAN_PATH or m.split(".")[0] in NOT_ON_PLAN_PATH}
    # numpy's developer submodules, which scipy's import used to pull in (with charset_normalizer, unittest)
    assert not {"numpy.f2py", "numpy.testing", "charset_normalizer", "unittest"} & modules


BLAS_THREADS = """
import os, sys
from trunkplan.cli import one_shot_environment
one_shot_environment(sys.argv[1])
import numpy
print(len(os.listdir("/proc/self/task")), os.environ.get("OPENBLAS_NUM_THREADS"))
"""


@pytest.mark.parametrize("command, user, threads", [("plan", None, 1), ("plan", "2", 2), ("serve", None, None)])
def test_one_shot_commands_start_numpy_with_one_blas_thread(command, user, threads):
    """OpenBLAS starts one thread a core at numpy's import: a plan starts none (the threads of the
    process, from /proc), a user's OPENBLAS_NUM_THREADS is kept, other commands keep OpenBLAS's default."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if user is not None:
        env["OPENBLAS_NUM_THREADS"] = user
    out = subprocess.run([sys.executable, "-c", BLAS_THREADS, command], capture_output=True, text=True, timeout=120,
                         check=True, env=env).stdout.split()
    if threads is None:  # left to OpenBLAS (its default: a thread a core)
        assert out[1] == "None"
    else:
        assert out == [str(threads), user or "1"]


PLUGIN_RUN = """
import os, sys
from trunkplan.cli import one_shot_environment
if sys.argv[1] != "-":
    one_shot_environment(sys.argv[1])
from trunkplan.formats import load_robot, scene
load_robot("quad-trunk")
scene.SceneFile  # the scene schemas are built when first used (formats imports pydantic only to validate)
import fakeplug
meta = sys.modules.get("importlib.metadata")
print(sorted(set(fakeplug.SEEN)), meta is not None, type(meta).__name__)
"""


@pytest.mark.parametrize("command, user, sees", [("-", None, True), ("plan", None, False), ("plan", "", True),
                                                 ("serve", None, True)])
def test_pydantic_plugins_load_unless_a_one_shot_command_turns_them_off(tmp_path, command, user, sees):
    """A pydantic plugin (an entry point of group ``pydantic``, here a package on the path) sees the
    schema models, importlib.metadata imported for real, except under a one-shot command, which sets
    PYDANTIC_DISABLE_PLUGINS (then importlib.metadata is not imported at all) unless the user set it."""
    (tmp_path / "fakeplug.py").write_text(
        "SEEN = []\n"
        "class Plugin:\n"
        "    def new_schema_validator(self, schema, schema_type, schema_type_path, schema_kind, config, settings):\n"
        "        SEEN.append(schema_type.__name__)\n"
        "        return None, None, None\n"
        "plugin = Plugin()\n")
    dist = tmp_path / "fakeplug-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: fakeplug\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[pydantic]\nfake = fakeplug:plugin\n")
    env = {k: v for k, v in os.environ.items() if k not in ("PYDANTIC_DISABLE_PLUGINS", "OPENBLAS_NUM_THREADS")}
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), env.get("PYTHONPATH", "")])
    if user is not None:
        env["PYDANTIC_DISABLE_PLUGINS"] = user
    out = subprocess.run([sys.executable, "-c", PLUGIN_RUN, command], capture_output=True, text=True, timeout=120,
                         check=True, env=env).stdout.strip()
    if sees:
        assert out.startswith("[") and "'RobotFile'" in out and "'SceneFile'" in out, out
        assert out.endswith("True module"), out  # the real importlib.metadata, imported for the lookup
    else:
        assert out == "[] False NoneType", out


def test_numpy_dev_modules_work_after_the_deferred_toppra_import():
    code = ("import sys, numpy as np\n"
            "from trunkplan.planner.timing import _toppra_times\n"
            "_toppra_times(np.linspace([0.0, 0.0], [0.1, 0.05], 5), 0.05, 0.2)\n"
            "assert 'numpy.testing' not in sys.modules and 'numpy.f2py' not in sys.modules\n"
            "assert 'testing' not in np.__dict__ and 'f2py' not in np.__dict__\n"
            "np.testing.assert_allclose(1.0, 1.0)\n"  # numpy's own lazy import, the real module
            "assert type(np.testing).__name__ == 'module' and type(np.f2py).__name__ == 'module'\n"
            "import scipy._lib.array_api_compat.numpy as xp\n"
            "xp.testing.assert_allclose(2.0, 2.0)\n")  # scipy's copy: the stand-in resolves to the real one
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


CHECK_POSTURES = """
import json, sys
import numpy as np
from trunkplan import locations
from trunkplan.planner import kernels
from trunkplan.planner.collision import TrunkChecker
from trunkplan.planner.scene import load_scene
out = {"mode": kernels.MODE}
for name in sys.argv[1:]:
    scene = load_scene(locations.shipped_scenes_dir() / name)
    ch = TrunkChecker(scene.robot, scene.obstacles)
    rng = np.random.default_rng(7)
    lim = np.array([[s.s_min, s.s_max, s.kappa_max] for s in scene.robot.sections])
    B = 150
    S = rng.uniform(lim[:, 0], lim[:, 1], (B, len(lim)))
    K = rng.uniform(0.0, lim[:, 2], (B, len(lim)))
    P = rng.uniform(-np.pi, np.pi, (B, len(lim)))
    caps = ch.capsules(S, K, P)
    out[name] = {"valid": ch.is_valid_many(S, K, P).tolist(), "start": caps.start.tolist(),
                 "radius": caps.radius.tolist(), "quat": caps.quat.tolist(),
                 "clearance": [ch.check(np.stack([S[b], K[b], P[b]], axis=-1)).min_clearance
                               for b in range(0, B, 15)]}
print(json.dumps(out))
"""


def test_ahead_of_time_kernels_answer_as_numba_does():
    """The compiled module and numba's JIT of the same loops: bit-identical capsules, the same
    verdicts and clearances on random postures (fig7: 85 capsules, the grouped self-contact filter;
    the shelf: primitives and a mesh)."""
    if not HAVE_CC:
        pytest.skip("no C compiler: the kernels come from numba")
    scenes = ["fig7-paper-units.yaml", "cluttered-shelf.yaml"]
    run = {}
    for mode in ("aot", "jit"):
        out = subprocess.run([sys.executable, "-c", CHECK_POSTURES, *scenes], capture_output=True, text=True,
                             timeout=300, check=True, env={**os.environ, "TRUNKPLAN_KERNELS": mode})
        run[mode] = json.loads(out.stdout.strip().splitlines()[-1])
    assert run["aot"]["mode"] == "aot" and run["jit"]["mode"] == "jit"
    for name in scenes:
        aot, jit = run["aot"][name], run["jit"][name]
        assert 0 < sum(aot["valid"]) < len(aot["valid"]), name  # both verdicts occur
        for key in ("valid", "start", "radius", "quat", "clearance"):
            assert aot[key] == jit[key], (name, key)


def test_without_a_compiler_numba_serves_the_kernels_and_the_build_is_not_retried(tmp_path):
    code = ("import numpy as np\n"
            "from trunkplan.planner import kernels\n"
            "ok = kernels.within_limits(np.full((2, 1), 0.5), np.zeros((2, 1)), np.zeros((2, 1)),\n"
            "                           np.zeros(1), np.ones(1), np.ones(1))\n"
            "print(kernels.MODE, ok.tolist())\n")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "CC": str(tmp_path / "no-such-cc")}
    for attempt in range(2):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env,
                             check=True)
        assert out.stdout.split() == ["jit", "[True,", "True]"], out.stdout + out.stderr
        if attempt == 0:
            assert "ahead-of-time kernels not built" in out.stderr and str(tmp_path) in out.stderr
        else:
            assert "not built" not in out.stderr  # the .failed marker: no second attempt
    (failed,) = tmp_path.glob("trunkplan_kernels_*.failed")
    assert "compiler" in failed.read_text()
    assert not list(tmp_path.glob("trunkplan_kernels_*.so"))


def test_with_no_home_and_a_read_only_package_the_kernels_still_serve(tmp_path):
    # a service user with no home (nobody, systemd's DynamicUser) and a read-only install: the
    # kernels had no folder, and numba's fallback (cache=True) raised "cannot cache function
    # '_sinc': no locator available" at import: every plan failed, every worker died warming up
    import shlex

    from tests._mounts import need_read_only_mounts
    from trunkplan.planner import kernels

    need_read_only_mounts("read-only package")
    planner_dir = shlex.quote(str(Path(kernels.__file__).parent))
    home = tmp_path / "home-is-a-file"
    home.write_text("")
    (tmp_path / "tmp").mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    env |= {"HOME": str(home), "TMPDIR": str(tmp_path / "tmp"), "CC": str(tmp_path / "no-such-cc")}
    code = ("import numpy as np\n"
            "from trunkplan.planner import kernels\n"
            "ok = kernels.within_limits(np.full((2, 1), 0.5), np.zeros((2, 1)), np.zeros((2, 1)),\n"
            "                           np.zeros(1), np.ones(1), np.ones(1))\n"
            "print(kernels.MODE, ok.tolist())\n")
    # and with numba imported first (a notebook), which reads NUMBA_CACHE_DIR when it is imported
    script = (f"mount --bind {planner_dir} {planner_dir} && mount -o remount,bind,ro {planner_dir} && "
              f"{{ touch {planner_dir}/probe 2>/dev/null && echo WRITABLE; "
              f"{shlex.join([sys.executable, '-c', code])}; "
              f"{shlex.join([sys.executable, '-c', 'import numba; ' + code])}; }}")
    out = subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True, text=True, timeout=300, env=env)
    assert "WRITABLE" not in out.stdout and "Traceback" not in out.stderr, out.stdout + out.stderr
    assert out.stdout.split() == ["jit", "[True,", "True]"] * 2, out.stdout + out.stderr
    private = tmp_path / "tmp" / f"trunkplan-{os.getuid()}"  # the build was tried there, and numba caches there
    assert oct(private.stat().st_mode & 0o777) == "0o700"
    assert list(private.glob("trunkplan_kernels_*.failed")) and list(private.glob("planner_*"))


def test_kernel_signatures_cover_every_kernel():
    """Every numba kernel has its ahead-of-time signature, so none silently brings numba back."""
    from numba.core.registry import CPUDispatcher
    from trunkplan.planner import _kernels, kernels

    compiled = {n for n, f in vars(_kernels).items() if isinstance(f, CPUDispatcher) and not n.startswith("_")}
    assert compiled == set(_kernels.SIGNATURES)
    if HAVE_CC:
        assert kernels.MODE == "aot"
        assert all(type(getattr(kernels, n)).__name__ == "builtin_function_or_method" for n in compiled)


def test_a_worker_and_a_store_at_head_import_no_web_or_migration_stack(tmp_path):
    """A planning worker imports the planner, not FastAPI; a store whose schema is current opens
    without Alembic (the service process pays for neither)."""
    code = ("import sys\n"
            "import trunkplan.service.jobs, trunkplan.service.warmup\n"
            "worker = sorted({m.split('.')[0] for m in sys.modules} & {'fastapi', 'starlette', 'uvicorn'})\n"
            "from trunkplan.store import open_store\n"
            f"open_store('sqlite:///{tmp_path}/a.sqlite3').close()\n"  # creates and migrates: Alembic
            "import subprocess, json\n"
            "again = subprocess.run([sys.executable, '-c', 'import sys; from trunkplan.store import open_store; "
            f"open_store(\"sqlite:///{tmp_path}/a.sqlite3\").close(); print(\"alembic\" in sys.modules)'], "
            "capture_output=True, text=True, check=True).stdout.strip()\n"
            "print(json.dumps({'worker': worker, 'alembic_at_head': again}))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    assert doc == {"worker": [], "alembic_at_head": "False"}


def test_store_head_constant_is_alembics_head():
    from trunkplan.store import migrate

    assert migrate.HEAD == migrate.head() == migrate.revisions()[-1]


def test_toppras_scipy_classes_work_after_the_deferred_import():
    """The scipy stand-ins of toppra's import are gone afterwards: toppra's SplineInterpolator and
    SimplePath (scipy's CubicSpline and BPoly) import the real scipy when used, and agree with it."""
    code = ("import sys, numpy as np\n"
            "from trunkplan.planner.timing import _toppra_times\n"
            "assert _toppra_times(np.linspace([0.0, 0.0], [0.1, 0.05], 5), 0.05, 0.2) is not None\n"
            "assert not [m for m in sys.modules if m.split('.')[0] == 'scipy'], 'scipy imported'\n"
            "import toppra, toppra.simplepath\n"
            "x = np.array([0.0, 0.3, 1.0, 1.2]); y = np.array([[0.0, 1.0], [0.2, 0.5], [0.1, 0.0], [0.4, 0.3]])\n"
            "got = toppra.SplineInterpolator(x, y)(x, 1)\n"
            "assert type(sys.modules['scipy.interpolate']).__name__ == 'module'\n"
            "from scipy.interpolate import CubicSpline\n"
            "assert np.array_equal(got, CubicSpline(x, y)(x, 1))\n"
            "p = toppra.simplepath.SimplePath(x, y)\n"
            "assert np.allclose(p(x), y)\n"
            "import toppra.solverwrapper.ecos_solverwrapper as ecos\n"  # bound the scipy stand-in at import
            "assert ecos.scipy.sparse.csc_matrix(np.eye(2)).nnz == 2\n"
            "import scipy.sparse\n"
            "assert type(sys.modules['scipy.sparse']).__name__ == 'module'\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


def test_toppra_still_plots_when_asked():
    """The matplotlib stand-ins of toppra's import are gone afterwards: a later import is the real one."""
    code = ("import numpy as np, sys\n"
            "from trunkplan.planner.timing import _toppra_times\n"
            "_toppra_times(np.linspace([0.0, 0.0], [0.1, 0.05], 5), 0.05, 0.2)\n"
            "assert 'matplotlib' not in sys.modules\n"
            "import matplotlib.pyplot as plt, toppra.algorithm.algorithm as a\n"
            "assert hasattr(plt, 'figure') and type(plt).__name__ == 'module'\n"
            "assert a.plt.figure is plt.figure\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


def test_warm_worker_loads_and_checks_the_folder_scenes():
    shipped = locations.shipped_scenes_dir()
    jobs._scenes.clear()
    checkers._DEFAULT.clear()
    try:
        warm_worker(str(shipped), str(locations.robots_dir(shipped)))
        assert gc.get_freeze_count() > 0  # what the warm-up made is out of the collector's way
    finally:
        gc.unfreeze()  # this is the test process, not a worker
    loaded = {Path(key[1]).stem for key in jobs._scenes if key[0] == "file"}
    valid = {"quad-curl", "fig1-hold-tip", "mesh-obstacles", "narrow-window"}
    assert valid <= loaded
    # the plan request's own lookup hits the warm cache: the same scene object, its checker built
    ref = {"kind": "file", "path": str(shipped / "quad-curl.yaml"), "robots_dir": str(locations.robots_dir(shipped))}
    scene = jobs._scene_in_worker(ref)
    assert any(entry[0] is scene for entry in checkers._DEFAULT._items.values())


def test_ready_answers_503_until_the_workers_are_warm(tmp_path):
    settings = Settings(scenes_dir=ROOT / "scenes", pool_size=1, warm_up=True)
    with TestClient(create_app(settings)) as client:
        first = client.get("/v1/health/ready")
        assert first.status_code == 503, first.text  # a worker takes seconds to import and warm up
        assert first.json()["code"] == "NOT_READY" and first.headers["Retry-After"] == "1"
        assert client.get("/v1/health").status_code == 200  # alive all the same
        deadline = time.monotonic() + 240
        while (r := client.get("/v1/health/ready")).status_code == 503 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert r.status_code == 200, r.text
        assert r.json()["status"] == "ready" and r.json()["workers"] == 1 and r.json()["warm_s"] > 0
        plan = client.post("/v1/plans", json={"scene": "quad-curl", "query": "turn-the-chain", "seed": 1})
        assert plan.status_code == 200 and plan.json()["status"] == "SUCCESS"


def test_workers_that_cannot_start_say_why_and_plans_are_refused_at_once(caplog):
    # workers that died warming up (here: an address-space bound too small to import OMPL) were
    # respawned every second without a reason, /v1/health/ready said "ready" and a plan waited
    # 120 s for a worker that never came
    import asyncio
    import logging

    from trunkplan.service.errors import Problem
    from trunkplan.service.routers.health import ready

    shipped = locations.shipped_scenes_dir()

    async def scenario():
        pool = jobs.PlanPool(1, 1, 1, memory_mb=256, warm=(str(shipped), str(locations.robots_dir(shipped))))
        pool.start()
        try:
            deadline = time.monotonic() + 120
            while pool.start_problem is None and time.monotonic() < deadline:
                await asyncio.sleep(0.1)
            assert pool.start_problem is not None
            assert "out of memory" in pool.start_problem and "256 MB" in pool.start_problem
            first = time.monotonic()
            while time.monotonic() - first < 3.0:
                assert not pool.ready
                await asyncio.sleep(0.2)
            with pytest.raises(Problem) as refused:
                ready(pool)
            assert refused.value.status == 503 and "out of memory" in refused.value.detail
            t0 = time.monotonic()
            with pytest.raises(Problem) as e:
                await pool.submit(time.sleep, 0, timeout=5)
            assert e.value.code == "PLANNER_UNAVAILABLE" and "out of memory" in e.value.detail
            assert time.monotonic() - t0 < 1.0  # at once, not after ACQUIRE_TIMEOUT_S
        finally:
            pool.shutdown()

    with caplog.at_level(logging.ERROR, logger="trunkplan.service"):
        asyncio.run(scenario())
    tries = [r.getMessage() for r in caplog.records if "could not start" in r.getMessage()]
    delays = [int(m.rsplit("retrying in ", 1)[1].split()[0]) for m in tries]
    assert tries and delays == [1, 2, 4, 8][:len(delays)], tries  # retried after 1, 2, 4 s: not every second


def test_ready_at_once_without_warm_up():
    with TestClient(create_app(Settings(scenes_dir=ROOT / "scenes", pool_size=1, warm_up=False))) as client:
        r = client.get("/v1/health/ready")
        assert r.status_code == 200 and r.json()["warm_s"] is None


def test_a_module_built_in_the_packages_pycache_is_used_not_built_again(tmp_path, monkeypatch):
    # the cache folder's order puts ~/.cache/trunkplan first: a module an administrator built in the
    # package's __pycache__ at install time was no longer found, and every user built their own
    import shutil as sh

    from trunkplan.planner import kernels

    if kernels.MODE != "aot":
        pytest.skip("no ahead-of-time module here (no C compiler): nothing to find")
    built = kernels.cache_dir() / (kernels.module_name() + kernels._suffix())
    if not built.is_file():
        built = kernels._built_elsewhere(kernels.module_name())
    assert built is not None and built.is_file()
    package = tmp_path / "site-packages" / "trunkplan" / "planner"
    (package / "__pycache__").mkdir(parents=True)
    sh.copy(kernels._SOURCE, package / "_kernels.py")  # the same source: the same module name
    sh.copy(built, package / "__pycache__" / built.name)
    monkeypatch.setattr(kernels, "_SOURCE", package / "_kernels.py")
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "empty-cache"))
    users = tmp_path / "empty-cache" / "trunkplan"
    assert kernels.cache_dir() == users  # where a build would go
    module = kernels._aot(users)
    assert module is not None and hasattr(module, "within_limits")
    assert not users.exists() or not any(users.iterdir())  # nothing built, no lock taken
