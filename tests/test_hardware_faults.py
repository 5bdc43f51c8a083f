"""Fault injection against the simulated controller over real sockets, each with its exact outcome.

The controller process is a real subprocess for the kill and stall cases; the frame-level cases
talk raw bytes to an in-process asyncio server so the test can inspect what it acted on.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from trunkplan.formats import robot_hash
from trunkplan.hardware.controller import controller_from_url
from trunkplan.hardware.demo import START, example_robot, robot_document, self_motion
from trunkplan.hardware.executor import Code, Executor, Status
from trunkplan.hardware.protocol import Fault, FrameDecoder, Hello, Hold, Setpoint, encode
from trunkplan.hardware.sim import BUSY_WAIT_S, SimulatorThread

ROBOT = example_robot()
START_Q = np.array(START)
TRAJ = self_motion(ROBOT, swing=0.3, duration=1.0, back=False)
PERIOD = 0.01  # 100 Hz


def robot_file(tmp_path) -> str:
    path = tmp_path / "demo-trunk.yaml"
    path.write_text(yaml.safe_dump(robot_document(ROBOT)))
    return str(path)


@pytest.fixture
def sim_process(tmp_path):
    """``trunkplan controller-sim`` on a free port, started at the trajectory's first posture."""
    start = json.dumps([q for q in TRAJ[0]["sections"]])
    proc = subprocess.Popen([sys.executable, "-m", "trunkplan.cli", "controller-sim", "--robot", robot_file(tmp_path),
                             "--port", "0",
                             "--start", start, "--realtime-priority", "10"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert "listening on tcp://" in line, proc.stderr.read()
    yield proc, line.strip().rsplit(" ", 1)[1]
    if proc.poll() is None:
        proc.send_signal(signal.SIGCONT)
        proc.kill()
    proc.wait(5)


def run_until(executor: Executor, seconds: float):
    finals = [time.monotonic()]  # [start, final event time]
    executor.start(TRAJ, 100, on_event=lambda e: finals.append(time.monotonic()) if e["type"] == "final" else None)
    time.sleep(seconds)
    assert executor.status == Status.RUNNING, executor.record
    return finals


def test_controller_process_killed_mid_stream(sim_process):
    proc, url = sim_process
    port = int(url.rsplit(":", 1)[1])
    with controller_from_url(url, ROBOT) as ctl:
        ex = Executor(ctl)
        times = run_until(ex, 0.3)
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        record = ex.wait(3.0)
        assert (record.status, record.code) == (Status.FAILED, Code.COMMUNICATION_FAILURE)
        assert "closed by the controller" in record.detail or "connection lost" in record.detail
        # the kernel closes the socket once the killed process is torn down; from then on it is ours
        assert ctl.lost_at is not None and ctl.lost_at - t_kill < 0.5
        # reported through the link's loss, not found by the 200 ms feedback timeout (a quiet machine
        # takes 1-2 ms; a loaded one can preempt the executor for a couple of periods)
        assert times[1] - ctl.lost_at < 0.1, "reported well within the feedback timeout of the loss"
        # nothing sent after the loss (and nothing queued to resend): every send sits on a slot before it.
        # A send's time is taken when it returns: one already under way as the reader saw the loss ends
        # just after it (0.3 ms in one run); one started after the loss would be a period later
        assert record.send_times[-1] <= ctl.lost_at + 0.002
        assert record.setpoints_sent <= (ctl.lost_at - times[0]) / PERIOD + 1
        with pytest.raises(Exception, match="closed by the controller|connection lost"):
            ctl.send_setpoint(np.full((3, 3), 300.0))
        proc.wait(5)
        # nothing reconnects: a fresh listener on the same port gets no client
        with socket.socket() as listener:
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            listener.bind(("127.0.0.1", port))
            listener.listen()
            listener.settimeout(0.2)
            with pytest.raises(TimeoutError):
                listener.accept()


def test_controller_stalls(sim_process):
    proc, url = sim_process
    with controller_from_url(url, ROBOT) as ctl:
        ex = Executor(ctl)
        times = run_until(ex, 0.3)
        proc.send_signal(signal.SIGSTOP)  # a hung controller: reads nothing, sends nothing
        t_stall = time.monotonic()  # after the signal: a test thread delayed before it cannot widen the gap
        record = ex.wait(3.0)
        assert (record.status, record.code) == (Status.FAILED, Code.COMMUNICATION_FAILURE)
        assert "no feedback" in record.detail and "stalled" in record.detail
        # feedback timeout 200 ms at 100 Hz, counted from the last feedback (at most a period or two
        # before the stop); the upper bound leaves 150 ms for scheduling on a loaded 2-core machine
        assert 0.2 - 2 * PERIOD <= times[1] - t_stall < 0.2 + 0.15


# --- raw frames against the asyncio server ------------------------------------------------------
class Raw:
    """A bare protocol client for sending what no adapter would."""

    def __init__(self, url: str) -> None:
        host, port = url.removeprefix("tcp://").rsplit(":", 1)
        self.sock = socket.create_connection((host, int(port)), timeout=1.0)
        self.decoder = FrameDecoder()
        self.seq = 0

    def send(self, msg=None, raw: bytes | None = None, **kw) -> None:
        self.seq += 1
        self.sock.sendall(raw if raw is not None else encode(msg, self.seq, time.monotonic_ns(), **kw))

    def hello(self) -> None:
        self.send(Hello(ROBOT.name, 3, 3, robot_hash=robot_hash(ROBOT)))
        assert isinstance(self.next(Hello), Hello)

    def next(self, kind, timeout: float = 1.0):
        """The next message of ``kind``; None when the server closed first."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            if not data:
                return None
            for frame in self.decoder.feed(data):
                if isinstance(frame.msg, kind):
                    return frame.msg
        raise AssertionError(f"no {kind.__name__} within {timeout} s")

    def closed(self, timeout: float = 1.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                if not self.sock.recv(65536):
                    return True
            except TimeoutError:
                continue
            except ConnectionResetError:
                return True
        return False

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def sim():
    with SimulatorThread(ROBOT, START_Q, watchdog_s=0.05, realtime_priority=10) as s:
        yield s


def untouched(sim: SimulatorThread) -> None:
    assert sim.core.stats.setpoints_applied == 0
    np.testing.assert_allclose(sim.core.posture(), START_Q, atol=1e-12)


def fault_of(client: Raw, timeout: float = 1.0) -> str:
    fault = client.next(Fault, timeout)
    assert fault is not None
    return fault.code.name


def valid_setpoint() -> Setpoint:
    model = example_robot()
    from trunkplan.hardware.model import OctArmModel

    m = OctArmModel(model)
    q = START_Q.copy()
    q[:, 0] += 0.01
    return Setpoint(m.pressures_from_lengths(m.lengths_from_sections(q)))


def test_garbage_is_refused_and_the_link_dropped(sim):
    c = Raw(sim.url)
    c.hello()
    c.send(raw=b"\x00\x01garbage-garbage-garbage")
    assert fault_of(c) == "BAD_FRAME"
    assert c.closed()
    untouched(sim)


def test_truncated_frame_is_never_acted_on(sim):
    c = Raw(sim.url)
    c.hello()
    whole = encode(valid_setpoint(), 2, 0)
    c.send(raw=whole[:-7] + encode(Hold(), 3, 0))  # cut short, then the next frame
    assert fault_of(c) == "BAD_CHECKSUM"
    assert c.closed()
    untouched(sim)
    c = Raw(sim.url)  # a frame cut by the client going away
    c.hello()
    c.send(raw=whole[:-7])
    c.sock.shutdown(socket.SHUT_WR)  # FIN, not the RST a close() with unread feedback would send
    end = time.monotonic() + 1.0
    while sim.core.stats.faults[-1][0] != "BAD_FRAME" and time.monotonic() < end:
        time.sleep(0.002)
    assert sim.core.stats.faults[-1][0] == "BAD_FRAME"
    untouched(sim)


def test_wrong_version(sim):
    c = Raw(sim.url)
    c.hello()
    c.send(valid_setpoint(), version=1)  # version 1: HELLO without a robot hash
    assert fault_of(c) == "BAD_VERSION"
    assert c.closed()
    untouched(sim)


def test_out_of_order_frame(sim):
    c = Raw(sim.url)
    c.hello()
    c.seq = 0  # reuse sequence number 1
    c.send(valid_setpoint())
    assert fault_of(c) == "OUT_OF_ORDER"
    untouched(sim)


def test_setpoint_before_handshake(sim):
    c = Raw(sim.url)
    c.send(valid_setpoint())
    assert fault_of(c) == "UNEXPECTED"
    assert c.closed()
    untouched(sim)


@pytest.mark.parametrize(("pressures", "message"), [
    (np.full((3, 3), 900.0), "pressure 900.0 kPa outside"),
    (np.array([[800.0, 0.0, 0.0], [400.0] * 3, [400.0] * 3]), "section 1: kappa"),  # in range, bends too far
])
def test_out_of_limit_setpoints_are_refused(sim, pressures, message):
    c = Raw(sim.url)
    c.hello()
    c.send(Setpoint(pressures))
    fault = c.next(Fault)
    assert fault.code.name == "LIMIT" and message in fault.message
    c.send(valid_setpoint())  # faulted: acts on nothing until a new handshake
    assert fault_of(c) == "FAULTED"
    untouched(sim)
    c.hello()
    c.send(valid_setpoint())
    assert applied_soon(sim) == 1


def applied_soon(sim, timeout: float = 5.0) -> int:
    """The simulator's count of applied setpoints once one arrived (polled: its thread may be
    preempted for longer than any fixed sleep), or 0 after ``timeout``."""
    deadline = time.monotonic() + timeout
    while sim.core.stats.setpoints_applied == 0 and time.monotonic() < deadline:
        time.sleep(0.005)
    time.sleep(0.02)  # and no second one counted by mistake
    return sim.core.stats.setpoints_applied


def test_second_client_is_refused_busy(sim):
    first = Raw(sim.url)
    first.hello()
    t0 = time.monotonic()  # before the connect: the server's wait starts after it
    second = Raw(sim.url)
    assert fault_of(second, timeout=BUSY_WAIT_S + 2.0) == "BUSY"
    assert time.monotonic() - t0 >= BUSY_WAIT_S - 0.001  # it waited for the slot first
    assert second.closed()
    first.send(valid_setpoint())
    assert applied_soon(sim) == 1  # the first client is unaffected


def test_a_client_arriving_as_the_last_one_leaves_is_served(sim):
    # A client that closes and at once reconnects can have its new connection reach the server
    # before the old one's end of stream; here the order is forced: connect, then close the first.
    first = Raw(sim.url)
    first.hello()
    second = Raw(sim.url)
    time.sleep(BUSY_WAIT_S / 5)
    first.close()
    second.hello()  # a HELLO back, not FAULT BUSY
    second.send(valid_setpoint())
    assert applied_soon(sim) == 1 and sim.core.stats.sessions == 2


def test_watchdog_holds_and_faults_when_setpoints_stop():
    with SimulatorThread(ROBOT, START_Q, watchdog_s=0.05, tau=0.2) as sim:
        watchdog_case(sim)


def watchdog_case(sim: SimulatorThread) -> None:
    c = Raw(sim.url)
    c.hello()
    far = START_Q.copy()
    far[:, 0] += 0.03
    from trunkplan.hardware.model import OctArmModel

    m = OctArmModel(ROBOT)
    c.send(Setpoint(m.pressures_from_lengths(m.lengths_from_sections(far))))
    t_sent = time.monotonic()
    fault = c.next(Fault)
    waited = time.monotonic() - t_sent
    # when it fired, by the controller's own clock (it says how long it had no setpoint: 50 ms and a
    # tick of 2 ms); the test's clock only bounds it loosely (a loaded machine preempts this thread)
    import re

    late = float(re.fullmatch(r"no setpoint for (\d+) ms; holding", fault.message).group(1))
    assert fault.code.name == "WATCHDOG" and 50 <= late < 150, fault.message  # (a starved simulator ticks late)
    assert waited < 1.0
    held = sim.core.posture()
    time.sleep(0.1)
    np.testing.assert_allclose(sim.core.posture(), held, atol=1e-9)  # holding the last safe posture
    assert np.all(held[:, 0] < far[:, 0] - 0.005)  # stopped where it was, not at the target


def test_controller_stops_reading_but_still_sends():
    """A controller whose input is stuck: its watchdog sees no setpoint, holds and says so."""
    start = np.array([[q["s"], q["kappa"], q["phi"]] for q in TRAJ[0]["sections"]])
    with SimulatorThread(ROBOT, start) as sim, controller_from_url(sim.url, ROBOT) as ctl:
        ex = Executor(ctl)
        run_until(ex, 0.2)
        sim.stop_reading()
        record = ex.wait(3.0)
        assert (record.status, record.code) == (Status.FAILED, Code.CONTROLLER_FAULT)
        assert "WATCHDOG" in record.detail


@pytest.mark.parametrize("failure", ["kill", "stall"])
def test_in_process_backend_fault_injection(failure):
    start = np.array([[q["s"], q["kappa"], q["phi"]] for q in TRAJ[0]["sections"]])
    with controller_from_url("sim://", ROBOT, start=start) as ctl:
        ex = Executor(ctl)
        run_until(ex, 0.2)
        getattr(ctl, failure)()
        record = ex.wait(3.0)
    assert (record.status, record.code) == (Status.FAILED, Code.COMMUNICATION_FAILURE)
    assert ("reset by the controller" if failure == "kill" else "no feedback") in record.detail


def test_an_idle_tcp_link_reads_feedback_in_batches_and_every_frame_once_wanted(monkeypatch):
    from trunkplan.hardware import controller as controller_module

    monkeypatch.setattr(controller_module, "IDLE_AFTER", 0.05)  # idle soon after the handshake
    seen = []
    with SimulatorThread(ROBOT) as sim, controller_from_url(sim.url, ROBOT) as ctl:
        time.sleep(0.3)
        assert ctl.idle_reads()  # no command, nobody waiting or listening
        first = ctl.latest_feedback()
        time.sleep(0.4)
        idle = ctl.latest_feedback()
        assert idle.seq - first.seq >= 40  # the frames keep being read and decoded (500 Hz; a busy machine skips)
        assert time.monotonic() - idle.received < 0.3
        fresh = ctl.wait_feedback(time.monotonic(), 2.0)  # a waiter gets a frame newer than its call
        assert fresh is not None and fresh.seq > idle.seq and not ctl.idle_reads()
        ctl.add_feedback_listener(seen.append)
        deadline = time.monotonic() + 5.0
        while len(seen) < 50 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)  # a listener keeps it reading every frame, past IDLE_AFTER
        assert not ctl.idle_reads()
        ctl.remove_feedback_listener(seen.append)
    seqs = [s.seq for s in seen]
    assert len(seqs) >= 50 and all(b - a == 1 for a, b in zip(seqs, seqs[1:], strict=False))  # every frame


def test_a_backlog_of_setpoints_is_no_watchdog_fault():
    """Many setpoints in one read (2000 Hz on a busy machine) take a while to check; the watchdog
    counts from when the last was handled, not from the read, so it does not fault while they arrive."""
    from trunkplan.hardware.simcore import SimCore

    core = SimCore(ROBOT, START_Q, watchdog_s=0.005)  # a short watchdog: the backlog surely takes longer
    now = time.monotonic()
    replies, close = core.receive(encode(Hello(ROBOT.name, 3, 3, robot_hash=robot_hash(ROBOT)), 1, 0), now)
    assert not close and core.handshaken
    blob = b"".join(encode(valid_setpoint(), 2 + i, 0) for i in range(200))
    t = time.monotonic()
    replies, close = core.receive(blob, t)
    handled = time.monotonic()
    assert not close and core.stats.setpoints_applied == 200
    assert handled - t > core.watchdog_s  # the case: checking them took longer than the watchdog
    # a tick soon after the last was handled (taken from the core's own record: a loaded machine can
    # preempt this thread for more than the 5 ms watchdog between that and a clock read here)
    last = core._last_setpoint
    assert last - t > core.watchdog_s  # counted from the read, the watchdog would have fired
    frames = FrameDecoder().feed(b"".join(core.tick(last + core.watchdog_s / 2)))
    assert not [f.msg for f in frames if isinstance(f.msg, Fault)], "a watchdog fault while setpoints arrived"
    time.sleep(0.02)  # and it still holds when they stop
    frames = FrameDecoder().feed(b"".join(core.tick(time.monotonic())))
    assert [f.msg.code.name for f in frames if isinstance(f.msg, Fault)] == ["WATCHDOG"]


@pytest.mark.parametrize("part", ["hello", "frame"])
def test_a_client_dribbling_a_byte_at_a_time_does_not_hold_the_slot(part):
    """The handshake and frame timeouts are deadlines from the connect and from the frame's start:
    a byte every 0.1 s used to restart them and hold the one client slot for as long as it went on."""
    with SimulatorThread(ROBOT, START_Q) as sim:
        sim.server.handshake_timeout_s = sim.server.frame_timeout_s = 0.5  # read by each session
        c = Raw(sim.url)
        if part == "frame":
            c.hello()
        c.seq += 1
        frame = encode(Hello(ROBOT.name, 3, 3, robot_hash=robot_hash(ROBOT)) if part == "hello" else valid_setpoint(),
                       c.seq, time.monotonic_ns())
        t0, closed_at = time.monotonic(), None
        for byte in frame[:-1]:  # never the whole frame
            try:
                c.sock.sendall(bytes([byte]))
            except OSError:
                closed_at = time.monotonic()
                break
            time.sleep(0.1)
            if time.monotonic() - t0 > 3.0:
                break
        assert c.closed(2.0)
        closed_at = closed_at or time.monotonic()
        assert closed_at - t0 < 2.5, "the slot was held past its deadline"
        c.close()
        other = Raw(sim.url)  # and the slot is free for the next client
        other.hello()
        other.close()


def test_a_reader_never_sees_a_final_status_without_its_code():
    # GET /v1/executions/{id} read SUCCEEDED with code null once under load: the status was written
    # before the code, and the view read the status again after copying the record. Every moment of
    # the writes is read here: a final status comes with its code and detail.
    from trunkplan.hardware.executor import Code, ExecutionRecord, Executor, Status

    seen = []

    class Watched(ExecutionRecord):
        def __setattr__(self, name, value):
            super().__setattr__(name, value)
            if name in ("status", "code", "detail") and self.__dict__.get("watched"):
                seen.append(self.to_dict())

    executor = Executor.__new__(Executor)
    executor.record, executor._on_event = Watched(status=Status.RUNNING), None
    object.__setattr__(executor.record, "watched", True)
    executor._set_status(Status.SUCCEEDED, Code.OK, "done")
    assert seen and seen[-1]["status"] == "SUCCEEDED"
    for snap in seen:
        if snap["status"] == "SUCCEEDED":
            assert (snap["code"], snap["detail"]) == ("OK", "done"), seen
