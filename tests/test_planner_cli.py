"""``trunkplan plan`` and ``trunkplan bench planning`` through the installed console script."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TRUNKPLAN = Path(sys.executable).with_name("trunkplan")
FIG1 = ROOT / "scenes" / "fig1-hold-tip.yaml"
ERRORS = ROOT / "scenes" / "error-cases.yaml"


def _run(*args, timeout=120):
    return subprocess.run([str(TRUNKPLAN), *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def test_plan_json_prints_only_the_result():
    p = _run("plan", str(FIG1), "--query", "hold-tip-bend-section-2", "--seed", "4", "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)  # the whole of stdout is one JSON document
    assert doc["status"] == "SUCCESS" and doc["mode"] == "self_motion"
    assert doc["metrics"]["max_tip_error"] <= 1e-3
    assert "leaked" not in p.stderr  # nanobind's exit report is not shown to users


def test_ompl_prints_no_error_line_for_a_case_trunkplan_handles():
    # AORRTC's paths often hold goal states only: OMPL printed "Error: AORRTC: Zero-length path
    # found" with its build path (/project/src/ompl/...) on every such plan, which trunkplan mends
    p = _run("plan", str(FIG1), "--planner", "AORRTC", "--seed", "1", "--json")
    assert p.returncode == 0 and json.loads(p.stdout)["status"] == "SUCCESS"
    assert "Error" not in p.stderr and "/project" not in p.stderr and ".cpp" not in p.stderr, p.stderr


def test_plan_seed_reproduces_and_summary_is_human():
    a = json.loads(_run("plan", str(FIG1), "--seed", "2", "--json").stdout)
    b = json.loads(_run("plan", str(FIG1), "--seed", "2", "--json").stdout)
    assert a["trajectory"] == b["trajectory"]
    p = _run("plan", str(FIG1), "--seed", "2")
    assert p.returncode == 0
    assert "SUCCESS" in p.stdout and "waypoints" in p.stdout


@pytest.mark.parametrize("args", [("plan", str(FIG1), "--seed", "2"), ("scenes", "check", "--no-plan", "--json")],
                         ids=["plan", "scenes-check-json"])
def test_a_reader_that_left_ends_the_command_quietly(args):
    """``trunkplan plan SCENE | head -1``: the reader may go before the command writes. No
    traceback, no "Exception ignored" at exit; the status of a command SIGPIPE ended (141), not
    1, which says the task failed."""
    import os

    read, write = os.pipe()
    os.close(read)  # gone before the first write: every write fails (EPIPE), deterministically
    try:
        p = subprocess.run([str(TRUNKPLAN), *args], stdout=write, stderr=subprocess.PIPE, text=True, timeout=120,
                           cwd=ROOT)
    finally:
        os.close(write)
    assert p.returncode == 141, p.stderr
    assert "Traceback" not in p.stderr and "Exception ignored" not in p.stderr and "BrokenPipe" not in p.stderr


def test_plan_exit_codes():
    failed = _run("plan", str(ERRORS), "--query", "unreachable-tip", "--json")
    assert failed.returncode == 1
    assert json.loads(failed.stdout)["status"] == "NO_IK_SOLUTION"
    missing = _run("plan", str(ROOT / "scenes" / "no-such-scene.yaml"))
    assert missing.returncode == 2 and "no-such-scene" in missing.stderr
    bad_query = _run("plan", str(FIG1), "--query", "nope")
    assert bad_query.returncode == 2 and "nope" in bad_query.stderr
    bad_planner = _run("plan", str(FIG1), "--planner", "Dijkstra")
    assert bad_planner.returncode == 2 and "RRTConnect" in bad_planner.stderr


def test_bench_planning_writes_ompl_logs_that_ompl_reads(tmp_path):
    p = _run(
        "bench",
        "planning",
        "--runs",
        "2",
        "--planners",
        "RRTConnect",
        "--only",
        "fig1-hold-tip.hold",
        "--out",
        str(tmp_path),
        "--json",
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    methods = {r["method"] for r in doc["results"]}
    assert methods == {"redundancy", "baseline-3nD"}
    logs = list(tmp_path.glob("*.log"))
    assert len(logs) == 1
    from ompl._benchmark_statistics import readBenchmarkLog

    db = tmp_path / "planning.db"
    readBenchmarkLog(str(db), [str(logs[0])], False)
    con = sqlite3.connect(db)
    names = {r[0] for r in con.execute("SELECT name FROM plannerConfigs")}
    assert names == {"redundancy_RRTConnect", "baseline-3nD_RRTConnect"}
    runs = con.execute("SELECT COUNT(*), SUM(solved) FROM runs").fetchone()
    assert runs[0] == 4
    ours = [r for r in doc["results"] if r["method"] == "redundancy"][0]
    assert runs[1] >= 2 * ours["success_rate"]  # at least our solved runs are recorded as solved


def test_scenes_check_says_what_each_query_planned_and_names_shipped_files_within_their_folder(tmp_path):
    import shutil

    shutil.copy(FIG1, tmp_path / "fig1.yaml")
    shutil.copy(ERRORS, tmp_path / "errors.yaml")
    p = subprocess.run([str(TRUNKPLAN), "scenes", "check", "."], capture_output=True, text=True, timeout=300,
                       cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    lines = p.stdout.splitlines()
    assert lines[0].startswith("ok   errors.yaml") and "ok   fig1.yaml  robot octarm-vi" in p.stdout
    assert "       query hold-tip-bend-section-2: SUCCESS, as expected" in lines
    assert "       query unreachable-tip: NO_IK_SOLUTION, as expected" in lines
    assert "       query live-ball-crossing: not planned (a live query: trunkplan live)" in lines
    assert lines[-1] == "2 of 2 files ok"
    # the shipped scenes (no DIR), from a folder elsewhere: named within the scenes folder, no install path
    p = subprocess.run([str(TRUNKPLAN), "scenes", "check", "--no-plan"], capture_output=True, text=True,
                       timeout=300, cwd=tmp_path)
    assert p.returncode == 0 and "ok   robots/octarm-vi.yaml  robot octarm-vi, 3 sections" in p.stdout.splitlines()
    assert "ok   fig1-hold-tip.yaml" in p.stdout and "query " not in p.stdout  # nothing planned, nothing said


@pytest.mark.parametrize("flag", ["--no-plan", None])
def test_scenes_check_runs_the_queries(flag):
    args = ["scenes", "check", "--json"] + ([flag] if flag else [])
    p = _run(*args, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    doc = json.loads(p.stdout)
    assert doc["ok"] and doc["planned"] is (flag is None)
