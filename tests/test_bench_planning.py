"""``trunkplan bench planning``: no work is bad input, and the OMPL logs are what Planner Arena needs."""

from __future__ import annotations

import json
import math
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
from trunkplan import locations
from trunkplan.benchmarks.planning import Cell, Run, Settings, write_ompl_log

TRUNKPLAN = Path(sys.executable).with_name("trunkplan")
STATISTICS = Path(sys.executable).with_name("ompl_benchmark_statistics")  # the script the ompl wheel ships
SHIPPED = locations.shipped_scenes_dir()


def _run(*args, cwd, timeout=120):
    return subprocess.run([str(TRUNKPLAN), *args], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def _database(logs: list[Path], db: Path) -> sqlite3.Connection:
    """Planner Arena's database, built by OMPL's own ompl_benchmark_statistics from the logs."""
    assert STATISTICS.is_file(), "the ompl wheel ships ompl_benchmark_statistics"
    p = subprocess.run([str(STATISTICS), *map(str, logs), "-d", str(db)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr
    return sqlite3.connect(db)


@pytest.mark.parametrize("case", ["missing", "empty", "no-match", "only-infeasible"])
def test_bench_planning_without_work_exits_2_and_says_why(tmp_path, case):
    scenes = tmp_path / "scenes"
    extra = []
    if case != "missing":
        scenes.mkdir()
    if case == "no-match":
        shutil.copy(SHIPPED / "fig1-hold-tip.yaml", scenes)
        extra = ["--only", "no-such-query"]
    if case == "only-infeasible":  # every query of error-cases expects a failure: nothing to benchmark
        shutil.copy(SHIPPED / "error-cases.yaml", scenes)
    out = tmp_path / "out"
    given = "scenes" if case == "missing" else str(scenes)  # a relative path is named as typed
    p = _run("bench", "planning", "--scenes", given, "--out", str(out), "--json", *extra, cwd=tmp_path)
    assert p.returncode == 2, p.stdout + p.stderr
    assert p.stdout == ""  # no empty table, no "results": []
    assert not out.exists()
    message = p.stderr.strip().splitlines()[-1]
    assert message.startswith("trunkplan bench planning: error: ")
    expected = {"missing": "no such folder", "empty": "no scene files", "no-match": "matching --only no-such-query",
                "only-infeasible": "no feasible query"}[case]
    assert expected in message and "Traceback" not in p.stderr
    if case == "missing":
        assert message.endswith("--scenes: scenes: no such folder") and str(tmp_path) not in p.stderr


def test_bench_planning_bad_scene_file_and_bad_options_exit_2(tmp_path):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    (scenes / "broken.yaml").write_text("format: trunkplan-scene/1\nname: broken\nrobot: octarm-vi\nqueries: 3\n")
    p = _run("bench", "planning", "--scenes", str(scenes), "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert p.returncode == 2 and "broken.yaml" in p.stderr and "queries" in p.stderr
    assert "Traceback" not in p.stderr
    for bad, word in ((["--planners", ","], "--planners"), (["--runs", "0"], "--runs"),
                      (["--time-limit", "0"], "--time-limit"), (["--planners", "Dijkstra"], "Dijkstra")):
        p = _run("bench", "planning", "--quick", *bad, "--out", str(tmp_path / "out"), cwd=tmp_path)
        assert p.returncode == 2 and word in p.stderr, (bad, p.stderr)


def test_scenes_check_on_an_empty_folder_exits_2(tmp_path):
    p = _run("scenes", "check", str(tmp_path), cwd=tmp_path)
    assert p.returncode == 2
    assert "no robot or scene files" in p.stderr
    (tmp_path / "robots").mkdir()
    assert _run("scenes", "check", str(tmp_path), "--json", cwd=tmp_path).returncode == 2


def _cell(method: str, runs: list[Run]) -> Cell:
    return Cell("open-space", "q", "goal", "octarm-vi", "RRTConnect", method, runs)


def test_ompl_log_never_holds_inf_and_missing_values_are_missing(tmp_path):
    inf = math.inf
    runs = [Run("SUCCESS", 0.1, 0.5, inf, 1e-9), Run("TIMED_OUT", 1.0, None, None, None),
            Run("SUCCESS", 0.2, 0.6, 0.05, 2e-9)]
    settings = Settings(planners=("RRTConnect",), runs=3, time_limit=1.0, out=tmp_path)
    with_clear, without = tmp_path / "a.log", tmp_path / "b.log"
    write_ompl_log(with_clear, "a", [_cell("redundancy", runs)], settings, 1.5, clearance=True)
    write_ompl_log(without, "b", [_cell("redundancy", runs)], settings, 1.5, clearance=False)
    for log in (with_clear, without):
        assert "inf" not in log.read_text().lower().replace("info", "")
    assert "min_clearance" not in without.read_text()
    con = _database([with_clear, without], tmp_path / "p.db")
    cols = [r[1] for r in con.execute("PRAGMA table_info(runs)")]
    assert "min_clearance" in cols  # from a.log
    rows = con.execute("SELECT e.name, r.solved, r.status, r.path_length, r.min_clearance, r.max_tip_error "
                       "FROM runs r JOIN experiments e ON r.experimentid = e.id ORDER BY r.id").fetchall()
    assert rows[:3] == [("a", 1, 0, 0.5, None, 1e-9), ("a", 0, 2, None, None, None), ("a", 1, 0, 0.6, 0.05, 2e-9)]
    assert [r[4] for r in rows[3:]] == [None, None, None]  # b.log has no clearance at all
    assert con.execute("SELECT runcount FROM experiments").fetchall() == [(3,), (3,)]


def test_ompl_log_refuses_planners_of_different_run_counts(tmp_path):
    settings = Settings(out=tmp_path)
    cells = [_cell("redundancy", [Run("SUCCESS", 0.1, 0.5, 0.1, 0.0)] * 2),
             _cell("baseline-3nD", [Run("SUCCESS", 0.1, 0.5, 0.1, 0.0)])]
    with pytest.raises(ValueError, match="run count"):
        write_ompl_log(tmp_path / "x.log", "x", cells, settings, 1.0)


def test_a_run_past_its_time_limit_is_unsolved():
    late = Run("SUCCESS", 1.2, 0.5, 0.1, 1e-9).within(1.0)
    assert (late.status, late.solved, late.path_length, late.min_clearance) == ("TIMED_OUT", False, None, None)
    on_time = Run("SUCCESS", 0.9, 0.5, 0.1, 1e-9)
    assert on_time.within(1.0) is on_time
    failed = Run("NO_IK_SOLUTION", 2.0, None, None, None)
    assert failed.within(1.0) is failed


def test_bench_planning_logs_real_counts_settings_and_the_time_limit(tmp_path):
    """A scene without obstacles, fewer baseline runs, a time limit the baseline cannot keep.

    2 ms: the baseline's numerical IK alone (scipy least_squares) takes longer on any machine, so
    late runs exist however fast or loaded the machine is.
    """
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    shutil.copy(SHIPPED / "singular-configurations.yaml", scenes)  # robot by name: the shipped robots folder
    out = tmp_path / "out"
    limit = 0.002
    p = _run("bench", "planning", "--scenes", "scenes", "--only", "fig9-flat-triangle", "--planners", "RRTConnect",
             "--runs", "3", "--baseline-runs", "2", "--time-limit", str(limit), "--out", "out", "--json",
             cwd=tmp_path, timeout=300)
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert {(r["method"], r["runs"]) for r in doc["results"]} == {("redundancy", 3), ("baseline-3nD", 2)}
    assert all(r["median_min_clearance"] is None for r in doc["results"])  # no obstacles: no finite clearance
    logs = sorted(out.glob("*.log"))
    assert [x.name for x in logs] == ["singular-configurations.fig9-flat-triangle.baseline-3nD.log",
                                      "singular-configurations.fig9-flat-triangle.log"]
    for log in logs:
        text = log.read_text()
        assert "inf" not in text.lower().replace("info", "") and "nan" not in text.lower()
        assert "min_clearance" not in text
    con = _database(logs, tmp_path / "planning.db")
    counts = dict(con.execute("SELECT name, runcount FROM experiments"))
    assert counts == {"singular-configurations.fig9-flat-triangle": 3,
                      "singular-configurations.fig9-flat-triangle.baseline-3nD": 2}
    per_planner = dict(con.execute("SELECT p.name, COUNT(*) FROM runs r JOIN plannerConfigs p ON r.plannerid = p.id "
                                   "GROUP BY p.name"))
    assert per_planner == {"redundancy_RRTConnect": 3, "baseline-3nD_RRTConnect": 2}
    for name, text in con.execute("SELECT name, settings FROM plannerConfigs"):
        settings = dict(line.strip(";").split(" = ") for line in text.split("\n") if " = " in line)
        assert settings["planner"] == "RRTConnect" and settings["time_limit"] == f"{limit:g}"
        assert settings["method"] == name.split("_")[0] and settings["range"] == "0"
        assert settings["objective"] == "length"
    success = con.execute("SELECT value FROM enums WHERE name = 'status' AND description = 'SUCCESS'").fetchone()[0]
    runs = con.execute("SELECT time, solved, status FROM runs").fetchall()
    assert all(t <= limit for t, solved, _ in runs if solved)  # solved means solved within the limit
    late = [(solved, status) for t, solved, status in runs if t > limit]
    assert late, "the baseline (numerical IK, search, finishing) takes longer than 2 ms"
    assert all(not solved and status != success for solved, status in late)
    # the targets, recomputed from the results: fig9 is octarm-vi self_motion, 2 ms no run can keep
    ours, base = ([r for r in doc["results"] if r["method"] == m][0] for m in ("redundancy", "baseline-3nD"))
    rows = {r["target"].split(" (")[0].split(",")[0]: r for r in doc["targets"]}
    assert set(rows) == {"RRTConnect runs solved within 1 s", "worst median time", "baseline median / ours"}
    within = rows["RRTConnect runs solved within 1 s"]
    assert within["measured"] == ours["success_within_1s"] and within["baseline"] == base["success_within_1s"]
    assert within["met"] is (ours["success_within_1s"] >= 0.99)
    worst = rows["worst median time"]
    assert "self_motion on octarm-vi" in worst["target"] and worst["goal"] == "<= 0.1 s"
    assert "the baseline's worst: singular-configurations.fig9-flat-triangle" in worst["target"]
    assert within["goal"] == ">= 0.99"  # the unit of its measured value, a fraction
    assert (worst["measured"], worst["baseline"]) == (ours["median_time"], base["median_time"])
    assert worst["met"] is (ours["median_time"] <= 0.1)
    ratio = rows["baseline median / ours"]
    assert ratio["measured"] == pytest.approx(base["median_time"] / ours["median_time"])
    assert ratio["met"] is (ratio["measured"] >= 5 or ours["success_rate"] >= base["success_rate"] + 0.05)


def test_planner_settings_are_ompls_parameters():
    from trunkplan.benchmarks.planning import ompl_planner_params

    # OMPL's documented defaults
    assert ompl_planner_params("RRT") == {"range": "0", "goal_bias": "0.05", "intermediate_states": "0"}
    kpiece = ompl_planner_params("KPIECE1")
    assert (kpiece["border_fraction"], kpiece["goal_bias"], kpiece["min_valid_path_fraction"]) == ("0.9", "0.05", "0.2")
    assert ompl_planner_params("RRTstar")["rewire_factor"] == "1.1"
