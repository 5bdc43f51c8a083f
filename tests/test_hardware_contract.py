"""One contract suite, run against every controller backend (tcp:// over a real socket to the
asyncio simulated controller, and the in-process sim://)."""

from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, replace

import numpy as np
import pytest
from trunkplan.formats import robot_hash
from trunkplan.hardware.controller import BACKENDS, Controller, backend, controller_from_url
from trunkplan.hardware.demo import START, example_robot, self_motion
from trunkplan.hardware.errors import ConnectionLost, ControllerFault, HandshakeError, LimitViolation, WatchdogTimeout
from trunkplan.hardware.executor import Code, ExecutionConfig, Executor, Status
from trunkplan.hardware.model import OctArmModel
from trunkplan.hardware.protocol import ControllerState
from trunkplan.hardware.sim import SimulatorThread
from trunkplan.hardware.simcore import SimCore
from trunkplan.kinematics import ActuatorSpec, Robot, Section, forward

ROBOT = example_robot()
START_Q = np.array(START)
WATCHDOG = 0.1
#: The executions below keep the default tolerances but wait up to 1 s for feedback (the default:
#: 200 ms at these rates). The tcp:// rig's simulated controller shares this process, and its
#: interpreter lock, with the executor, and a loaded CI machine stalls the two together for 200 ms
#: at times (a remote controller is not stalled with the executor). What a stall does is tested in
#: tests/test_hardware_faults.py, with a controller that goes silent.
CONFIG = ExecutionConfig(feedback_timeout=1.0)


def eventually(predicate, timeout: float = 1.0) -> bool:
    """Poll ``predicate`` (the controller sees frames a moment after they are sent)."""
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            return False
        time.sleep(0.001)
    return True


@dataclass
class Rig:
    controller: Controller
    core: SimCore


@pytest.fixture(params=sorted(BACKENDS))
def make_rig(request):
    made: list = []

    def make(robot: Robot = ROBOT, start=START_Q, *, controller_robot: Robot | None = None, **core) -> Rig:
        core.setdefault("watchdog_s", WATCHDOG)
        if request.param == "tcp":
            sim = SimulatorThread(controller_robot or robot, start, realtime_priority=10, **core).start()
            made.append(sim)
            ctl = controller_from_url(sim.url, robot)
            rig = Rig(ctl, sim.core)
        else:
            ctl = controller_from_url("sim://", robot, start=start, realtime_priority=10, **core)
            rig = Rig(ctl, ctl.core)
            if controller_robot is not None:  # a controller configured for another robot
                rig.core = ctl.core = SimCore(controller_robot, start, **core)
        made.append(ctl)
        return rig

    yield make
    for thing in reversed(made):
        (thing.close if isinstance(thing, Controller) else thing.stop)()


def test_backends_come_from_a_static_table_without_import_cycles():
    assert set(BACKENDS) == {"tcp", "sim"}
    for scheme in BACKENDS:
        cls = backend(scheme)
        assert issubclass(cls, Controller) and cls.scheme == scheme
    assert type(controller_from_url("sim://", ROBOT)).scheme == "sim"
    with pytest.raises(ValueError, match=r"expected sim://\.\.\. or tcp://\.\.\., got"):
        controller_from_url("udp://x:1", ROBOT)
    with pytest.raises(ValueError, match="tcp://HOST:PORT"):
        controller_from_url("tcp://localhost", ROBOT)
    # a fresh interpreter: the table imports no backend, and each backend module imports on its own
    probe = ("import sys\n"
             "import trunkplan.hardware.controller as c\n"
             "assert not {'trunkplan.hardware.tcp', 'trunkplan.hardware.inprocess'} & set(sys.modules)\n"
             "import trunkplan.hardware.tcp, trunkplan.hardware.inprocess\n"
             "assert c.backend('tcp') is sys.modules['trunkplan.hardware.tcp'].TcpController\n")
    subprocess.run([sys.executable, "-c", probe], check=True, timeout=120)
    for module in ("trunkplan.hardware.tcp", "trunkplan.hardware.inprocess"):
        subprocess.run([sys.executable, "-c", f"import {module}"], check=True, timeout=120)


