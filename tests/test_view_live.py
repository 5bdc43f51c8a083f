"""The viewer shows a live session: the real engine against the embedded simulated controller.

The shown trunk and obstacle meshes are checked against geometry recomputed here from the run's
log (forward kinematics, the scripted polyline), not against the viewer's own state.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from trunkplan.cli._controller import controller_for
from trunkplan.planner.collision import TrunkChecker
from trunkplan.planner.scene import load_scene
from trunkplan.viewer.geometry import posture_geometry, tube_mesh
from trunkplan.viewer.live import LiveRun
from trunkplan.viewer.viewer import AROUND, SAMPLES, Viewer

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _polyline_distance(points: np.ndarray, p: np.ndarray) -> float:
    best = np.inf
    for a, b in zip(points[:-1], points[1:], strict=True):
        t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        best = min(best, float(np.linalg.norm(a + t * (b - a) - p)))
    return best


def test_viewer_animates_a_live_session():
    scene = load_scene(ROOT / "scenes" / "fig1-hold-tip.yaml")
    # the ball goes 0.59 m, never nearer the trunk than half a metre: what is checked is what the
    # viewer shows of the run, whatever a loaded machine lets the trunk do (the dodge is
    # tests/test_live.py's; two full runs here saw it touch the ball at 0.3 m/s)
    crossing = scene.query("live-ball-crossing")
    query = dataclasses.replace(crossing, moving=(
        dataclasses.replace(crossing.moving[0], waypoints=((0.6, 0.0, 0.75), (0.6, 0.45, 0.75))),))
    start = [[s.s, s.kappa, s.phi] for s in query.start]
    origin = np.asarray(scene.obstacle("ball").position, dtype=float)
    course = np.vstack([origin[None], np.asarray(query.moving[0].waypoints, dtype=float)])
    with Viewer(scene, posture=start, query=query.name, port=0) as viewer:
        ball = viewer._obstacles["ball"]
        run = LiveRun(viewer, query, lambda: controller_for(scene.robot, None, start, realtime_priority=10),
                      speed=0.3)
        assert run._button is not None and run._button.label == "run live"  # the embedded simulator: runs from the page
        # wait() returns once the end is shown, not when the session ends: `view --live` stops
        # the server right after it, and drawing the last frame then warned "Queued a
        # SetPositionMessage on a closed connection" (here the last frame takes 0.5 s longer)
        show_last = run._show_last
        run._show_last = lambda: (time.sleep(0.5), show_last())
        assert run.start()
        assert not run.start()  # one run at a time
        shown, infos = [], set()
        while run.running:
            time.sleep(0.1)
            shown.append(origin + np.asarray(ball.position, dtype=float))
            infos.add(run._info.content.split("**")[1] if "**" in run._info.content else "")
        doc = run.wait(30)
        assert doc is not None and doc["status"] == "SUCCEEDED", doc and doc["detail"]
        assert "RUNNING" in infos and run.frames >= 10
        # the ball mesh moved along the scripted course, and went the whole way
        shown = np.array(shown)
        assert max(_polyline_distance(course, p) for p in shown) < 1e-9
        assert np.linalg.norm(shown - origin, axis=1).max() > 0.5
        # the end of the run is shown: the last logged measured posture and ball position
        last = doc["log"][-1]
        secs = np.array([[x["s"], x["kappa"], x["phi"]] for x in last["sections"]])
        np.testing.assert_allclose(viewer.sections, secs, atol=1e-12)
        np.testing.assert_allclose(origin + ball.position, last["obstacles"]["ball"], atol=1e-6)
        geom = posture_geometry(scene.robot, secs, SAMPLES)
        for tube, curve in zip(viewer._tubes, geom.curves, strict=True):
            np.testing.assert_allclose(tube.vertices, tube_mesh(curve, AROUND)[0], atol=1e-5)
        # the status check sees the ball where it is shown
        moved = [dataclasses.replace(o, position=np.array(last["obstacles"]["ball"])) if o.name == "ball" else o
                 for o in scene.obstacles]
        expect = TrunkChecker(scene.robot, moved).check([tuple(r) for r in secs]).min_clearance
        assert viewer.result.min_clearance == pytest.approx(expect, abs=1e-9)
        assert "SUCCEEDED" in run._info.content and "min clearance" in run._info.content


def test_view_live_bad_input_exits_2(capsys):
    from trunkplan.cli import main

    assert main(["view", "fig1-hold-tip", "--live", "reach-past-the-ball", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert "--live" in err and "has mode goal" in err and "live-ball-crossing" in err
    assert main(["view", "fig1-hold-tip", "--speed", "0.2", "--port", "0"]) == 2
    assert "--speed" in capsys.readouterr().err
    assert main(["view", "fig1-hold-tip", "--live", "--controller", "udp://x", "--port", "0"]) == 2
    assert "--controller" in capsys.readouterr().err


@pytest.mark.skipif(CHROMIUM is None, reason="REAL-BROWSER VIEWER TEST NOT RUN: no chromium on PATH")
def test_view_live_cli_in_a_browser():
    """``trunkplan view SCENE --live --controller URL`` runs the session at once; a browser sees its
    status and result, and has no button to start another run (the controller may be hardware)."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="REAL-BROWSER VIEWER TEST NOT RUN: no playwright")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    query = load_scene(ROOT / "scenes" / "fig1-hold-tip.yaml").query("live-ball-crossing")
    start = json.dumps([{"s": x.s, "kappa": x.kappa, "phi": x.phi} for x in query.start])
    sim = subprocess.Popen([sys.executable, "-m", "trunkplan.cli", "controller-sim", "--port", "0", "--start", start,
                            "--realtime-priority", "10"], stdout=subprocess.PIPE, text=True)
    controller = sim.stdout.readline().strip().rsplit(" ", 1)[1]
    proc = subprocess.Popen([sys.executable, "-m", "trunkplan.cli", "view", "fig1-hold-tip", "--live",
                             "--speed", "0.3", "--port", "0", "--controller", controller],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert "fig1-hold-tip at http://127.0.0.1:" in line, (line, proc.stderr.read() if proc.poll() else "")
        url = line.split(" at ")[1].split()[0]
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
            try:
                page = browser.new_page()
                page.goto(url, wait_until="load", timeout=60_000)
                page.get_by_text("Live", exact=True).first.wait_for(state="visible", timeout=30_000)
                page.get_by_text("SUCCEEDED", exact=True).first.wait_for(state="visible", timeout=60_000)
                assert page.get_by_text("min clearance", exact=False).count() >= 1
                assert page.get_by_text("never from this page", exact=False).count() >= 1
                assert page.get_by_role("button", name="run live").count() == 0
                assert page.get_by_role("button", name="reset posture").count() == 1  # buttons are found by role
            finally:
                browser.close()
    finally:
        sim.kill()
        sim.wait(5)
        proc.terminate()
        try:
            assert proc.wait(timeout=20) == 0, proc.stderr.read()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
