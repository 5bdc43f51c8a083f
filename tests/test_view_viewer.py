"""The viser viewer: serves its page and scene on 127.0.0.1, and its sliders drive the trunk through the IK."""

import math
import os
import signal
import subprocess
import sys
import time

import httpx
import msgspec
import numpy as np
import pytest
import viser
import zstandard
from tests.view_helpers import BENT, scene, write_plan, write_scene
from trunkplan.kinematics import forward
from trunkplan.viewer.geometry import COLLISION_COLOR, OBSTACLE_COLOR, posture_geometry, section_color, tube_mesh
from trunkplan.viewer.inputs import load_plan
from trunkplan.viewer.operator import Operator
from trunkplan.viewer.viewer import AROUND, SAMPLES, Viewer
from websockets.sync.client import connect


@pytest.fixture(scope="module")
def viewer(tmp_path_factory):
    folder = tmp_path_factory.mktemp("viewer")
    sc = scene(folder)
    plan = load_plan(write_plan(folder, sc.robot), sc.robot)
    v = Viewer(sc, plan=plan, posture=BENT, host="127.0.0.1", port=0)
    v.start()
    yield v
    v.stop()


def _tip(v) -> np.ndarray:
    return forward([tuple(r) for r in v.sections], v.robot.dead_lengths).tip


def _scene_messages(url: str, expected: set[tuple[str, str]], seconds: float = 20.0) -> set[tuple[str, str]]:
    """(type, node name) of the scene messages a fresh browser connection receives, until it has
    seen ``expected`` or ``seconds`` passed (a loaded machine can pause between messages)."""
    seen = set()
    with connect(url.replace("http://", "ws://"), subprotocols=[f"viser-v{viser.__version__}"],
                 open_timeout=5) as ws:
        end = time.monotonic() + seconds
        while not expected <= seen and time.monotonic() < end:
            try:
                data = ws.recv(timeout=max(0.01, end - time.monotonic()))
            except TimeoutError:
                break
            # viser's wire format: decompressed size, compressed size, zstd msgpack, raw buffers
            n_out, n_in = int.from_bytes(data[:8], "little"), int.from_bytes(data[8:16], "little")
            batch = msgspec.msgpack.decode(zstandard.ZstdDecompressor().decompress(data[16:16 + n_in],
                                                                                   max_output_size=n_out))
            for m in batch["messages"]:
                if isinstance(m, dict) and m.get("name"):
                    seen.add((m["type"], m["name"]))
    return seen


def test_serves_page_and_scene_on_loopback(viewer):
    assert viewer.url.startswith("http://127.0.0.1:")
    page = httpx.get(viewer.url, timeout=10)
    assert page.status_code == 200
    assert "<title>Viser</title>" in page.text  # the client shipped in the wheel: no network needed
    expected = {("MeshMessage", f"/trunk/section{i}") for i in (1, 2, 3)}
    expected |= {("IcosphereMessage", f"/trunk/p{i}") for i in (1, 2, 3)}
    expected |= {("MeshMessage", "/obstacles/ball"), ("MeshMessage", "/obstacles/crate"),
                 ("LineSegmentsMessage", "/plan/tip_path")}
    seen = _scene_messages(viewer.url, expected)
    assert expected <= seen, expected - seen


def test_dihedral_slider_moves_the_trunk_with_the_tip_held(viewer):
    viewer.show(BENT, sync=True)
    tip = _tip(viewer)
    before = viewer._tubes[1].vertices.copy()
    viewer._theta_sliders[0].value = viewer._theta_sliders[0].value + 25.0
    assert not viewer.message
    np.testing.assert_allclose(_tip(viewer), tip, atol=1e-9)
    assert np.abs(viewer.sections - BENT).max() > 0.01
    # the mesh sent to the browser is the tube of the new posture
    geom = posture_geometry(viewer.robot, viewer.sections, SAMPLES)
    np.testing.assert_allclose(viewer._tubes[1].vertices, tube_mesh(geom.curves[1], AROUND)[0], atol=1e-6)
    assert np.abs(viewer._tubes[1].vertices - before).max() > 0.01
    np.testing.assert_allclose(viewer._joints[2].position, geom.boundaries[2], atol=1e-6)