def test_handshake_and_feedback_at_the_control_rate(make_rig):
    rig = make_rig(rate_hz=200.0)
    with rig.controller as ctl:
        hello = ctl.controller_hello
        assert (hello.robot, hello.n_sections, hello.n_actuators) == ("demo-trunk", 3, 3)
        assert hello.robot_hash == robot_hash(ROBOT)
        assert (hello.rate_hz, hello.watchdog_s) == (200.0, WATCHDOG)
        first = ctl.wait_feedback(time.monotonic(), 1.0)
        frames: list = []
        ctl.add_feedback_listener(frames.append)
        time.sleep(0.25)
        ctl.remove_feedback_listener(frames.append)
        last = ctl.latest_feedback()
        assert last.seq > first.seq
        # the rate by the controller's own clock: the median interval of its frames (a loaded machine
        # makes it skip a tick now and then, which leaves a few long gaps, not a shorter median)
        stamps = np.array([f.timestamp_ns for f in frames], dtype=float) / 1e9
        assert len(stamps) > 20
        assert 1 / 200 * 0.9 < np.median(np.diff(stamps)) < 1 / 200 * 1.1
        assert last.state == ControllerState.IDLE
        np.testing.assert_allclose(last.sections, START_Q, atol=1e-12)  # encoders see the start posture
        np.testing.assert_allclose(last.lengths, ctl.model.lengths_from_sections(START_Q), atol=1e-15)


def test_setpoint_is_tracked_with_first_order_dynamics(make_rig):
    rig = make_rig(tau=0.02)
    with rig.controller as ctl:
        model = ctl.model
        target_q = START_Q.copy()
        target_q[:, 0] += 0.01
        target = model.lengths_from_sections(target_q)
        start = model.lengths_from_sections(START_Q)
        # the 10 time constants count from when the controller has the target (acknowledged), not
        # from this thread's clock: a loaded machine can delay the first setpoint's arrival
        first = ctl.send_setpoint(model.pressures_from_lengths(target))
        assert eventually(lambda: (f := ctl.latest_feedback()) is not None and f.ack_seq >= first, 2.0)
        t_end = time.monotonic() + 0.2
        while time.monotonic() < t_end:  # keep streaming so the watchdog stays quiet
            seq = ctl.send_setpoint(model.pressures_from_lengths(target))
            time.sleep(0.01)
        fb = ctl.wait_feedback(time.monotonic(), 1.0)
        assert fb.ack_seq == seq and fb.state == ControllerState.TRACKING
        # 10 time constants: within e^-10 of the 10 mm step
        np.testing.assert_allclose(fb.lengths, target, atol=0.01 * np.exp(-9) + 1e-12)
        assert np.all(np.abs(fb.lengths - start) > 0.009)
        np.testing.assert_allclose(fb.sections[:, 0], target_q[:, 0], atol=1e-5)
        assert len(ctl.latencies) > 5 and max(ctl.latencies) < 0.05


def test_hold_stops_where_the_trunk_is(make_rig):
    rig = make_rig(tau=0.2, watchdog_s=0.5)  # the hold must come before the watchdog, even on a busy machine
    with rig.controller as ctl:
        target_q = START_Q.copy()
        target_q[:, 0] += 0.02
        ctl.send_setpoint(ctl.model.pressures_from_lengths(ctl.model.lengths_from_sections(target_q)))
        time.sleep(0.03)
        ctl.hold()
        held = ctl.wait_feedback(time.monotonic() + 0.01, 1.0)
        time.sleep(0.6)  # past the watchdog: none fires after a hold
        later = ctl.wait_feedback(time.monotonic(), 1.0)
        assert later.state == ControllerState.HOLDING and ctl.fault is None
        np.testing.assert_allclose(later.lengths, held.lengths, atol=1e-6)
        assert np.all(later.sections[:, 0] < target_q[:, 0] - 0.005)  # stopped part way


def test_out_of_limit_setpoint_is_never_sent(make_rig):
    rig = make_rig()
    with rig.controller as ctl:
        p = np.full((3, 3), 400.0)
        p[2, 1] = 850.0
        with pytest.raises(LimitViolation, match=r"section 3 actuator 2 \(210°\): pressure 850.0 kPa"):
            ctl.send_setpoint(p)
        with pytest.raises(ValueError, match=r"expected shape \(3, 3\)"):
            ctl.send_setpoint(np.zeros((3, 2)))
        time.sleep(0.02)
        assert rig.core.stats.setpoints_received == 0


