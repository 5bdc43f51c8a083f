"""Big solution-space maps in chunks (link sets × r1 slices), and `render --solution-space --out map.npz`."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
from trunkplan import locations
from trunkplan.kinematics import frames_from_sections
from trunkplan.planner.collision import TrunkChecker
from trunkplan.planner.scene import load_scene
from trunkplan.viewer.inputs import initial_posture
from trunkplan.viewer.operator import Operator
from trunkplan.viewer.solution_space import VALID, sample_solution_map, sample_solution_space, slice_positions

SCENE = locations.scenes_dir() / "fig1-hold-tip.yaml"


def _setup():
    scene = load_scene(SCENE)
    op = Operator(scene.robot, initial_posture(scene, scene.queries[0]))
    return scene, op


def test_chunked_map_equals_the_one_batch_sampling_and_its_postures_reach_the_tip():
    scene, op = _setup()
    u = slice_positions(3)
    whole = sample_solution_space(scene.robot, TrunkChecker(scene.robot, scene.obstacles), op.tip, op.links, u=u,
                                  angles=12, show_progress=False)
    smap = sample_solution_map(SCENE, op.tip, [op.links, 1.05 * op.links], u, angles=12, show_progress=False)
    assert smap.status.shape == smap.clearance.shape == (2, 3, 12, 12)
    assert np.array_equal(smap.status[0], whole.status)
    assert np.array_equal(smap.clearance[0], whole.clearance, equal_nan=True)
    # the second link set is a different map (longer links reach the tip in other postures)
    assert not np.array_equal(smap.status[1], smap.status[0])
    # forward kinematics of valid samples of the longer links: the tip is on the goal
    i = np.argwhere(smap.status[1] == VALID)[:20]
    assert len(i)
    secs = smap.sections[1][tuple(i.T)]
    ends = frames_from_sections(secs[..., 0], secs[..., 1], secs[..., 2], scene.robot.dead_lengths)[..., :3, 3]
    assert np.allclose(ends[:, -1], op.tip, atol=1e-9)


def test_render_writes_a_machine_readable_map(tmp_path):
    out = tmp_path / "map.npz"
    r = subprocess.run([sys.executable, "-m", "trunkplan.cli", "render", "fig1-hold-tip", "--solution-space",
                        "--out", str(out), "--angles", "8", "--slices", "2", "--link-scales", "1,1.1", "--quiet"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    d = np.load(out)
    assert d["status"].shape == (2, 2, 8, 8) and d["clearance"].shape == (2, 2, 8, 8)
    assert d["theta1"].shape == (8,) and d["links"].shape == (2, 3) and d["r1"].shape == (2, 2)
    assert np.allclose(d["links"][1], 1.1 * d["links"][0])
    assert list(d["class_names"]) == ["no IK", "outside limits", "in collision", "valid"]
    valid = d["status"] == VALID
    assert np.all(np.isfinite(d["clearance"][valid]) | np.isinf(d["clearance"][valid]))
    assert np.all(np.isnan(d["clearance"][~valid]))
    assert np.all((d["r1"] >= d["r1_lo"][:, None] - 1e-12) & (d["r1"] <= d["r1_hi"][:, None] + 1e-12))


def test_npz_without_solution_space_is_refused():
    r = subprocess.run([sys.executable, "-m", "trunkplan.cli", "render", "fig1-hold-tip", "--out", "x.npz"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--out" in r.stderr and "--solution-space" in r.stderr
