"""``trunkplan render``: PNGs of the right size that show the trunk where kinematics puts it."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
from mpl_toolkits.mplot3d import proj3d
from PIL import Image
from tests.view_helpers import BENT, write_plan, write_scene
from trunkplan.cli import main
from trunkplan.kinematics import forward
from trunkplan.planner.collision import TrunkChecker
from trunkplan.planner.scene import load_scene
from trunkplan.viewer.geometry import COLLISION_COLOR, posture_geometry
from trunkplan.viewer.render import Picture, render_figure, section_rgb

SCENES = Path(__file__).resolve().parent.parent / "scenes"

EMPTY = """\
format: trunkplan-scene/1
name: empty
robot: octarm-vi
"""


def _pixels(fig, points) -> np.ndarray:
    """RGB (0..1) of the figure's pixels at the projections of 3-D points in its 3-D axes."""
    fig.canvas.draw()
    ax = fig.axes[0]
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3] / 255.0
    h = img.shape[0]
    out = []
    for p in points:
        x, y, _ = proj3d.proj_transform(*p, ax.get_proj())
        px, py = ax.transData.transform((x, y))
        out.append(img[int(round(h - py)), int(round(px))])
    return np.array(out)


def _mid_points(robot, secs) -> list[np.ndarray]:
    g = posture_geometry(robot, secs, 9)
    return [c.points[4] for c in g.curves]  # the middle of each bending part


def _same_hue(rgb, ref) -> bool:
    a, b = np.asarray(rgb, dtype=float), np.asarray(ref, dtype=float)
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b))) > 0.985


def test_each_section_is_drawn_in_its_colour_where_kinematics_puts_it(tmp_path):
    (tmp_path / "empty.yaml").write_text(EMPTY)
    sc = load_scene(tmp_path / "empty.yaml")
    fig = render_figure(Picture(sc, postures=[BENT], skeleton=False, size=(600, 500)))
    assert fig.get_size_inches() * fig.dpi == pytest.approx((600, 500))
    px = _pixels(fig, _mid_points(sc.robot, BENT))
    for i, rgb in enumerate(px):
        assert _same_hue(rgb, section_rgb(i)), (i, rgb, section_rgb(i))
    # and the background far from the trunk is not a section colour
    corner = np.asarray(fig.canvas.buffer_rgba())[5, 5, :3] / 255.0
    assert not any(_same_hue(corner, section_rgb(i)) for i in range(3))


def test_a_colliding_section_is_drawn_red(tmp_path):
    curve = posture_geometry(load_scene(write_scene(tmp_path)).robot, BENT, 9).curves[1]
    # a ball over the middle of section 2, off its axis (fcl's signed distance can stall on the axis)
    centre = curve.points[4] + 0.04 * curve.frames[4][:, 0]
    (tmp_path / "hit.yaml").write_text(EMPTY.replace("name: empty", "name: hit") + (
        f"obstacles:\n  - {{name: blob, shape: sphere, radius: 0.05, position: {centre.tolist()}}}\n"))
    sc = load_scene(tmp_path / "hit.yaml")
    checker = TrunkChecker(sc.robot, sc.obstacles)
    res = checker.check(BENT)
    assert res.in_collision and res.section == 2
    fig = render_figure(Picture(sc, postures=[BENT], checker=checker, skeleton=False, size=(600, 500)))
    mids = _mid_points(sc.robot, BENT)
    px = _pixels(fig, [mids[0], mids[2]])
    assert _same_hue(px[0], section_rgb(0)) and _same_hue(px[1], section_rgb(2))  # the others keep theirs
    red = _pixels(fig, [mids[1]])[0] * 255  # inside the translucent obstacle: red dominates
    assert red[0] > red[1] + 60 and red[0] > red[2] + 60, red
    assert COLLISION_COLOR[0] > 200


