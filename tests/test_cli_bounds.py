"""Every number a command line takes is bounded: out of range is one line naming the option, exit 2.

(Found by a new user's walkthrough: each of these used to end in a traceback, or to run on.)
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from trunkplan.cli import main as cli

PLAN = ["plan", "fig1-hold-tip", "--query", "hold-tip-bend-section-2"]


@pytest.mark.parametrize("argv, option", [
    (PLAN + ["--seed", "-1"], "--seed"),
    (PLAN + ["--seed", "-1", "--attempts", "2"], "--seed"),
    (PLAN + ["--seed", "99999999999999999999999"], "--seed"),
    (PLAN + ["--attempts", "9"], "--attempts"),
    (PLAN + ["--attempts", "100000", "--time-limit", "1"], "--attempts"),
    (PLAN + ["--time-limit", "inf"], "--time-limit"),
    (PLAN + ["--time-limit", "nan"], "--time-limit"),
    (PLAN + ["--time-limit", "1e9"], "--time-limit"),
    (["controller-sim", "--port", "99999"], "--port"),
    (["controller-sim", "--port", "0", "--rate-hz", "0"], "--rate-hz"),
    (["controller-sim", "--port", "0", "--rate-hz", "-5"], "--rate-hz"),
    (["controller-sim", "--port", "0", "--tau", "-1"], "--tau"),
    (["controller-sim", "--port", "0", "--tau", "nan"], "--tau"),
    (["controller-sim", "--port", "0", "--watchdog-ms", "-1"], "--watchdog-ms"),
    (["controller-sim", "--port", "0", "--robot", "nope"], "--robot"),
    (["controller-sim", "--port", "0", "--realtime-priority", "0"], "--realtime-priority"),
    (["controller-sim", "--port", "0", "--realtime-priority", "500"], "--realtime-priority"),
    (["controller-sim", "--port", "0", "--start", ""], "--start"),  # an unset shell variable: not "no start"
    (["live", "fig1-hold-tip", "--time-limit", "inf"], "--time-limit"),
    (["live", "fig1-hold-tip", "--time-limit", "1e9"], "--time-limit"),
    (["demo", "never-written", "--duration", "inf"], "--duration"),
    (["demo", "never-written", "--duration", "1e9"], "--duration"),
    (["render", "fig1-hold-tip", "--out", "never.png", "--solution-space", "--angles", "100000"], "--angles"),
    (["render", "fig1-hold-tip", "--out", "never.png", "--solution-space", "--slices", "100000"], "--slices"),
    (["render", "fig1-hold-tip", "--out", "never.png", "--slices", "0"], "--slices"),
    (["render", "fig1-hold-tip", "--out", "never.png", "--frames", "100000"], "--frames"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else v)
def test_out_of_range_options_are_one_line_and_exit_2(capsys, argv, option, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # (what a command would write, had it run, lands here)
    assert cli(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert option in err
    assert str(tmp_path) not in err  # a name stays a name: "--robot nope" is not a path of the working folder


def test_the_cli_and_the_api_take_the_same_number_of_attempts():
    from trunkplan.planner.plan import MAX_ATTEMPTS
    from trunkplan.service.schemas import PlanRequest

    field = PlanRequest.model_fields["attempts"]
    assert [m.le for m in field.metadata if hasattr(m, "le")] == [MAX_ATTEMPTS]


def test_the_largest_seed_plans_with_every_attempt(capsys):
    from trunkplan.planner.plan import MAX_SEED

    assert cli(PLAN + ["--seed", str(MAX_SEED), "--attempts", "2", "--json"]) == 0
    assert '"status": "SUCCESS"' in capsys.readouterr().out


def test_controller_sim_warns_off_loopback_only():
    from trunkplan.cli.serve import is_loopback  # what controller-sim asks, as serve does

    assert all(is_loopback(h) for h in ("127.0.0.1", "127.0.0.2", "::1", "localhost"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "::", "10.1.2.3", "example.org"))


def test_live_refuses_a_rate_the_controllers_watchdog_would_fault(capsys):
    # at 1 Hz the run "succeeded" with 4 setpoints, 3 watchdog faults recovered and a replan rate of 99 kHz
    assert cli(["live", "fig1-hold-tip", "--rate-hz", "1", "--time-limit", "5"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err == ("trunkplan live: --rate-hz: 1 Hz sends a setpoint every 1000 ms, and the "
                                 "controller's watchdog is 100 ms: at least 20 Hz\n"), err


def test_files_nested_too_deeply_are_one_line(tmp_path, capsys, monkeypatch):
    # json and PyYAML recurse: 100 000 levels were a RecursionError traceback for every command reading a file
    monkeypatch.chdir(tmp_path)
    Path("deep.json").write_text("[" * 100_000 + "]" * 100_000)
    Path("deep.yaml").write_text("format: trunkplan-scene/1\nname: deep\nrobot: octarm-vi\na: "
                                 + "[" * 1000 + "]" * 1000 + "\n")
    for argv, source, kind in ((["execute", "deep.json"], "deep.json", "JSON"),
                               (["check", "fig1-hold-tip", "--sections-file", "deep.json"], "deep.json", "JSON"),
                               (["check", "fig1-hold-tip", "--sections", "[" * 5000 + "]" * 5000], "--sections",
                                "JSON"),
                               (["plan", "deep.yaml"], "deep.yaml", "YAML")):
        assert cli(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.endswith(f"{source}: not {kind}: nested too deeply (more than 64 levels)\n"), err
        assert len(err.splitlines()) == 1, err


def test_a_robot_whose_tube_would_need_millions_of_capsules_is_refused(tmp_path, capsys):
    # within every bound of a robot file (20 m, 1000 1/m, radius × curvature < 1), it once asked numpy
    # for 41.8 GiB of self-contact pairs
    section = {"length": [0.1, 20], "max_curvature": 1000, "radius": 0.0001}
    doc = {"format": "trunkplan-scene/1", "name": "big", "obstacles": [], "queries": [],
           "robot": {"format": "trunkplan-robot/1", "name": "big", "sections": [section] * 3}}
    folder = tmp_path / "d"
    folder.mkdir()
    (folder / "big.yaml").write_text(json.dumps(doc))
    assert cli(["check", str(folder / "big.yaml"), "--sections", "[[10, 0.1, 0], [10, 0.1, 0], [10, 0.1, 0]]"]) == 2
    err = capsys.readouterr().err
    assert "sections[0]: the collision tube would need 211956 capsules" in err and len(err.splitlines()) == 1, err
    assert cli(["scenes", "check", str(folder), "--no-plan"]) == 1  # the file fails; the folder check goes on
    out = capsys.readouterr().out
    assert "FAIL" in out and "robot.sections[0]: the collision tube would need" in out, out


def test_check_refuses_a_plan_for_another_robot_or_without_waypoints(tmp_path, capsys):
    # it judged another robot's postures against the scene's robot (41 rows of "yes"), and a failed
    # plan's empty trajectory as "0 postures, all valid" (exit 0); the viewer and render refuse both
    from trunkplan.hardware.demo import write_demo

    _, plan = write_demo(tmp_path / "demo", 1.0)
    assert cli(["check", "fig1-hold-tip", "--sections-file", str(plan)]) == 2
    err = capsys.readouterr().err
    assert "robot_hash: the plan is for 'demo-trunk'" in err and "the scene's robot is 'octarm-vi'" in err, err
    assert cli(["plan", "error-cases", "--query", "unreachable-tip", "--json"]) == 1
    (tmp_path / "fail.json").write_text(capsys.readouterr().out)
    assert cli(["check", "error-cases", "--sections-file", str(tmp_path / "fail.json")]) == 2
    assert "trajectory: empty (status NO_IK_SOLUTION" in capsys.readouterr().err


def test_a_robot_file_or_a_plan_given_as_a_scene_says_so_first(tmp_path, capsys):
    from trunkplan.hardware.demo import write_demo

    robot, plan = write_demo(tmp_path / "demo", 1.0)
    assert cli(["plan", str(robot)]) == 2
    assert "format: expected trunkplan-scene/1, got 'trunkplan-robot/1': this is not a scene file" in \
        capsys.readouterr().err
    assert cli(["check", str(plan), "--sections", "[[0.3, 0, 0]]"]) == 2
    assert "format: missing: this is a plan document, not a scene file" in capsys.readouterr().err


def test_scenes_import_does_not_overwrite_the_file_it_reads(tmp_path, capsys):
    moveit = tmp_path / "shelf.scene"
    assert cli(["scenes", "export", "fig1-hold-tip", "--out", str(moveit)]) == 0
    before = moveit.read_text()
    assert cli(["scenes", "import", str(moveit), "--robot", "octarm-vi", "--out", str(moveit)]) == 2
    assert "--out" in capsys.readouterr().err and moveit.read_text() == before


@pytest.mark.parametrize("address, words", [
    ("bogus", "--ray: 'bogus' is not auto, HOST:PORT or ray://HOST:PORT"),
    ("127.0.0.1:1", "cannot connect to the Ray cluster at 127.0.0.1:1 (--ray)"),
    ("127.0.0.1:99999", "--ray: '127.0.0.1:99999': the port must be 1..65535"),
    ("env:garbage", "RAY_ADDRESS: 'garbage' is not auto"),  # from the environment: named as such
])
def test_a_bad_ray_address_is_one_line_in_seconds(capsys, monkeypatch, address, words):
    # "bogus" was a ValueError traceback; an address where nothing listens hung for minutes
    import time

    if address.startswith("env:"):
        monkeypatch.setenv("RAY_ADDRESS", address.removeprefix("env:"))
        address = "auto"
    t0 = time.monotonic()
    assert cli(["scenes", "check", "--ray", address]) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err and time.monotonic() - t0 < 30, err


@pytest.mark.parametrize("argv, command, unknown", [
    (PLAN + ["--qurey", "x"], "plan", "--qurey x"),
    (["serve", "--prot", "18777"], "serve", "--prot 18777"),
    (["scenes", "check", "--bogus"], "scenes check", "--bogus"),
    (["db", "status", "--bogus"], "db status", "--bogus"),
])
def test_a_mistyped_option_gets_its_commands_usage(capsys, argv, command, unknown):
    """``trunkplan plan SCENE --qurey x``: the command's usage and name, as for an option's bad
    value, not the top level's ``usage: trunkplan [-h] COMMAND ...``."""
    with pytest.raises(SystemExit) as stop:
        cli(argv)
    err = capsys.readouterr().err
    assert stop.value.code == 2
    assert err.startswith(f"usage: trunkplan {command} ") and "COMMAND ..." not in err, err
    assert err.endswith(f"trunkplan {command}: error: unrecognized arguments: {unknown}\n"), err