def test_handshake_refused_for_another_robot(make_rig):
    other = Robot("octarm-vii", ROBOT.sections, ROBOT.actuators)
    rig = make_rig(robot=other, controller_robot=ROBOT)
    with pytest.raises(HandshakeError, match="drives 'demo-trunk'.*not 'octarm-vii'"):
        rig.controller.open()
    assert rig.controller.lost is not None


def test_close_is_idempotent_and_final(make_rig):
    rig = make_rig()
    ctl = rig.controller.open()
    ctl.close()
    ctl.close()
    with pytest.raises(ConnectionLost):
        ctl.send_setpoint(np.full((3, 3), 300.0))
    with pytest.raises(Exception, match="closed"):
        ctl.open()


def test_watchdog_fires_when_the_adapter_stops_sending(make_rig):
    rig = make_rig()
    with rig.controller as ctl:
        p = ctl.model.pressures_from_lengths(ctl.model.lengths_from_sections(START_Q))
        for _ in range(5):
            time.sleep(0.01)
            ctl.send_setpoint(p)
        t_stop = time.monotonic()
        deadline = t_stop + 1.0
        while ctl.fault is None and time.monotonic() < deadline:
            time.sleep(0.002)
        fired = time.monotonic() - t_stop
        assert isinstance(ctl.fault, WatchdogTimeout) and ctl.fault.code == "WATCHDOG"
        # when it fired, by the controller's own clock (the time it says it had no setpoint); the
        # test's clock, read after a preemptible send, bounds it loosely
        import re

        late = float(re.search(r"no setpoint for (\d+) ms", str(ctl.fault)).group(1))
        assert WATCHDOG * 1e3 <= late < WATCHDOG * 1e3 * 2, str(ctl.fault)
        assert WATCHDOG * 0.5 < fired < 1.0
        assert ctl.wait_feedback(time.monotonic(), 1.0).state == ControllerState.FAULTED
        with pytest.raises(ControllerFault, match="WATCHDOG"):
            ctl.send_setpoint(p)
        ctl.reset()  # a new handshake clears it
        ctl.send_setpoint(p)


# --- executor against every backend -----------------------------------------------------------
TRAJ = self_motion(ROBOT, swing=0.4, duration=0.4, waypoints=21, back=False)


def test_execution_succeeds_and_reaches_the_goal(make_rig):
    rig = make_rig()
    events = []
    with rig.controller as ctl:
        record = Executor(ctl, config=CONFIG).execute(TRAJ, rate_hz=200, on_event=events.append)
        assert (record.status, record.code) == (Status.SUCCEEDED, Code.OK), record.detail
        assert record.setpoints_planned == round(TRAJ[-1]["t"] * 200) + 1
        assert record.setpoints_sent >= record.setpoints_planned - record.missed_deadlines  # late ones skipped
        assert eventually(lambda: rig.core.stats.setpoints_applied == record.setpoints_sent)
        assert 0 < record.max_tracking_error < 0.005
        # deadline grid: the sends sit on their slots, however long the run (no accumulated drift)
        sends = record.send_times
        slots = len(sends) - 1 + record.missed_deadlines
        late = record.send_lateness
        assert len(late) == len(sends) and min(late) >= 0
        # on the grid, a send that finds its slot passed skips to the next one, so the lateness does not
        # grow over the run: the best of the last ten is within a period of the best of the first ten.
        # (Not an absolute bound: on a loaded machine every wake-up can come 6-12 ms late, one full run
        # here.) Send-then-sleep adds each send's own time to the next: 20 ms or more by the end.
        assert min(late[-10:]) < min(late[:10]) + 0.005, (late[:10], late[-10:])
        # the lateness is measured from the grid: every send's slot is a whole number of periods
        # after the first's, in order, the last one `slots` periods after it
        grid = (np.asarray(sends) - late - (sends[0] - late[0])) * 200
        np.testing.assert_allclose(grid, np.round(grid), atol=1e-6)
        assert np.all(np.diff(np.round(grid)) >= 1) and round(grid[-1]) == slots
        assert record.timing["lateness_max_ms"] == pytest.approx(1e3 * max(late))
        assert record.timing["lateness_p50_ms"] <= record.timing["lateness_p99_ms"] <= record.timing["lateness_max_ms"]
        assert record.final_error <= 0.002
        # the tip the encoders imply is where the plan puts it (self-motion: the tip never moved)
        final = [dict(zip(("s", "kappa", "phi"), q, strict=True)) for q in ctl.latest_feedback().sections]
        tip = forward(final, ROBOT.dead_lengths).tip
        np.testing.assert_allclose(tip, TRAJ[-1]["tip"], atol=0.005)
        moved = ctl.model.lengths_from_sections(np.array([[q["s"], q["kappa"], q["phi"]]
                                                          for q in TRAJ[-1]["sections"]]))
        assert np.max(np.abs(moved - ctl.model.lengths_from_sections(START_Q))) > 0.003  # it did move
        assert eventually(lambda: rig.core.stats.holds), "the executor holds at the end"
    kinds = [e["type"] for e in events]
    assert kinds[0] == "status" and kinds[-1] == "final" and "progress" in kinds
    assert events[-1]["record"]["status"] == "SUCCEEDED"


