"""The collision benchmark runs, writes its JSON and reports agreement with its baseline (no timing asserted)."""

from __future__ import annotations

import json

from trunkplan.benchmarks import collision


def test_quick_benchmark_json(tmp_path, capsys):
    out = tmp_path / "collision.json"
    assert collision.main(["--quick", "--json", "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    assert printed["scene"]["obstacles"] == 20 and printed["scene"]["primitives"] == 19
    r = printed["results"]
    for key in ("validity_batched_per_s", "validity_single_per_s", "clearance_per_s", "baseline_validity_per_s"):
        assert r[key] > 0
    # the tube model is conservative: the baseline never finds contact where trunkplan says free
    assert printed["agreement"]["baseline_contact_but_free"] == 0
    assert printed["agreement"]["max_clearance_excess"] <= 0.0
