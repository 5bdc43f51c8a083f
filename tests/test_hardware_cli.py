"""``trunkplan execute``, ``trunkplan controller-sim`` and ``trunkplan bench streaming``."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from tests._stream_helpers import streaming as command_streaming
from trunkplan.benchmarks import streaming
from trunkplan.cli import main as cli
from trunkplan.formats import robot_from_mapping
from trunkplan.hardware.simcore import default_start


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demo")
    assert cli(["demo", str(folder), "--duration", "0.5"]) == 0
    return folder / "demo-trunk.yaml", folder / "plan-self-motion.json"


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    code = cli(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_execute_with_embedded_controller_json(capsys, demo):
    robot, plan = demo
    code, out, _ = run_cli(capsys, "execute", str(plan), "--robot", str(robot), "--json")
    record = json.loads(out)  # stdout holds exactly one JSON document
    assert code == 0
    assert (record["status"], record["code"]) == ("SUCCEEDED", "OK")
    assert record["setpoints_sent"] >= 51 - record["missed_deadlines"]
    for key in ("detail", "max_tracking_error", "duration", "setpoints_sent"):
        assert key in record
    assert record["controller"].startswith("tcp://127.0.0.1:")


def test_execute_uses_the_plans_own_robot_and_human_output(capsys, demo, tmp_path, monkeypatch):
    _, plan = demo
    monkeypatch.chdir(tmp_path)  # an empty working directory: no robot file anywhere near
    code, out, _ = run_cli(capsys, "execute", str(plan), "--rate-hz", "200")
    assert code == 0 and out.startswith("SUCCEEDED OK") and "at 200 Hz" in out, out


def test_execute_on_the_in_process_simulator_starts_it_at_the_plans_first_waypoint(capsys, tmp_path):
    # fig1's plan starts bent, 5 mm from the simulator's default posture: sim:// used to start there
    # and refuse it (START_STATE_MISMATCH), unlike the embedded controller
    plan = tmp_path / "plan.json"
    code, out, _ = run_cli(capsys, "plan", "fig1-hold-tip", "--query", "hold-tip-bend-section-2", "--seed", "1",
                           "--json")
    assert code == 0
    plan.write_text(out)
    doc = json.loads(out)
    first = np.array([[x["s"], x["kappa"], x["phi"]] for x in doc["trajectory"][0]["sections"]])
    robot = robot_from_mapping(doc["robot"])
    assert np.abs(first - default_start(robot)).max() > 1e-3  # the default posture is not the plan's start
    code, out, _ = run_cli(capsys, "execute", str(plan), "--controller", "sim://", "--json")
    record = json.loads(out)
    assert (code, record["status"], record["code"]) == (0, "SUCCEEDED", "OK"), record["detail"]
    assert record["controller"] == "sim://"


def test_execute_against_controller_sim_process(capsys, demo):
    robot, plan = demo
    proc = subprocess.Popen([sys.executable, "-m", "trunkplan.cli", "controller-sim", "--port", "0", "--robot",
                             str(robot), "--start-plan", str(plan), "--realtime-priority", "10"],
                            stdout=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip().rsplit(" ", 1)[1]
        code, out, _ = run_cli(capsys, "execute", str(plan), "--robot", str(robot), "--controller", url, "--json")
        assert code == 0 and json.loads(out)["status"] == "SUCCEEDED"
        # the controller now sits at the plan's last waypoint: running the plan again must not start
        code, out, _ = run_cli(capsys, "execute", str(plan), "--robot", str(robot), "--controller", url, "--json")
        record = json.loads(out)
        assert code == 1 and (record["status"], record["code"]) == ("FAILED", "START_STATE_MISMATCH")
    finally:
        proc.kill()
        proc.wait(5)


def test_execute_failures_exit_1(capsys, demo):
    robot, plan = demo
    code, out, _ = run_cli(capsys, "execute", str(plan), "--robot", str(robot), "--controller",
                           "tcp://127.0.0.1:9", "--json")
    record = json.loads(out)
    assert code == 1 and (record["status"], record["code"]) == ("FAILED", "COMMUNICATION_FAILURE")
    assert "cannot connect" in record["detail"]
    code, out, _ = run_cli(capsys, "execute", str(plan), "--robot", str(robot), "--controller", "tcp://127.0.0.1:9")
    assert code == 1 and "nothing was sent to the controller" in out and "of 0 at" not in out  # no zeros as counts


def test_execute_handshake_failure(capsys, demo, tmp_path):
    robot, plan = demo
    other = tmp_path / "other.yaml"
    other.write_text(robot.read_text().replace("name: demo-trunk", "name: octarm-vii"))
    proc = subprocess.Popen([sys.executable, "-m", "trunkplan.cli", "controller-sim", "--port", "0", "--robot",
                             str(other)], stdout=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip().rsplit(" ", 1)[1]
        code, out, _ = run_cli(capsys, "execute", str(plan), "--controller", url, "--json")
        record = json.loads(out)
        assert code == 1 and record["code"] == "HANDSHAKE_FAILED" and "octarm-vii" in record["detail"]
        assert "'demo-trunk' (robot hash" in record["detail"]
    finally:
        proc.kill()
        proc.wait(5)


def test_execute_on_a_busy_controller_is_a_communication_failure(capsys, demo):
    """A controller busy with another client says nothing of its robot: the link did not come up
    (COMMUNICATION_FAILURE), not HANDSHAKE_FAILED ("it drives another robot") with the plan's robot."""
    from trunkplan.formats import load_robot
    from trunkplan.hardware.sim import SimulatorThread

    robot, plan = demo
    with SimulatorThread(load_robot(robot)) as sim:
        sim.server.busy_wait_s = 0.1
        sim.server.handshake_timeout_s = 60.0  # the silent client keeps the slot however slow the machine
        with socket.create_connection(("127.0.0.1", int(sim.url.rsplit(":", 1)[1]))):  # the one client slot
            time.sleep(0.2)
            code, out, _ = run_cli(capsys, "execute", str(plan), "--robot", str(robot), "--controller", sim.url,
                                   "--json")
    record = json.loads(out)
    assert code == 1 and record["code"] == "COMMUNICATION_FAILURE", record
    assert "another client is connected" in record["detail"] and "the plan is for" not in record["detail"]


