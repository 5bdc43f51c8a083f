"""Quick runs of the startup and store benchmarks through the CLI (real processes): every target
row is goal / measured / the same run's baseline / met, and met agrees with the goal."""

import json
import math
import subprocess
import sys

import pytest


def run_bench(tmp_path, *args):
    out = tmp_path / "bench.json"
    cmd = [sys.executable, "-m", "trunkplan.cli", "bench", *args, "--quick", "--json", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data == json.loads(out.read_text())
    return data, {r["case"]: r for r in data["rows"]}, {t["target"]: t for t in data["targets"]}


def holds(goal: str, value: float) -> bool:
    """Whether ``value`` meets a goal written as '<= 2.0 ms' or '>= 10000'."""
    op, number = goal.split()[:2]
    number = float(number)
    return {"<=": value <= number, ">=": value >= number, "<": value < number, ">": value > number}[op]


def test_bench_startup_quick_measures_the_one_shot_plan_against_python(tmp_path):
    data, rows, targets = run_bench(tmp_path, "startup", "--no-serve")
    base = rows["python -c pass (baseline)"]
    cached = next(r for c, r in rows.items() if c.endswith("--json (scene cached)"))
    assert 0 < base["wall_s"] < cached["wall_s"]
    assert cached["ratio"] == pytest.approx(cached["wall_s"] / base["wall_s"])
    for name, t in targets.items():
        assert set(t) >= {"target", "goal", "measured", "met"}, name
        if isinstance(t["measured"], float):
            assert t["met"] == holds(t["goal"], t["measured"]), name
            assert t["baseline"] == base["wall_s"], name
    heavy = next(t for n, t in targets.items() if n.startswith("heavy packages"))
    assert heavy["met"] == (heavy["measured"] == "none")
    imports = [r for c, r in rows.items() if c.startswith("import ") and c != "import (all modules)"]
    assert imports and all(0 <= r["share"] <= 1 for r in imports)


def test_bench_store_quick_sqlite_against_a_dict(tmp_path):
    data, rows, targets = run_bench(tmp_path, "store", "--no-postgres")
    assert "postgresql: not measured (--no-postgres)" in rows  # said in the table, not only in the JSON
    base, sqlite = rows["per plan: dict (baseline)"], rows["per plan: sqlite"]
    assert sqlite["added_p50_ms"] == pytest.approx(sqlite["p50_ms"] - base["p50_ms"])
    assert rows["log throughput: sqlite"]["rows"] == data["log_rows"]
    for name, t in targets.items():
        assert math.isfinite(t["measured"]) and t["met"] == holds(t["goal"], t["measured"]), name
    assert targets["SQLite added per plan p50"]["baseline"] == base["p50_ms"]
    assert targets["sqlite: 500 Hz sender jitter p99"]["baseline"] == rows["500 Hz sender: no store (baseline)"][
        "jitter_p99_ms"]