def test_a_shipped_scene_named_by_its_name_is_named_so_in_errors(capsys):
    """``trunkplan scenes export shelf-scan``: the error names ``shelf-scan.yaml``, not where the
    package is installed; a path the user typed is kept as typed."""
    from trunkplan.locations import scenes_dir

    assert cli(["scenes", "export", "shelf-scan"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("trunkplan scenes export: shelf-scan.yaml: obstacles: obstacle 'scan' is a point cloud"), err
    assert str(scenes_dir()) not in err
    typed = str(scenes_dir() / "shelf-scan.yaml")
    assert cli(["scenes", "export", typed]) == 2
    assert capsys.readouterr().err.startswith(f"trunkplan scenes export: {typed}: obstacles: ")


def test_demo_says_when_it_replaces_its_files(capsys, tmp_path):
    assert cli(["demo", str(tmp_path / "d")]) == 0
    first = capsys.readouterr().out
    assert first.startswith("wrote ") and "replacing" not in first
    (tmp_path / "d" / "mine.txt").write_text("kept")
    assert cli(["demo", str(tmp_path / "d")]) == 0
    assert capsys.readouterr().out.rstrip().endswith("(replacing the demo-trunk.yaml and plan-self-motion.json there)")
    assert (tmp_path / "d" / "mine.txt").read_text() == "kept"


def test_a_robot_the_tube_cannot_hold_is_named_in_the_scene_and_first_needs_attempts(capsys, tmp_path):
    """A robot whose collision tube would need 63 681 capsules was named "thin: sections[0]";
    it is the scene file's robot.sections[0]. `--first` without `--attempts N` did nothing."""
    scene = tmp_path / "caps.yaml"
    scene.write_text("format: trunkplan-scene/1\nname: caps\nrobot:\n  format: trunkplan-robot/1\n  name: thin\n"
                     "  sections:\n    - {length: [0.1, 19.0], max_curvature: 900.0, radius: 0.0001}\n"
                     "queries:\n  - {name: q, mode: posture, goal: {tip: [0.1, 0.0, 0.9]}}\n")
    for argv in (["check", str(scene), "--sections", "[[0.38, 0, 0]]"], ["plan", str(scene)]):
        assert cli(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"trunkplan {argv[0]}: {scene}: robot.sections[0]: the collision tube would need "), err
    assert cli(PLAN + ["--first"]) == 2
    assert capsys.readouterr().err.startswith("trunkplan plan: --first: picks among parallel attempts")


@pytest.mark.parametrize("argv, option, words", [
    (["render", "fig1-hold-tip", "--out", "never.png", "--link-scales", "1,2"], "--link-scales", "--solution-space"),
    (["render", "fig1-hold-tip", "--out", "never.png", "--tip", "0.1,0,0.9"], "--tip", "--solution-space"),
    (["render", "fig1-hold-tip", "--out", "never.png", "--slices", "4"], "--slices", "--solution-space"),
    (["render", "fig1-hold-tip", "--out", "never.png", "--angles", "48"], "--angles", "--solution-space"),
    (["executions", "list", "--plan-id", "p" * 100], "--plan-id", "1..64 characters"),
    (["view", "fig1-hold-tip", "--live", "--plan", "never.json"], "--plan", "not with --live"),
    (["execute", "never.json", "--controller", "tcp://[::1:5"], "--controller", "IPv6 address in brackets"),
])
def test_an_option_that_would_do_nothing_or_is_malformed_is_refused(capsys, tmp_path, monkeypatch, argv, option, words):
    """Options given where they do nothing (a solution space's without --solution-space), an id
    longer than any, a URL whose IPv6 bracket is not closed (read as [::1]:5 before)."""
    monkeypatch.setenv("TRUNKPLAN_DATA_DIR", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    if argv[0] in ("execute", "view"):  # a plan file that exists: what is wrong is the option
        assert cli(["demo", str(tmp_path / "d")]) == 0
        argv = [str(tmp_path / "d" / "plan-self-motion.json") if a == "never.json" else a for a in argv]
        capsys.readouterr()
    assert cli(argv) == 2
    err = capsys.readouterr().err
    assert f": {option}: " in err and words in err, err
    assert not (tmp_path / "never.png").exists()


def test_serve_refuses_ray_options_without_the_ray_planner():
    import subprocess
    import sys

    for extra in (["--ray-actors", "5"], ["--ray-address", "127.0.0.1:1"]):
        p = subprocess.run([sys.executable, "-m", "trunkplan.cli", "serve", "--port", "1", *extra],
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and p.stderr == (f"trunkplan serve: {extra[0]}: plans run on a Ray cluster only "
                                                  "with --planner ray\n"), p.stderr


@pytest.mark.parametrize("url", ["notaurl", "ftp://h", "http://:80", "http://h:99999", "http://h x"])
def test_serve_refuses_a_public_url_that_is_no_url(url):
    """--public-url is where another process sends clients (a 409's owner): it must be one."""
    from pydantic import ValidationError
    from trunkplan.service.settings import Settings

    with pytest.raises(ValidationError, match="expected http://HOST"):
        Settings(public_url=url)
    assert Settings(public_url="https://planner.lab:8443/").public_url == "https://planner.lab:8443/"


def test_a_ray_address_where_something_else_listens_is_given_up_in_bounded_time(tmp_path):
    # an HTTP server's port: ray.init retried for minutes (still at it after 400 s); here the bound is 3 s
    import socket
    import subprocess
    import sys
    import time

    pytest.importorskip("ray", reason="the [ray] extra is not installed")
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    port = server.getsockname()[1]
    code = ("import sys, trunkplan.cluster.sweep as s\n"
            "s.CONNECT_TIMEOUT_S = 3.0\n"
            "try:\n"
            f"    s.connect('127.0.0.1:{port}', '--ray')\n"
            "except s.ClusterUnreachable as e:\n"
            "    print(e)\n"
            "    sys.exit(2)\n")
    t0 = time.monotonic()
    try:
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    finally:
        server.close()
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert f"cannot connect to the Ray cluster at 127.0.0.1:{port} (--ray): no answer as a Ray cluster within 3 s" \
        in p.stdout
    assert time.monotonic() - t0 < 60