def test_execute_bad_input_exits_2(capsys, demo, tmp_path, monkeypatch):
    robot, plan = demo
    code, _, err = run_cli(capsys, "execute", str(tmp_path / "missing.json"))
    assert code == 2 and err.startswith("trunkplan execute: ") and "missing.json: plan file not found" in err
    monkeypatch.chdir(tmp_path)  # a relative path is named as typed, not as the absolute path it resolves to
    code, _, err = run_cli(capsys, "execute", "missing.json")
    assert code == 2 and err == "trunkplan execute: missing.json: plan file not found\n", err
    broken = tmp_path / "broken.json"
    doc = json.loads(plan.read_text())
    doc["trajectory"][3]["t"] = "soon"
    broken.write_text(json.dumps(doc))
    code, _, err = run_cli(capsys, "execute", str(broken))
    assert code == 2 and "broken.json: trajectory[3].t: Input should be a valid number, got 'soon'" in err
    code, _, err = run_cli(capsys, "execute", str(plan), "--robot", str(tmp_path / "none.yaml"))
    assert code == 2 and "none.yaml: file not found" in err
    code, _, err = run_cli(capsys, "execute", str(plan), "--controller", "udp://x")
    assert code == 2 and err.startswith("trunkplan execute: --controller: expected sim://... or tcp://..., got")
    failed = tmp_path / "failed.json"
    failed.write_text(json.dumps({**doc, "status": "PLANNING_FAILED", "trajectory": []}))
    code, _, err = run_cli(capsys, "execute", str(failed))
    assert code == 2 and "failed.json: status: the plan's status is PLANNING_FAILED" in err
    assert "only a SUCCESS plan" in err


def test_controller_sim_bad_robot_exits_2(capsys, tmp_path):
    code, _, err = run_cli(capsys, "controller-sim", "--robot", str(tmp_path / "x.yaml"), "--port", "0")
    assert code == 2 and err.startswith("trunkplan controller-sim: ") and "x.yaml: file not found" in err


def test_controller_sim_bad_start_exits_2_and_taken_port_exits_1(capsys, demo):
    robot, _ = demo
    code, _, err = run_cli(capsys, "controller-sim", "--robot", str(robot), "--port", "0", "--start", "[{\"s\": 1}]")
    assert code == 2 and err == "trunkplan controller-sim: --start: [0].kappa: required field is missing\n"
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        code, out, err = run_cli(capsys, "controller-sim", "--robot", str(robot), "--port", str(port))
    assert code == 1 and f"cannot listen on 127.0.0.1:{port}" in err and out == ""


