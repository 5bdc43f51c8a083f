"""``trunkplan check`` and ``trunkplan scenes check|import|export`` from the command line."""

from __future__ import annotations

import json
from pathlib import Path

import yaml
from trunkplan.cli import main
from trunkplan.formats import PlanResult, Waypoint, load_robot

SCENES = Path(__file__).resolve().parents[1] / "scenes"
STRAIGHT = '[{"s":0.38,"kappa":0,"phi":0},{"s":0.35,"kappa":0,"phi":0},{"s":0.33,"kappa":0,"phi":0}]'


def test_check_json_one_result_a_posture(capsys):
    short, hit = "[[0.30,0,0],[0.28,0,0],[0.26,0,0]]", "[[0.45,0,0],[0.42,0,0],[0.36,0,0]]"
    rc = main(["check", str(SCENES / "error-cases.yaml"), "--sections", f"[{short}, {hit}]", "--json"])
    out = capsys.readouterr().out
    data = json.loads(out)  # stdout holds the JSON document and nothing else
    assert rc == 1 and len(data) == 2
    assert data[0] == {"within_limits": True, "in_collision": False, "self_collision": False,
                       "min_clearance": data[0]["min_clearance"], "nearest_obstacle": "block", "section": 3}
    assert data[0]["min_clearance"] > 0
    assert data[1]["in_collision"] and data[1]["nearest_obstacle"] == "block" and data[1]["min_clearance"] < 0


