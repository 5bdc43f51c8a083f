import json
import subprocess
import sys


def test_bench_kinematics_quick_writes_json(tmp_path):
    out = tmp_path / "k.json"
    proc = subprocess.run(
        [sys.executable, "-m", "trunkplan.cli", "bench", "kinematics", "--quick", "--json", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    printed = json.loads(proc.stdout)  # --json: stdout is one JSON document
    saved = json.loads(out.read_text())
    assert printed["rows"] == saved["rows"]
    cases = [r["case"] for r in saved["rows"]]
    assert "solve (checked)" in cases and "baseline: DLS on 9 parameters" in cases
    assert "baseline: plain numpy per call" in cases
    closed = saved["rows"][0]
    assert closed["max_tip_error_m"] < 1e-9
    batch = next(r for r in saved["rows"] if r["case"].startswith("solve_many"))
    assert batch["valid_fraction"] == 1.0


def test_cli_rejects_unknown_command():
    proc = subprocess.run([sys.executable, "-m", "trunkplan.cli", "frobnicate"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "invalid choice" in proc.stderr