def _image(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"), dtype=float)


def test_render_cli_writes_a_small_png_of_the_asked_size(tmp_path, capsys):
    scene = write_scene(tmp_path)
    out = tmp_path / "fig.png"
    posture = json.dumps([{"s": s, "kappa": k, "phi": p} for s, k, p in BENT])
    code = main(["render", str(scene), "--posture", posture, "--out", str(out), "--size", "640x480", "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    img = _image(out)
    assert img.shape == (480, 640, 3)
    assert out.stat().st_size == summary["bytes"] <= 200_000
    assert img.std() > 10.0  # not blank
    # the trunk's colours are in the picture (shaded, quantized: compare hues)
    flat = img.reshape(-1, 3)
    norm = flat / np.maximum(np.linalg.norm(flat, axis=1, keepdims=True), 1e-9)
    for i in range(3):
        ref = np.asarray(section_rgb(i)) / np.linalg.norm(section_rgb(i))
        assert np.sum(norm @ ref > 0.995) > 200, i
    sc = load_scene(scene)
    assert summary["check"] == TrunkChecker(sc.robot, sc.obstacles).check(BENT).as_dict()


def test_render_cli_overlays_a_plan(tmp_path, capsys):
    scene = write_scene(tmp_path)
    plan = write_plan(tmp_path, load_scene(scene).robot)
    out = tmp_path / "plan.png"
    assert main(["render", str(scene), "--plan", str(plan), "--out", str(out), "--size", "500x400", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    last = json.loads(plan.read_text())["trajectory"][-1]["sections"]
    np.testing.assert_allclose([[s["s"], s["kappa"], s["phi"]] for s in summary["posture"]],
                               [[s["s"], s["kappa"], s["phi"]] for s in last])
    assert _image(out).shape == (400, 500, 3)


def test_render_cli_solution_space(tmp_path, capsys):
    scene = write_scene(tmp_path)
    out = tmp_path / "space.png"
    code = main(["render", str(scene), "--query", "hold-tip", "--solution-space", "--slices", "2", "--angles", "10",
                 "--out", str(out), "--size", "900x500", "--quiet", "--json"])
    assert code == 0
    s = json.loads(capsys.readouterr().out)["solution_space"]
    assert s["samples"] == 2 * 10 * 10
    assert sum(s["fractions"].values()) == pytest.approx(1.0)
    tip = forward([tuple(r) for r in BENT], load_scene(scene).robot.dead_lengths).tip  # the query start's tip
    np.testing.assert_allclose(s["tip"], tip, atol=1e-12)
    assert _image(out).shape == (500, 900, 3)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--plan", "missing.json"], "plan file not found"),
        (["--posture", "[[0.4, 0, 0]]"], "--posture: expected 3 sections"),
        (["--query", "nope"], "no query 'nope'"),
        (["--solution-space", "--tip", "0,0,3"], "--solution-space: tip: .*cannot be reached"),
    ],
)
def test_render_cli_bad_input_exits_2(tmp_path, capsys, extra, message):
    scene = write_scene(tmp_path)
    out = tmp_path / "x.png"
    assert main(["render", str(scene), "--out", str(out), "--quiet", *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("trunkplan render: ") and err.count("\n") == 1
    assert re.search(message, err), err
    assert not out.exists()


def test_render_cli_bad_scene_and_options(tmp_path, capsys):
    assert main(["render", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "x.png")]) == 2
    assert "none.yaml" in capsys.readouterr().err
    assert main(["render", str(write_scene(tmp_path)), "--out", str(tmp_path / "x.jpg")]) == 2
    assert "expected a .png" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["render", "s.yaml", "--out", "x.png", "--size", "big"])
    assert info.value.code == 2


SHIPPED = sorted(SCENES.glob("*.yaml"))
assert SHIPPED, "the shipped scenes are part of the checkout"


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_scene_renders(tmp_path, path):
    out = tmp_path / f"{path.stem}.png"
    assert main(["render", str(path), "--out", str(out), "--size", "400x320", "--quiet"]) == 0
    img = _image(out)
    assert img.shape == (320, 400, 3) and img.std() > 10.0