def test_500_hz_works(make_rig):
    rig = make_rig()
    with rig.controller as ctl:
        record = Executor(ctl, config=CONFIG).execute(TRAJ, rate_hz=500)
        assert (record.status, record.code) == (Status.SUCCEEDED, Code.OK), record.detail
        assert record.setpoints_sent >= record.setpoints_planned - record.missed_deadlines


def test_start_posture_mismatch(make_rig):
    away = START_Q.copy()
    away[1, 0] += 0.02
    rig = make_rig(start=away)
    with rig.controller as ctl:
        record = Executor(ctl, config=CONFIG).execute(TRAJ, rate_hz=100)
    assert (record.status, record.code) == (Status.FAILED, Code.START_STATE_MISMATCH)
    assert "mm from the first waypoint at section 2" in record.detail
    assert record.setpoints_sent == 0 and rig.core.stats.setpoints_received == 0


def test_a_start_within_the_length_tolerance_but_far_away_is_refused(make_rig):
    # every section bent a little more the same way: each actuator within 5 mm of the first
    # waypoint's lengths, the tip centimetres away (the controller would go there unchecked)
    model = OctArmModel(ROBOT)
    bent = START_Q.copy()
    bent[:, 1] += 0.2
    lengths = np.abs(model.lengths_from_sections(bent) - model.lengths_from_sections(START_Q)).max()
    tip = np.linalg.norm(forward([Section(*q) for q in bent], ROBOT.dead_lengths).tip
                         - forward([Section(*q) for q in START_Q], ROBOT.dead_lengths).tip)
    assert lengths < CONFIG.start_tolerance and tip > 2 * CONFIG.start_position_tolerance, (lengths, tip)
    rig = make_rig(start=bent)
    with rig.controller as ctl:
        record = Executor(ctl, config=CONFIG).execute(TRAJ, rate_hz=100)
    assert (record.status, record.code) == (Status.FAILED, Code.START_STATE_MISMATCH), record.detail
    assert "start position tolerance 10.0 mm" in record.detail and "at the tip" in record.detail
    assert record.setpoints_sent == 0 and rig.core.stats.setpoints_received == 0


def test_out_of_limit_trajectory_is_refused_whole(make_rig):
    rig = make_rig()
    bad = [dict(wp, sections=[dict(q) for q in wp["sections"]]) for wp in TRAJ]
    bad[7]["sections"][2]["kappa"] = 9.0
    with rig.controller as ctl:
        record = Executor(ctl, config=CONFIG).execute(bad, rate_hz=100)
    assert (record.status, record.code) == (Status.FAILED, Code.LIMIT_VIOLATION)
    assert "waypoint 7: section 3: kappa = 9.0000" in record.detail
    assert record.setpoints_sent == 0 and rig.core.stats.setpoints_received == 0