def test_r1_slider_spans_eq4(viewer):
    viewer.show(BENT, sync=True)
    lo, hi = viewer.operator.radius_bounds()[0]
    for u in (0.0, 1.0):
        viewer._u_sliders[0].value = u
        fw = forward([tuple(r) for r in viewer.sections], viewer.robot.dead_lengths)
        assert np.linalg.norm(fw.boundaries[1]) == pytest.approx(lo if u == 0.0 else hi, abs=1e-9)
    assert f"in [{lo:.4f}, {hi:.4f}]" in viewer._status.content


def test_tip_and_link_sliders(viewer):
    viewer.show(BENT, sync=True)
    tip = _tip(viewer)
    viewer._tip_sliders[0].value = float(tip[0] + 0.03)
    np.testing.assert_allclose(_tip(viewer), tip + [0.03, 0, 0], atol=2e-9)
    k, s = viewer._link_sliders[1]
    s.value = float(s.value - 0.02)
    fw = forward([tuple(r) for r in viewer.sections], viewer.robot.dead_lengths)
    assert np.linalg.norm(fw.boundaries[k] - fw.boundaries[k - 1]) == pytest.approx(s.value, abs=1e-9)
    # an unreachable tip is refused: message, and sliders and trunk stay at the last posture
    held = viewer.sections.copy()
    viewer._tip_sliders[2].value = viewer._tip_sliders[2].max
    assert viewer.message.startswith("no IK")
    np.testing.assert_array_equal(viewer.sections, held)
    assert viewer._tip_sliders[2].value == pytest.approx(_tip(viewer)[2])
    assert "no IK" in viewer._status.content


def test_collision_and_limit_violations_are_highlighted(viewer):
    viewer.show(BENT, sync=True)
    assert viewer.result.valid and "**valid**" in viewer._status.content
    assert [t.color for t in viewer._tubes] == [section_color(i) for i in range(3)]
    # move the ball onto section 2
    curve = posture_geometry(viewer.robot, BENT, 9).curves[1]
    mid = curve.points[4] + 0.07 * curve.frames[4][:, 0]  # off the axis: fcl's signed distance can stall on it
    ball = viewer.scene.obstacle("ball")
    hit = np.array(BENT)
    from trunkplan.planner.collision import TrunkChecker
    from trunkplan.planner.scene import Obstacle

    moved = Obstacle("ball", "sphere", ball.dims, mid, ball.orientation)
    checker = viewer.checker
    viewer.checker = TrunkChecker(viewer.robot, [moved, viewer.scene.obstacle("crate")])
    try:
        viewer.show(hit)
        assert viewer.result.in_collision and viewer.result.section == 2
        assert viewer._tubes[1].color == COLLISION_COLOR
        assert viewer._tubes[0].color == section_color(0)
        assert viewer._obstacles["ball"].color == COLLISION_COLOR
        assert viewer._obstacles["crate"].color == OBSTACLE_COLOR
        assert "**INVALID**: in collision with ball (section 2)" in viewer._status.content
    finally:
        viewer.checker = checker
    out = np.array(BENT)
    out[0, 1] = 9.0  # κ over section 1's limit
    viewer.show(out)
    assert not viewer.result.within_limits
    assert viewer._tubes[0].color != section_color(0)
    assert "outside limits" in viewer._status.content and "**out**" in viewer._status.content
    viewer.show(BENT, sync=True)


def test_timeline_plays_the_plan(viewer):
    plan = viewer.plan
    viewer._timeline.value = 0.55
    np.testing.assert_allclose(viewer.sections, plan.sections[5])
    # the operator sliders follow the waypoint: the plan sweeps θ1 by π/2, so at waypoint 5 by π/4
    theta1 = [Operator(viewer.robot, plan.sections[k]).dihedrals[0] for k in (0, 5)]
    assert theta1[1] - theta1[0] == pytest.approx(math.pi / 4, abs=1e-9)
    assert viewer._theta_sliders[0].value == pytest.approx(math.degrees(math.remainder(theta1[1], 2 * math.pi)))
    viewer._play.value = True
    time.sleep(0.4)
    viewer._play.value = False
    assert viewer._timeline.value != pytest.approx(0.55)  # playback advanced (or looped)


