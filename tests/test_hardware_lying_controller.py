"""A controller that lies: it handshakes correctly, then reports what no trunk can (NaN lengths,
another actuator count, a FAULTED state without a FAULT message, acknowledgements of setpoints never
sent) or stops applying setpoints while its feedback keeps coming, or goes silent with its socket
open; or it announces a rate or watchdog no stall check can be built on. The executor and the live
streamer stop before or as soon as they can tell, with the right code; nothing is streamed to a
controller they cannot measure."""

from __future__ import annotations

import contextlib
import socket
import threading
import time

import numpy as np
import pytest
from trunkplan.formats import robot_hash
from trunkplan.hardware.controller import controller_from_url
from trunkplan.hardware.demo import example_robot, self_motion
from trunkplan.hardware.errors import ConnectionLost, HandshakeError
from trunkplan.hardware.executor import Code, Executor, Status
from trunkplan.hardware.model import OctArmModel
from trunkplan.hardware.protocol import ControllerState, Feedback, FrameDecoder, Hello, Setpoint, encode
from trunkplan.hardware.stream import Streamer

ROBOT = example_robot()
MODEL = OctArmModel(ROBOT)
TRAJ = self_motion(ROBOT, swing=0.3, duration=1.0, back=False)
FIRST = np.array([[q["s"], q["kappa"], q["phi"]] for q in TRAJ[0]["sections"]])


class LyingController:
    """A TCP controller on loopback that follows the protocol except in ``mode``; counts setpoints."""

    def __init__(self, mode: str, rate_hz: float = 500.0, watchdog_s: float = 0.1):
        self.mode, self.setpoints = mode, 0
        self.rate_hz, self.watchdog_s = rate_hz, watchdog_s
        self.after_silence = 0  # setpoints received after the controller went silent
        self._srv = socket.create_server(("127.0.0.1", 0))
        self.url = f"tcp://127.0.0.1:{self._srv.getsockname()[1]}"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        conn, _ = self._srv.accept()
        seq, ack, lengths = [0], [0], [MODEL.lengths_from_sections(FIRST)]
        lock = threading.Lock()

        def send(msg) -> None:
            with lock:
                seq[0] += 1
                conn.sendall(encode(msg, seq[0], time.monotonic_ns()))

        def read() -> None:
            with contextlib.suppress(OSError):  # the link closed (by either side)
                _read()

        def _read() -> None:
            dec = FrameDecoder()
            while (data := conn.recv(65536)) and not self._stop.is_set():
                for f in dec.feed(data):
                    if isinstance(f.msg, Hello):
                        send(Hello(ROBOT.name, MODEL.n, MODEL.m, self.rate_hz, self.watchdog_s, robot_hash(ROBOT)))
                        greeted.set()
                    elif isinstance(f.msg, Setpoint):
                        self.setpoints += 1
                        self.after_silence += self.mode == "silent" and self.setpoints > 20
                        ack[0] = f.seq
                        lengths[0] = MODEL.lengths_from_pressures(f.msg.pressures)

        greeted = threading.Event()
        threading.Thread(target=read, daemon=True).start()
        greeted.wait(5)  # feedback from the handshake on (the executor's checks are what is tested)
        try:
            while not self._stop.wait(0.002):
                L = lengths[0]
                state = ControllerState.TRACKING if ack[0] else ControllerState.HOLDING
                if self.mode == "nan":
                    send(Feedback(ack[0], state, np.full_like(L, np.nan), np.full((MODEL.n, 3), np.nan)))
                elif self.mode == "shape":
                    send(Feedback(ack[0], state, L[:1, :1], MODEL.sections_from_lengths(L)[:1]))
                elif self.mode == "noack":  # measures the start forever and applies nothing
                    L0 = MODEL.lengths_from_sections(FIRST)
                    send(Feedback(0, state, L0, MODEL.sections_from_lengths(L0)))
                elif self.mode == "faulted" and self.setpoints > 20:  # FAULTED, and no FAULT message
                    send(Feedback(ack[0], ControllerState.FAULTED, L, MODEL.sections_from_lengths(L)))
                elif self.mode == "future_ack" and ack[0]:  # acks what was never sent, 50 mm off
                    off = L + np.where(np.arange(L.size).reshape(L.shape) == 0, 0.05, 0.0)
                    send(Feedback(ack[0] + 1000, state, off, MODEL.sections_from_lengths(off)))
                elif self.mode == "silent" and self.setpoints > 20:  # alive, socket open, says nothing
                    continue
                else:
                    send(Feedback(ack[0], state, L, MODEL.sections_from_lengths(L)))
        except OSError:  # the adapter dropped the link (what it does to a liar): this controller is done
            return
        finally:
            conn.close()

    def close(self) -> None:
        self._stop.set()
        self._srv.close()
        self._thread.join(5)