def test_a_rate_too_slow_for_the_controllers_watchdog_is_refused_before_anything_moves(make_rig):
    rig = make_rig()
    with rig.controller as ctl:
        watchdog = ctl.controller_hello.watchdog_s
        slow = 1.5 / watchdog  # a setpoint every 2/3 of the watchdog: a late one would fault WATCHDOG
        record = Executor(ctl, config=CONFIG).execute(TRAJ, rate_hz=slow)
        assert (record.status, record.code) == (Status.FAILED, Code.INVALID_TRAJECTORY)
        assert "watchdog" in record.detail and f"at least {math.ceil(2 / watchdog)} Hz" in record.detail
        assert record.setpoints_sent == 0 and rig.core.stats.setpoints_received == 0
        bound = Executor(ctl, config=CONFIG).execute(TRAJ, rate_hz=2 / watchdog)
        assert bound.status == Status.SUCCEEDED  # the bound itself runs


def test_cancel_mid_stream_holds_within_one_period(make_rig):
    # at 10 Hz (a period of 100 ms), canceled just after a setpoint went out: an executor that saw
    # the cancel only at its next slot would hold ~100 ms later; one the cancel wakes holds at once.
    # (At 100 Hz that difference, 10 ms, was within what a loaded machine's scheduling adds.)
    import threading

    rig = make_rig(watchdog_s=0.5)  # 10 Hz needs a watchdog of at least 200 ms
    slow = self_motion(ROBOT, swing=0.3, duration=3.0)
    sent, just_sent = [], threading.Event()

    def recorder(kind, t, *row):
        if kind == "setpoint":
            sent.append(t)
            if len(sent) == 5:
                just_sent.set()

    with rig.controller as ctl:
        ex = Executor(ctl, config=CONFIG, recorder=recorder)
        ex.start(slow, rate_hz=10)
        assert just_sent.wait(10.0)
        assert ex.status == Status.RUNNING
        sent_before = rig.core.stats.setpoints_received
        t_cancel = time.monotonic()
        ex.cancel()
        record = ex.wait(2.0)
        assert (record.status, record.code) == (Status.CANCELED, Code.CANCELED)
        assert eventually(lambda: rig.core.stats.holds)
        took = rig.core.stats.holds[-1] - t_cancel
        assert took < 0.05, f"hold {took * 1e3:.1f} ms after cancel"  # half a 10 Hz period
        extra = rig.core.stats.setpoints_received - sent_before
        assert extra <= 1, f"{extra} setpoints after cancel"
        a = ctl.wait_feedback(time.monotonic(), 1.0)
        time.sleep(0.1)
        b = ctl.wait_feedback(time.monotonic(), 1.0)
        assert b.state == ControllerState.HOLDING
        np.testing.assert_allclose(b.lengths, a.lengths, atol=2e-4)  # holding still


def test_tracking_beyond_path_tolerance_aborts(make_rig):
    rig = make_rig(tau=1.0)  # a trunk that barely follows (blocked, wrong calibration)
    with rig.controller as ctl:
        record = Executor(ctl, config=replace(CONFIG, path_tolerance=0.002)).execute(TRAJ, rate_hz=100)
    assert (record.status, record.code) == (Status.FAILED, Code.PATH_TOLERANCE_VIOLATED)
    assert "tracking error" in record.detail and record.max_tracking_error > 0.002


def test_duration_monitor_times_out(make_rig):
    rig = make_rig(tau=1.0)
    with rig.controller as ctl:
        cfg = replace(CONFIG, path_tolerance=1.0, duration_margin=0.1)
        record = Executor(ctl, config=cfg).execute(TRAJ, rate_hz=100)
    assert (record.status, record.code) == (Status.FAILED, Code.TIMED_OUT)
    expected_limit = TRAJ[-1]["t"] * 1.2 + 0.1
    assert expected_limit <= record.duration < expected_limit + 0.1, record


def test_controller_fault_mid_stream(make_rig):
    """The controller narrows its pressure range after the handshake (a safety limit set on the
    controller): it refuses the first setpoint, and the executor reports the controller's fault."""
    act = ROBOT.actuators
    narrow = Robot(ROBOT.name, ROBOT.sections, ActuatorSpec(act.angles_deg, act.ring_radius, (0.0, 100.0),
                                                            act.speed, act.acceleration))
    rig = make_rig()
    with rig.controller as ctl:
        rig.core.model = OctArmModel(narrow)
        record = Executor(ctl, config=CONFIG).execute(TRAJ, rate_hz=100)
    assert (record.status, record.code) == (Status.FAILED, Code.CONTROLLER_FAULT)
    assert "LIMIT" in record.detail and record.setpoints_sent >= 1
    assert rig.core.stats.setpoints_applied == 0