def test_plan_button_without_planner_says_so(tmp_path, monkeypatch):
    # an installation without planner.plan: a None entry makes its import fail as a missing module would
    monkeypatch.setitem(sys.modules, "trunkplan.planner.plan", None)
    with Viewer(scene(tmp_path), port=0) as v:
        msg = v.plan_query("hold-tip", seed=0)
        assert msg.startswith("the planner is not available in this installation")
        assert v._plan_msg.content == msg
        assert v._plan_button.disabled
        assert v.plan is None


def test_plan_button_plans_a_query(tmp_path):
    sc = scene(tmp_path)
    with Viewer(sc, port=0) as v:
        v._query_box.value = "hold-tip"
        v._seed.value = 1
        v._plan_in_background()  # what the button does: plan in a thread, the GUI stays live
        assert v._plan_button.disabled
        end = time.monotonic() + 60
        while v._planning.is_set() and time.monotonic() < end:
            time.sleep(0.05)
        msg = v._plan_msg.content
        assert msg.startswith("hold-tip: SUCCESS"), msg
        assert not v._plan_button.disabled
        assert v.plan is not None and len(v.plan) >= 2 and not v._timeline.disabled
        np.testing.assert_allclose(v.sections, v.plan.sections[0])
        # the plan holds the tip (self_motion) and its last waypoint has the query's redundancy
        np.testing.assert_allclose(v.plan.tips, np.broadcast_to(v.plan.tips[0], v.plan.tips.shape), atol=1e-6)
        last = Operator(v.robot, v.plan.sections[-1])
        assert last.radii[0] == pytest.approx(0.78917, abs=1e-3)
        assert last.dihedrals == pytest.approx([-0.418, 1.381], abs=1e-3)


