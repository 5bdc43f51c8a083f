"""Quick runs of the direction and point-cloud benchmarks through the CLI (real processes)."""

import json
import subprocess
import sys


def run_bench(name, tmp_path):
    out = tmp_path / f"{name}.json"
    proc = subprocess.run(
        [sys.executable, "-m", "trunkplan.cli", "bench", name, "--quick", "--json", "--out", str(out)],
        capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data == json.loads(out.read_text()) | {"time": data["time"]}
    return {r.get("case", r.get("method")): r for r in data["rows"]}, data["targets"]


def test_bench_direction_quick(tmp_path):
    rows, targets = run_bench("direction", tmp_path)
    closed = rows["closed form, count=1"]
    assert closed["goals"] == 100 and closed["success_rate"] >= 0.99
    assert closed["max_tip_error_m"] < 1e-9 and closed["within_limit_share"] == 1.0
    base = next(r for k, r in rows.items() if k.startswith("baseline"))
    assert base["goals"] == 20
    assert any(t["target"].startswith("speed-up") for t in targets)


def test_bench_pointcloud_quick(tmp_path):
    rows, targets = run_bench("pointcloud", tmp_path)
    verdicts = rows["verdicts vs oracle"]
    assert verdicts["agreement_outside_bound"] == 1.0 and verdicts["clearance_above_truth"] == 0
    assert verdicts["fast_path_equals_full"]
    assert rows["validity (is_valid_many), octree chunks"]["per_second"] > 0