def test_handshake_refuses_a_robot_that_differs_only_in_its_numbers(make_rig):
    """Same name, same actuator counts, another calibration: another robot (robot hash), refused."""
    act = ROBOT.actuators
    other = Robot(ROBOT.name, ROBOT.sections, ActuatorSpec(act.angles_deg, act.ring_radius, (0.0, 1000.0),
                                                           act.speed, act.acceleration,
                                                           {"gain_kpa_per_m": 2000.0, "offset_kpa": 0.0}))
    rig = make_rig(robot=other, controller_robot=ROBOT)
    with pytest.raises(HandshakeError, match=rf"drives 'demo-trunk' \(robot hash {robot_hash(ROBOT)[:12]}, 3x3 "
                       rf"actuators\), not 'demo-trunk' \(robot hash {robot_hash(other)[:12]}, 3x3\)"):
        rig.controller.open()
    assert rig.core.stats.setpoints_received == 0


def test_execute_runs_in_a_thread_one_trajectory_per_executor(make_rig):
    rig = make_rig()
    with rig.controller as ctl:
        ex = Executor(ctl, config=CONFIG)
        done = threading.Event()
        ex.start(TRAJ, 100, on_event=lambda e: done.set() if e["type"] == "final" else None)
        assert done.wait(3.0)
        assert ex.wait(0).status == Status.SUCCEEDED, ex.record.detail
        with pytest.raises(RuntimeError, match="one execution per Executor"):
            ex.execute(TRAJ)


def _fifo_allowed() -> bool:
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    except (OSError, AttributeError):
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


@pytest.mark.parametrize(("priority", "expect"), [(None, False), (10, "os"), (500, False)])
def test_realtime_priority_is_used_where_allowed_and_falls_back(make_rig, priority, expect):
    rig = make_rig()
    with rig.controller as ctl:
        record = Executor(ctl, config=replace(CONFIG, realtime_priority=priority)).execute(TRAJ, rate_hz=100)
    assert record.status == Status.SUCCEEDED, record.detail  # an impossible priority (500) costs only timing
    assert record.timing["realtime"] is (_fifo_allowed() if expect == "os" else False)


def test_pressure_limit_refusal_names_waypoint_and_actuator(make_rig):
    """A calibration whose pressure range ends before the actuator length range does."""
    lengths = OctArmModel(ROBOT).lengths_from_sections(
        np.array([[[q["s"], q["kappa"], q["phi"]] for q in wp["sections"]] for wp in TRAJ]))
    reach = float(lengths.max()) - 0.0005  # 800 kPa is reached 0.5 mm before the longest actuator
    act = ROBOT.actuators
    tight = Robot(ROBOT.name, ROBOT.sections, ActuatorSpec(act.angles_deg, act.ring_radius, (0.0, 800.0),
                                                           act.speed, act.acceleration,
                                                           {"gain_kpa_per_m": 800.0 / reach, "offset_kpa": 0.0}))
    rig = make_rig(robot=tight)
    with rig.controller as ctl:
        record = Executor(ctl, config=CONFIG).execute(TRAJ, rate_hz=100)
    k, i, j = np.argwhere(lengths > reach)[0]
    assert (record.status, record.code) == (Status.FAILED, Code.LIMIT_VIOLATION)
    assert f"waypoint {k}: section {i + 1} actuator {j + 1} (" in record.detail
    assert "kPa outside [0, 800]" in record.detail
    assert rig.core.stats.setpoints_received == 0


def test_a_new_execution_clears_an_old_controller_fault(make_rig):
    rig = make_rig()
    with rig.controller as ctl:
        ctl.send_setpoint(ctl.model.pressures_from_lengths(ctl.model.lengths_from_sections(START_Q)))
        assert eventually(lambda: ctl.fault is not None)  # watchdog: nothing more was sent
        record = Executor(ctl, config=CONFIG).execute(TRAJ, rate_hz=100)
        assert (record.status, record.code) == (Status.SUCCEEDED, Code.OK), record.detail