def _spawn_view(path, ignore_sigint: bool = False) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # ignore_sigint: start the viewer as a background job of a non-interactive shell does
    # (``sh -c 'pytest … &'``, CI runners): SIGINT inherited as SIG_IGN, so Python installs no handler
    preexec = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignore_sigint else None
    return subprocess.Popen([sys.executable, "-m", "trunkplan.cli", "view", str(path), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, preexec_fn=preexec)


def _read_url(proc) -> str:
    line = proc.stdout.readline()
    assert "view-test at http://127.0.0.1:" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
    return line.split(" at ")[1].split()[0]


def _stops(proc, sig=signal.SIGINT, codes=(0,)) -> None:
    """Send ``sig``; the viewer must exit with one of ``codes`` within 20 s (killed otherwise)."""
    try:
        proc.send_signal(sig)
        try:
            code = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the viewer did not exit within 20 s of {signal.Signals(sig).name}")
        assert code in codes, (code, proc.stderr.read())
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_view_cli_prints_url_serves_and_stops_on_a_signal(tmp_path, sig):
    proc = _spawn_view(write_scene(tmp_path))
    try:
        url = _read_url(proc)
        assert httpx.get(url, timeout=10).status_code == 200
    finally:
        _stops(proc, sig)


def test_ctrl_c_stops_the_viewer_when_sigint_was_inherited_ignored(tmp_path):
    """The clean-clone CI failure: pytest ran as a background job, so SIGINT reached the viewer ignored."""
    proc = _spawn_view(write_scene(tmp_path), ignore_sigint=True)
    try:
        assert httpx.get(_read_url(proc), timeout=10).status_code == 200
    finally:
        _stops(proc)


@pytest.mark.slow
def test_ctrl_c_stops_the_viewer_at_every_moment_of_start_up(tmp_path):
    """SIGINT during the imports, the scene loading and viser's start, right at the URL line, with a client on."""
    path = write_scene(tmp_path)
    t0 = time.monotonic()
    proc = _spawn_view(path)
    url = _read_url(proc)
    startup = time.monotonic() - t0
    # a browser connected and served its scene: viser's event loop and worker pool are busy
    with connect(url.replace("http://", "ws://"), subprotocols=[f"viser-v{viser.__version__}"],
                 open_timeout=5) as ws:
        ws.recv(timeout=5)
        _stops(proc)
    # right after the URL line, before the main loop waits
    proc = _spawn_view(path)
    _read_url(proc)
    _stops(proc)
    # spread over start-up: within trunkplan view, where trimesh's `except BaseException` used to
    # swallow the KeyboardInterrupt, a stop request is honoured once start-up is over (exit 0); in
    # the first moments Python's own KeyboardInterrupt still ends the process (130, or killed by SIGINT)
    for fraction in (0.15, 0.5, 0.85):
        proc = _spawn_view(path)
        time.sleep(fraction * startup)
        _stops(proc, codes=(0, 130, -signal.SIGINT))


def test_view_cli_bad_input_exits_2(tmp_path, capsys):
    from trunkplan.cli import main

    path = write_scene(tmp_path)
    assert main(["view", str(path), "--plan", str(tmp_path / "none.json")]) == 2
    assert "plan file not found" in capsys.readouterr().err
    assert main(["view", str(path), "--port", "70000"]) == 2
    assert "--port" in capsys.readouterr().err
    # an address this machine does not have: viser tried 1000 ports, then waited forever, silent
    for host, words in (("192.0.2.1", "cannot listen on 192.0.2.1"),
                        ("no-such-host.invalid", "cannot resolve 'no-such-host.invalid'")):
        assert main(["view", str(path), "--port", "0", "--host", host]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"trunkplan view: --host: {words}") and len(err.splitlines()) == 1, err


def test_a_posture_beyond_the_limits_whose_tip_is_out_of_the_sliders_reach_is_shown(tmp_path):
    # section 1 stretched to twice its longest: the tip slider's initial value was outside its range,
    # and the viewer did not start (a ValueError from viser)
    far = [(0.9, 0.0, 0.0), (0.3, 0.0, 0.0), (0.3, 0.0, 0.0)]
    with Viewer(scene(tmp_path), posture=far, port=0) as v:
        assert "outside limits" in v._status.content
        assert all(s.min <= s.value <= s.max for s in v._tip_sliders + v._u_sliders + v._theta_sliders)


def test_a_ctrl_c_during_the_command_imports_exits_130_without_a_traceback(monkeypatch, capsys):
    """A SIGINT while main() imports the command's modules (where pydantic-core would wrap a
    KeyboardInterrupt into a SchemaError traceback) is a stop request: 130 and one line."""
    import trunkplan.cli as cli

    real = cli.build_parser

    def parser_interrupted(command):
        os.kill(os.getpid(), signal.SIGINT)  # delivered now: the handler runs before the next bytecode
        return real(command)

    monkeypatch.setattr(cli, "build_parser", parser_interrupted)
    for before in (signal.default_int_handler, signal.SIG_IGN):  # SIG_IGN: inherited by a background job
        previous = signal.signal(signal.SIGINT, before)
        try:
            assert cli.main(["plan", "fig1-hold-tip", "--json"]) == 130
            assert signal.getsignal(signal.SIGINT) is before  # the disposition is given back
        finally:
            signal.signal(signal.SIGINT, previous)
        err = capsys.readouterr().err
        assert err.strip() == "trunkplan plan: interrupted"
    # a command that serves until Ctrl-C is stopped by it as during its own start-up: exit 0, quiet
    # (README: view "serves until Ctrl+C or SIGTERM (exit 0)"; it exited 130 on a slow start-up)
    for argv in (["view", "fig1-hold-tip", "--port", "0"], ["controller-sim", "--port", "0"]):
        assert cli.main(argv) == 0
        assert capsys.readouterr().err == ""