@pytest.mark.parametrize("how", ["SIGINT", "SIGINT-inherited-ignored", "SIGTERM"])
def test_controller_sim_stops_on_a_signal(demo, how):
    robot, _ = demo
    sig = signal.SIGTERM if how == "SIGTERM" else signal.SIGINT
    preexec = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if how.endswith("ignored") else None
    proc = subprocess.Popen([sys.executable, "-m", "trunkplan.cli", "controller-sim", "--port", "0", "--robot",
                             str(robot)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=preexec)
    try:
        line = proc.stdout.readline()
        assert line.startswith("controller-sim: robot demo-trunk listening on tcp://127.0.0.1:"), line
        port = int(line.strip().rsplit(":", 1)[1])
        with socket.create_connection(("127.0.0.1", port), timeout=5):  # it serves
            pass
        proc.send_signal(sig)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_hardware_has_no_command_line():
    root = Path(__file__).resolve().parents[1] / "hardware"
    users = [p.name for p in root.glob("*.py") if "argparse" in p.read_text(encoding="utf-8")]
    assert users == []
    assert not (root / "cliargs.py").exists() and "__main__" not in (root / "sim.py").read_text()


def test_streaming_bench_json(capsys, tmp_path):
    out = tmp_path / "bench.json"
    assert streaming.main(["--rates", "100", "--duration", "0.3", "--json", "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    row = printed["results"][0]
    assert row["rate_hz"] == 100 and row["executor"]["period_ms"] == 10.0
    for who in ("executor", "baseline"):
        assert row[who]["sends"] > 20 and row[who]["latency_p50_ms"] > 0
    # the deadline grid does not drift; send-then-sleep drifts by its overhead every period
    assert abs(row["executor"]["drift_ms"]) < abs(row["baseline"]["drift_ms"])
    # the targets, goal / measured / the same run's baseline / met, recomputed from the results
    targets = {t["target"].split(" [")[0] + (" normal" if "normal" in t["target"] else ""): t
               for t in printed["targets"]}
    assert len(targets) == len(printed["targets"]) == 3
    jitter = targets["p99 send jitter at 100 Hz"]
    normal = targets["p99 send jitter at 100 Hz normal"]
    assert (normal["measured"], normal["baseline"]) == (row["executor_normal"]["jitter_p99_ms"],
                                                      row["baseline"]["jitter_p99_ms"])
    assert (jitter["measured"], jitter["baseline"]) == (row["executor"]["jitter_p99_ms"],
                                                      row["baseline"]["jitter_p99_ms"])
    assert jitter["met"] == (row["executor"]["jitter_p99_ms"] <= 2.0) == printed["target"]["met"]
    drift = targets["|drift| at 100 Hz"]
    assert (drift["measured"], drift["baseline"]) == (abs(row["executor"]["drift_ms"]),
                                                      abs(row["baseline"]["drift_ms"]))
    assert drift["met"] == (drift["measured"] < 10.0)
    text = streaming._table(printed).splitlines()
    assert text[-5].split() == ["target", "goal", "measured", "baseline", "met"]
    assert text[-2].startswith("p99 send jitter at 100 Hz [ms], normal priority")
    assert text[-2].split()[-1] in ("yes", "NO")


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


def test_a_terminated_bench_stops_the_servers_it_started(tmp_path):
    # `kill PID` of a bench left its controller-sim (bench service: its serve and trivial app)
    # running, adopted by init: SIGTERM now unwinds as Ctrl-C does
    bench = subprocess.Popen([sys.executable, "-m", "trunkplan.cli", "bench", "streaming", "--rates", "100",
                              "--duration", "30", "--out", str(tmp_path / "s.json")],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (kids := _children(bench.pid)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert kids, "the bench started no controller-sim"
        time.sleep(1.0)  # under way
        bench.send_signal(signal.SIGTERM)
        _, err = bench.communicate(timeout=30)
    finally:
        bench.kill()
    assert bench.returncode == 143, err
    assert err.strip().splitlines()[-1] == "trunkplan bench streaming: terminated (SIGTERM)", err
    assert "Traceback" not in err
    for sim in kids:  # gone: stopped by the bench, and reaped
        with pytest.raises(ProcessLookupError):
            for _ in range(100):
                os.kill(sim, 0)
                time.sleep(0.05)


def test_execute_no_realtime(capsys, demo):
    robot, plan = demo
    code, out, _ = run_cli(capsys, "execute", str(plan), "--robot", str(robot), "--json", "--no-realtime")
    record = json.loads(out)
    assert code == 0 and record["timing"]["realtime"] is False


def test_execute_refuses_out_of_limit_and_misfit_plans(capsys, demo, tmp_path):
    robot, plan = demo
    doc = json.loads(plan.read_text())
    doc["trajectory"][0]["sections"][0]["kappa"] = 9.0  # even the first waypoint is out of limits
    doc["trajectory"][0].pop("tip", None)  # (a tip the sections no longer have is refused on reading)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    code, out, _ = run_cli(capsys, "execute", str(bad), "--robot", str(robot), "--json")
    record = json.loads(out)
    assert code == 1 and (record["code"], record["setpoints_sent"]) == ("LIMIT_VIOLATION", 0)
    assert "waypoint 0: section 1: kappa = 9.0000" in record["detail"]
    for wp in doc["trajectory"]:
        wp["sections"] = wp["sections"][:2]
    bad.write_text(json.dumps(doc))
    code, out, err = run_cli(capsys, "execute", str(bad), "--json")
    assert code == 2 and out == ""  # the plan reader refuses it: the plan's robot has 3 sections
    assert "bad.json: trajectory[0].sections: expected 3 sections (the robot has 3), got 2" in err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_cancels_an_execution_and_its_record_is_printed(tmp_path, sig):
    """Ctrl-C (or SIGTERM) during `execute`: the execution is canceled (the controller holds), its
    record is printed, and the exit code is the signal's (130 / 143); it used to end with no record."""
    from trunkplan.formats import load_robot
    from trunkplan.hardware.sim import SimulatorThread

    assert cli(["demo", str(tmp_path), "--duration", "8"]) == 0
    plan = tmp_path / "plan-self-motion.json"
    start = [[q["s"], q["kappa"], q["phi"]] for q in json.loads(plan.read_text())["trajectory"][0]["sections"]]
    # a controller of the test's own, so that the signal comes once setpoints arrive, however long the
    # command takes to start on a loaded machine (a fixed 2.5 s wait could come before streaming)
    with SimulatorThread(load_robot(tmp_path / "demo-trunk.yaml"), start) as sim:
        with command_streaming(["execute", str(plan), "--controller", sim.url, "--json"], sim) as proc:
            proc.send_signal(sig)
            out, err = proc.communicate(timeout=30)
        assert sim.core.stats.holds  # the controller was told to hold
    assert proc.returncode == 128 + sig, err
    record = json.loads(out)
    assert (record["status"], record["code"]) == ("CANCELED", "CANCELED"), record
    assert record["detail"].endswith(f"(by {signal.Signals(sig).name})")
    assert record["setpoints_sent"] < record["setpoints_planned"]
    assert "Traceback" not in err


def test_execute_says_how_many_setpoints_it_skipped(capsys):
    """A run that woke up whole periods late skipped their setpoints: the human line says how many
    (a count below the plan's is otherwise read as dropped commands), and is silent when none."""
    from trunkplan.cli.execute import _report
    from trunkplan.hardware.executor import Code, ExecutionRecord, Status

    record = ExecutionRecord(status=Status.SUCCEEDED, code=Code.OK, detail="trajectory executed", rate_hz=100.0,
                             setpoints_sent=132, setpoints_planned=136, missed_deadlines=5, duration=1.36,
                             expected_duration=1.35)
    assert _report(record, False) == 0
    assert "setpoints sent 132 of 136 (5 skipped: whole periods late) at 100 Hz" in capsys.readouterr().out
    record.missed_deadlines = 0
    _report(record, False)
    out = capsys.readouterr().out
    assert "setpoints sent 132 of 136 at 100 Hz" in out and "skipped" not in out


def test_a_paused_executor_does_not_blame_the_controller(tmp_path):
    """`execute` paused (SIGSTOP) for 0.6 s mid-stream: on resuming it sees no feedback for 600 ms
    and stops; the controller was fine all along (its own watchdog held the trunk), and the record
    said "controller stalled". It says that this process did not run (or, should the feedback
    reader run first, the controller's own watchdog fault)."""
    from trunkplan.formats import load_robot
    from trunkplan.hardware.sim import SimulatorThread

    assert cli(["demo", str(tmp_path), "--duration", "8"]) == 0
    plan = tmp_path / "plan-self-motion.json"
    start = [[q["s"], q["kappa"], q["phi"]] for q in json.loads(plan.read_text())["trajectory"][0]["sections"]]
    with SimulatorThread(load_robot(tmp_path / "demo-trunk.yaml"), start) as sim, \
            command_streaming(["execute", str(plan), "--controller", sim.url, "--json"], sim) as proc:
        proc.send_signal(signal.SIGSTOP)
        time.sleep(0.6)
        proc.send_signal(signal.SIGCONT)
        out, err = proc.communicate(timeout=30)
    record = json.loads(out)
    assert record["status"] == "FAILED" and "controller stalled" not in record["detail"], record
    assert ("this process did not run for" in record["detail"]
            or (record["code"] == "CONTROLLER_FAULT" and "WATCHDOG" in record["detail"])), record
