"""Cold start: what a one-shot ``trunkplan plan`` imports, and warm planning workers behind /v1/health/ready."""

import json
import subprocess
import sys
import time
from pathlib import Path

from fastapi.testclient import TestClient
from trunkplan import locations
from trunkplan.planner import checkers
from trunkplan.service import jobs
from trunkplan.service.app import create_app
from trunkplan.service.settings import Settings
from trunkplan.service.warmup import warm_worker

ROOT = Path(__file__).resolve().parents[1]
#: Only the service, the viewer, the store, the cluster backend and mesh scenes need these.
NOT_ON_PLAN_PATH = {"fastapi", "starlette", "uvicorn", "viser", "matplotlib", "sqlalchemy", "alembic", "ray",
                    "trimesh"}

RUN_PLAN = """
import contextlib, io, json, sys
from trunkplan.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    code = main(["plan", "quad-curl", "--json", "--seed", "1", "--time-limit", "30"])
print(json.dumps({"code": code, "status": json.loads(out.getvalue())["status"], "modules": sorted(sys.modules)}))
"""


def test_one_shot_plan_imports_only_what_it_needs():
    out = subprocess.run([sys.executable, "-c", RUN_PLAN], capture_output=True, text=True, timeout=300, check=True)
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    assert doc["code"] == 0 and doc["status"] == "SUCCESS", doc["status"]  # a real plan ran, time parameterized
    modules = set(doc["modules"])
    assert {"ompl", "fcl", "numba", "toppra", "trunkplan.planner.timing"} <= modules
    assert not {m for m in modules if m in NOT_ON_PLAN_PATH or m.split(".")[0] in NOT_ON_PLAN_PATH}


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
    warm_worker(str(shipped), str(locations.robots_dir(shipped)))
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


def test_ready_at_once_without_warm_up():
    with TestClient(create_app(Settings(scenes_dir=ROOT / "scenes", pool_size=1, warm_up=False))) as client:
        r = client.get("/v1/health/ready")
        assert r.status_code == 200 and r.json()["warm_s"] is None