@pytest.mark.parametrize("mode, code, words, streamed", [
    # no verdict on a NaN (it compares false to every tolerance): the frame is refused, nothing is sent
    ("nan", Code.COMMUNICATION_FAILURE, "non-finite measured lengths or posture", False),
    ("shape", Code.COMMUNICATION_FAILURE, "FEEDBACK: 1x1 actuators, the handshake agreed 3x3", False),
    ("noack", Code.COMMUNICATION_FAILURE, "sends feedback but applies no setpoint", True),
    ("faulted", Code.CONTROLLER_FAULT, "reports FAULTED", True),
    # with the lie believed, tracking is never checked: the run "succeeded" 50 mm off its setpoints
    ("future_ack", Code.COMMUNICATION_FAILURE, "FEEDBACK acknowledges #", True),
    ("silent", Code.COMMUNICATION_FAILURE, "controller stalled", True),
])
def test_a_lying_controller_is_stopped_with_the_right_code(mode, code, words, streamed):
    liar = LyingController(mode)
    try:
        with controller_from_url(liar.url, ROBOT) as ctl:
            record = Executor(ctl).execute(TRAJ, 100)
        outcome = (record.status, record.code, record.detail, record.setpoints_sent)
    except ConnectionLost as exc:  # its first feedback came before the handshake's reply: refused at open
        outcome = (Status.FAILED, Code.COMMUNICATION_FAILURE, str(exc), 0)
    finally:
        liar.close()
    status, got, detail, sent = outcome
    assert (status, got) == (Status.FAILED, code), detail
    assert words in detail, detail
    if streamed:  # stopped within its timeout (1 s for the ack), before the run's own limit of 1.7 s
        assert 0 < sent < 150, sent
    else:
        assert sent == 0 and liar.setpoints == 0


@pytest.mark.parametrize("rate_hz, watchdog_s", [(0.01, 0.1), (float("nan"), 0.1), (500.0, 0.0), (500.0, 1e9)])
def test_a_controller_announcing_an_unusable_rate_or_watchdog_fails_the_handshake(rate_hz, watchdog_s):
    # at 0.01 Hz, "3 feedback periods" would let a stream go on blind for 300 s; with no watchdog
    # nothing holds the trunk when setpoints stop
    liar = LyingController("honest", rate_hz=rate_hz, watchdog_s=watchdog_s)
    try:
        with pytest.raises(HandshakeError, match=r"announced a control rate of .* trunkplan streams to a controller "
                                                 r"with a rate of 10\.\.10000 Hz and a watchdog of 0\.001\.\.60 s"):
            controller_from_url(liar.url, ROBOT).open()
        assert liar.setpoints == 0
    finally:
        liar.close()


@pytest.mark.parametrize("mode, words, within", [
    ("silent", "controller stalled", 0.6),      # the feedback timeout, 0.2 s
    ("faulted", "reports FAULTED", 0.6),
    ("noack", "applies no setpoint", 1.6),      # the ack timeout, 1 s
    ("future_ack", "FEEDBACK acknowledges #", 0.6),
])
def test_the_live_streamer_stops_streaming_to_a_lying_controller(mode, words, within):
    # the live mode's streamer supervises the controller as the executor does: before, it kept
    # streaming to a silent controller (452 of 502 setpoints) and a FAULTED one, ending SUCCEEDED
    liar = LyingController(mode)
    try:
        with controller_from_url(liar.url, ROBOT) as ctl:
            streamer = Streamer(ctl, 100.0)
            streamer.start()
            t0 = time.monotonic()
            while streamer.running and time.monotonic() - t0 < 5.0:
                time.sleep(0.01)
            took = time.monotonic() - t0
            streamer.stop()
    finally:
        liar.close()
    assert streamer.error is not None and words in streamer.error, streamer.error
    assert took < within + (0.2 if mode in ("silent", "faulted") else 0.0) + 0.5, took
    if mode == "silent":
        assert liar.after_silence < 100 * within, liar.after_silence