def test_check_sections_file_and_plan_trajectory(tmp_path, capsys):
    robot = load_robot("octarm-vi")
    plan = PlanResult("SUCCESS", "", "posture", "none", robot,
                      trajectory=[Waypoint(t, None, json.loads(STRAIGHT)) for t in (0.0, 1.0)]).to_dict()
    f = tmp_path / "plan.json"
    f.write_text(json.dumps(plan))
    assert main(["check", str(SCENES / "fig1-hold-tip.yaml"), "--sections-file", str(f), "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)) == 2
    assert main(["check", str(SCENES / "fig1-hold-tip.yaml"), "--sections", STRAIGHT]) == 0
    table = capsys.readouterr().out
    assert "ball" in table  # the table names the nearest obstacle
    assert "min_clearance [m]" in table  # the unit is text (rich read "[m]" as markup and dropped it)


def test_check_bad_input_exits_2(tmp_path, capsys):
    scene = str(SCENES / "fig1-hold-tip.yaml")
    assert main(["check", scene, "--sections", "[1, 2", "--json"]) == 2
    assert main(["check", scene, "--sections", '[{"s": 0.3}]', "--json"]) == 2
    assert main(["check", scene, "--sections", "[[0.38,0,0]]", "--json"]) == 2  # one section for a 3-section robot
    assert main(["check", str(tmp_path / "none.yaml"), "--sections", STRAIGHT]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "expected 3" in captured.err and "file not found" in captured.err
    # a bad section is named at its own index (it used to make the list a list of postures: "[0][0]: …")
    for text, said in (('[[0.38,0,0],[0.35,0,0],[0.33,"x",0]]', "--sections: [2].kappa: Input should be a valid "
                        "number, got 'x'"), ("[[0.38,0,0],[0.35,0,0],[0.33,0,0,1]]",
                                             "--sections: [2]: expected [s, kappa, phi], got 4 numbers")):
        assert main(["check", scene, "--sections", text, "--json"]) == 2
        assert capsys.readouterr().err.strip().endswith(said)


def test_scenes_check_shipped_folder(capsys):
    assert main(["scenes", "check", str(SCENES), "--no-plan", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and not report["planned"]
    kinds = [f["kind"] for f in report["files"]]
    assert kinds.count("robot") == 3 and kinds.count("scene") >= 8


def test_scenes_check_reports_bad_files(tmp_path, capsys):
    (tmp_path / "robots").mkdir()
    good = yaml.safe_load((SCENES / "fig1-hold-tip.yaml").read_text())
    good["queries"][0]["start"]["sections"][0]["s"] = 0.2  # below s_min: implausible for a SUCCESS query
    (tmp_path / "implausible.yaml").write_text(yaml.safe_dump(good))
    (tmp_path / "broken.yaml").write_text("format: trunkplan-scene/1\nname: x\nrobot: octarm-vi\nobstacles: 3\n")
    (tmp_path / "robots" / "r.yaml").write_text("format: trunkplan-robot/1\nname: other\nsections: []\n")
    assert main(["scenes", "check", str(tmp_path), "--no-plan"]) == 1
    out = capsys.readouterr().out
    assert "broken.yaml: obstacles:" in out
    assert "query hold-tip-bend-section-2: start posture is outside the section limits" in out
    assert "r.yaml: sections:" in out
    assert "1 of 3 files ok" not in out and "0 of 3 files ok" in out
    assert main(["scenes", "check", str(tmp_path / "absent")]) == 2


def test_scenes_import_export(tmp_path, capsys):
    out = tmp_path / "x.scene"
    assert main(["scenes", "export", str(SCENES / "narrow-window.yaml"), "--out", str(out)]) == 0
    assert out.read_text().startswith("narrow-window\n* wall-bottom\n")
    n = out.read_text().count("\n* ")  # the objects written
    assert capsys.readouterr().err == f"wrote {out} ({n} obstacles)\n"
    assert main(["scenes", "import", str(out), "--robot", "octarm-vi", "--out", str(tmp_path / "s" / "w.yaml")]) == 0
    assert capsys.readouterr().err == f"wrote {tmp_path / 's' / 'w.yaml'} ({n} obstacles)\n"
    # a MoveIt file whose scene would not read back is refused before anything is written
    lines = out.read_text().splitlines()
    lines[6] = "1e300 1.2 0.66"  # the first box's size
    huge = tmp_path / "huge.scene"
    huge.write_text("\n".join(lines) + "\n")
    assert main(["scenes", "import", str(huge), "--robot", "octarm-vi", "--out", str(tmp_path / "h" / "h.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"trunkplan scenes import: {huge}: obstacles[0].") and "not valid" in err, err
    assert not (tmp_path / "h").exists()
    # a robot of the user's own, beside the scene it becomes (robots/ of its folder): still imported
    lab = tmp_path / "lab"
    (lab / "robots").mkdir(parents=True)
    text = (SCENES / "robots" / "octarm-vi.yaml").read_text().replace("name: octarm-vi", "name: lab-arm", 1)
    (lab / "robots" / "lab-arm.yaml").write_text(text)
    assert main(["scenes", "import", str(out), "--robot", str(lab / "robots" / "lab-arm.yaml"),
                 "--out", str(lab / "s.yaml")]) == 0, capsys.readouterr().err
    assert main(["check", str(lab / "s.yaml"), "--sections", STRAIGHT]) == 0
    capsys.readouterr()
    assert main(["check", str(tmp_path / "s" / "w.yaml"), "--sections", STRAIGHT, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["nearest_obstacle"].startswith("wall")
    bad = tmp_path / "bad.scene"
    bad.write_text("s\n* a\n1\nplane\n0 0 1 0\n")
    assert main(["scenes", "import", str(bad), "--robot", "octarm-vi", "--out", str(tmp_path / "b.yaml")]) == 2
    # what cannot be read or written is one line and exit 2, never a traceback
    capsys.readouterr()
    garbage = tmp_path / "garbage.bin"
    garbage.write_bytes(bytes(range(128, 256)))
    assert main(["scenes", "import", str(garbage), "--robot", "octarm-vi", "--out", str(tmp_path / "g.yaml")]) == 2
    assert capsys.readouterr().err.endswith("garbage.bin: not a MoveIt .scene file: not UTF-8 text\n")
    afile = tmp_path / "afile"
    afile.write_text("")
    assert main(["scenes", "export", str(SCENES / "narrow-window.yaml"), "--out", str(afile / "x.scene")]) == 2
    assert capsys.readouterr().err.startswith(f"trunkplan scenes: --out: cannot write {afile / 'x.scene'}: ")
    assert main(["scenes", "import", str(out), "--robot", "octarm-vi", "--out", str(afile / "w.yaml")]) == 2
    assert capsys.readouterr().err.startswith(f"trunkplan scenes: --out: cannot write {afile / 'w.yaml'}: ")