def test_recorder_sees_every_setpoint_sent_and_every_feedback_frame(make_rig):
    rig = make_rig()
    rows: list[tuple] = []
    frames: list = []
    with rig.controller as ctl:
        sent_pressures: list = []
        real_send = ctl.send_setpoint

        def send(pressures):   # what the backend is handed, recorded independently of the executor
            sent_pressures.append(np.array(pressures, dtype=float))
            return real_send(pressures)

        ctl.send_setpoint = send
        ex = Executor(ctl, config=CONFIG, recorder=lambda *row: rows.append(row))
        ctl.add_feedback_listener(frames.append)
        record = ex.execute(TRAJ, rate_hz=200)
        ctl.remove_feedback_listener(frames.append)
    assert record.status == Status.SUCCEEDED, record.detail
    sp = [r for r in rows if r[0] == "setpoint"]
    fb = [r for r in rows if r[0] == "feedback"]
    assert len(sp) == record.setpoints_sent == len(sent_pressures)
    for (_, _t, sections, lengths, pressures, err, seq), sent in zip(sp, sent_pressures, strict=True):
        np.testing.assert_array_equal(pressures, sent)
        # the logged section parameters are the posture the logged lengths imply
        np.testing.assert_allclose(ctl.model.lengths_from_sections(np.asarray(sections)), lengths, atol=1e-9)
        assert err is None and seq > 0
    assert [r[1] for r in sp] == sorted(r[1] for r in sp) and sp[0][1] < 0.01
    # every frame received while streaming is logged once, with the frame's own seq and lengths
    streamed = {f.seq: f for f in frames}
    # (how many arrive depends on how often a loaded machine runs the receiving thread: 40 of 500 Hz
    # x 0.44 s in one CI run; that every one that arrived is logged is what is asserted below)
    assert len(fb) >= 10
    for _, _t, sections, lengths, _p, _err, seq in fb:
        np.testing.assert_array_equal(lengths, streamed[seq].lengths)
        np.testing.assert_array_equal(sections, streamed[seq].sections)
    logged = [r[6] for r in fb]
    assert len(set(logged)) == len(logged)
    # no gap: every frame between the first and the last logged one is logged
    assert sorted(logged) == [s for s in sorted(streamed) if min(logged) <= s <= max(logged)]
    errs = [r[5] for r in fb if r[5] is not None]
    assert errs and max(errs) <= record.max_tracking_error + 1e-3


def test_a_full_collection_during_an_execution_does_not_stall_the_stream(make_rig):
    # A long-running process (the service, this test run) has a large heap; a full collection of
    # it holds the interpreter lock for longer than the controller's 100 ms watchdog. During an
    # execution, a collection scans only what the execution makes.
    import gc

    from tests._gc_helpers import collect_after, large_heap

    heap, unfrozen = large_heap()
    rig = make_rig()
    with rig.controller as ctl:
        took = collect_after(0.15)  # mid-stream: the trajectory takes 0.4 s
        record = Executor(ctl, config=CONFIG).execute(TRAJ, rate_hz=500)
    assert gc.get_freeze_count() == 0  # unfrozen again after the execution
    del heap
    assert took and took[0] < max(0.05, unfrozen / 3), (took, unfrozen)
    assert (record.status, record.code) == (Status.SUCCEEDED, Code.OK), record.detail


def test_an_ipv6_controller_url_has_its_address_in_brackets_and_connects():
    import socket

    from trunkplan.hardware.protocol import tcp_url

    # the URL's form needs no network: checked on every machine
    assert tcp_url("::1", 9750) == "tcp://[::1]:9750" and tcp_url("127.0.0.1", 9750) == "tcp://127.0.0.1:9750"
    try:
        with socket.socket(socket.AF_INET6) as probe:
            probe.bind(("::1", 0))
    except OSError:
        pytest.skip("no IPv6 loopback here: connecting to a bracketed URL SKIPPED")
    with SimulatorThread(ROBOT, START_Q, host="::1", port=0) as sim:
        assert sim.url == f"tcp://[::1]:{sim.server.port}"
        with controller_from_url(sim.url, ROBOT) as ctl:
            assert ctl.url == sim.url  # as typed, so it can be pasted back
            assert ctl.wait_feedback(time.monotonic(), 2.0) is not None
