"""Static pictures with matplotlib (Agg, headless), after the paper's Figs. 1 and 7.

:func:`render_figure` draws a scene's obstacles, the trunk tube (sections in distinct colours,
violations in red / yellow), the section boundaries p1 … pn with the rigid-link skeleton of
§IV, the query's tip goal, and — for a plan — several waypoints overlaid with the tip path.
With a :class:`~trunkplan.viewer.solution_space.SolutionSpace` it adds θ1 × θ2 slices of the
solution space coloured by class and clearance. :func:`save_png` writes a compact PNG.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: never needs a display (must precede pyplot)

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import trimesh  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from .geometry import (  # noqa: E402
    COLLISION_COLOR,
    GOAL_COLOR,
    LIMIT_COLOR,
    OBSTACLE_COLOR,
    PostureGeometry,
    drawable_obstacles,
    posture_geometry,
    scene_bounds,
    section_color,
    section_violations,
    tube_mesh,
)
from .inputs import GoalMarks, PlanView  # noqa: E402
from .solution_space import COLLISION, LIMITS, NO_IK, VALID, SolutionSpace  # noqa: E402

#: Light direction for the Lambert shading of faces (world frame, towards the light).
_LIGHT = np.array([0.35, -0.55, 0.76]) / np.linalg.norm([0.35, -0.55, 0.76])
#: Class colours of solution-space samples (valid samples take the clearance colour map):
#: greys and a red: none of them is in the clearance colour map.
_CLASS_RGB = {NO_IK: (0.99, 0.99, 0.99), LIMITS: (0.76, 0.76, 0.79), COLLISION: (0.94, 0.45, 0.42)}
_CLEARANCE_CMAP = "viridis"


def _rgb(c) -> np.ndarray:
    return np.asarray(c, dtype=float) / 255.0


@dataclass
class Drawn:
    """One posture to draw: its geometry, per-section colours and an alpha."""

    geometry: PostureGeometry
    colors: list[np.ndarray]
    alpha: float = 1.0
    label: str = ""


@dataclass
class Picture:
    """What :func:`render_figure` draws (all optional but the scene)."""

    scene: object
    postures: list[np.ndarray] = field(default_factory=list)
    plan: PlanView | None = None
    frames: int = 5
    goals: GoalMarks | None = None
    checker: object | None = None
    space: SolutionSpace | None = None
    marker: tuple[float, float, float] | None = None  # (u, θ1, θ2) of the shown posture in the space
    title: str | None = None
    size: tuple[int, int] = (1000, 800)
    view: tuple[float, float] = (22.0, -60.0)
    skeleton: bool = True


# ------------------------------------------------------------------------------ 3-D scene


def _status(picture: Picture, sections: np.ndarray):
    """CheckResult of a posture (None without a checker)."""
    return None if picture.checker is None else picture.checker.check(sections)


def _section_colors(robot, sections, result) -> list[np.ndarray]:
    out = [_rgb(section_color(i)) for i in range(robot.n)]
    for i, bad in enumerate(section_violations(robot, sections)):
        if bad:
            out[i] = _rgb(LIMIT_COLOR)
    if result is not None:
        if result.self_collision:
            out = [_rgb(COLLISION_COLOR)] * robot.n
        elif result.in_collision and result.section is not None:
            out[result.section - 1] = _rgb(COLLISION_COLOR)
    return out


def _shade(verts: np.ndarray, faces: np.ndarray, color: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangles (F, 3, 3) and their Lambert-shaded RGBA colours (F, 4), two-sided."""
    tri = verts[faces]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-15)
    lam = 0.42 + 0.58 * np.abs(nrm @ _LIGHT)
    rgba = np.empty((len(faces), 4))
    rgba[:, :3] = np.clip(color[None, :] * lam[:, None], 0.0, 1.0)
    rgba[:, 3] = alpha
    return tri, rgba


def _obstacle_polys(obstacles, edge: float, hit: str | None) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    hit = None if hit is None else hit.split("#")[0]  # a point-cloud chunk NAME#i is drawn as the cloud NAME
    for ob in drawable_obstacles(obstacles):
        m = ob.world_mesh()
        # matplotlib sorts whole polygons by mean depth: big box faces would hide the trunk wrongly
        v, f = trimesh.remesh.subdivide_to_size(m.vertices, m.faces, max_edge=edge, max_iter=6)
        color = _rgb(COLLISION_COLOR) * 0.6 + 0.4 * _rgb(OBSTACLE_COLOR) if ob.name == hit else _rgb(OBSTACLE_COLOR)
        out.append(_shade(np.asarray(v), np.asarray(f), color, 0.38))
    return out


def _set_equal(ax, lo: np.ndarray, hi: np.ndarray) -> None:
    c = 0.5 * (lo + hi)
    half = 0.5 * float(np.max(hi - lo)) * 1.05 + 1e-9
    ax.set_xlim(c[0] - half, c[0] + half)
    ax.set_ylim(c[1] - half, c[1] + half)
    ax.set_zlim(max(c[2] - half, min(lo[2], 0.0)), max(c[2] - half, min(lo[2], 0.0)) + 2 * half)
    ax.set_box_aspect((1.0, 1.0, 1.0), zoom=1.06)


def _plan_frames(plan: PlanView, frames: int) -> list[int]:
    if len(plan) <= frames:
        return list(range(len(plan)))
    return sorted({int(round(x)) for x in np.linspace(0, len(plan) - 1, max(frames, 2))})


def _draw_scene(ax, picture: Picture) -> str:
    """Draw the 3-D panel; return a one-line status of the last posture."""
    scene = picture.scene
    robot = scene.robot
    drawn: list[Drawn] = []
    results = []
    if picture.plan is not None:
        idx = _plan_frames(picture.plan, picture.frames)
        for j, k in enumerate(idx):
            secs = picture.plan.sections[k]
            res = _status(picture, secs)
            results.append(res)
            alpha = 1.0 if j == len(idx) - 1 else 0.25 + 0.45 * j / max(len(idx) - 1, 1)
            drawn.append(Drawn(posture_geometry(robot, secs, 16), _section_colors(robot, secs, res), alpha))
    for secs in picture.postures:
        res = _status(picture, secs)
        results.append(res)
        drawn.append(Drawn(posture_geometry(robot, secs, 20), _section_colors(robot, secs, res)))

    extra = [picture.plan.tips] if picture.plan is not None else []
    if picture.goals is not None:
        extra += [picture.goals.tips, picture.goals.path, picture.goals.section_ends]
    extra_pts = np.vstack(extra) if extra else np.zeros((0, 3))
    lo, hi = scene_bounds(scene.obstacles, [d.geometry for d in drawn], extra_pts)
    size = float(np.max(hi - lo))

    hit = next((r.nearest_obstacle for r in reversed(results) if r is not None and r.in_collision), None)
    polys = _obstacle_polys(scene.obstacles, size / 14.0, hit)
    for d in drawn:
        for curve, color in zip(d.geometry.curves, d.colors, strict=True):
            v, f = tube_mesh(curve, around=12)
            tri, rgba = _shade(v, f, color, d.alpha)
            if d.alpha < 1.0:  # earlier plan frames: lighter, so the last posture stands out
                rgba[:, :3] = 1.0 - (1.0 - rgba[:, :3]) * (0.45 + 0.55 * d.alpha)
            polys.append((tri, rgba))
    if polys:
        coll = Poly3DCollection(np.concatenate([p[0] for p in polys]), facecolors=np.concatenate([p[1] for p in polys]),
                                linewidths=0.0, edgecolors="none")
        ax.add_collection3d(coll)

    last = drawn[-1].geometry if drawn else None
    if last is not None and picture.skeleton:
        sk = last.skeleton
        ax.plot(*sk.T, ls="--", lw=1.0, color="0.15", zorder=10)
        ax.scatter(*last.boundaries.T, s=18, color="black", depthshade=False, zorder=11)
        for i, p in enumerate(last.boundaries):
            ax.text(*(p + 0.025 * size), f"p{i + 1}", fontsize=8, color="0.1", zorder=12)
        if robot.n == 3 and picture.plan is None:  # Fig. 7(a): the triangles O p2 p3 and O p1 p2
            o = np.zeros(3)
            tris = [np.array([o, sk[2], sk[3]]), np.array([o, sk[1], sk[2]])]
            ax.add_collection3d(Poly3DCollection(tris, facecolors=[(0.2, 0.2, 0.2, 0.08)] * 2,
                                                 edgecolors=[(0.2, 0.2, 0.2, 0.5)] * 2, linewidths=0.6))
    if picture.plan is not None:
        tips = picture.plan.tips
        ax.plot(*tips.T, color="black", lw=1.6, zorder=13, label="tip path")
        ax.scatter(*tips[0], s=30, marker="o", color="white", edgecolors="black", depthshade=False, zorder=14)
    g = picture.goals
    gold = _rgb(GOAL_COLOR)
    if g is not None:
        if len(g.tips):
            ax.scatter(*g.tips.T, s=140, marker="*", color=gold, edgecolors="black", linewidths=0.6,
                       depthshade=False, zorder=15, label="tip goal")
        if len(g.path):
            ax.plot(*g.path.T, ls="-", lw=2.2, color=gold, zorder=15, label="tip path goal")
        if len(g.section_ends):
            ax.scatter(*g.section_ends.T, s=70, marker="D", color=gold, edgecolors="black", linewidths=0.6,
                       depthshade=False, zorder=15, label="section-end goal")
    ax.scatter([0], [0], [0], s=30, marker="s", color="0.3", depthshade=False, zorder=9)

    _set_equal(ax, lo, hi)
    ax.view_init(elev=picture.view[0], azim=picture.view[1])
    unit = "" if scene.name.endswith("paper-units") else " [m]"
    ax.set_xlabel("x" + unit)
    ax.set_ylabel("y" + unit)
    ax.set_zlabel("z" + unit)
    ax.tick_params(labelsize=7)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_pane_color((0.97, 0.97, 0.97, 1.0))
    handles = [Patch(color=c, label=f"section {i + 1}") for i, c in enumerate(_rgb(section_color(i))
                                                                            for i in range(robot.n))]
    handles += [Patch(color=_rgb(COLLISION_COLOR), label="collision"), Patch(color=_rgb(LIMIT_COLOR),
                                                                             label="outside limits")]
    h2, _ = ax.get_legend_handles_labels()
    ax.legend(handles=handles + h2, loc="upper left", fontsize=7, framealpha=0.85)
    return _status_line(results[-1] if results else None)


def _status_line(res) -> str:
    if res is None:
        return ""
    if res.valid:
        if math.isfinite(res.min_clearance):
            return f"valid · clearance {1000 * res.min_clearance:.1f} mm to {res.nearest_obstacle}"
        return "valid · no obstacles"
    bits = []
    if not res.within_limits:
        bits.append("outside limits")
    if res.in_collision:
        bits.append(f"in collision with {res.nearest_obstacle} (section {res.section})")
    if res.self_collision:
        bits.append("self-collision")
    return "INVALID: " + ", ".join(bits)


# ------------------------------------------------------------------------------ solution space


def space_image(space: SolutionSpace, k: int, vmax: float) -> np.ndarray:
    """RGB image (a, b, 3) of slice ``k``: θ1 down the rows, θ2 across; valid samples by clearance."""
    cmap = plt.get_cmap(_CLEARANCE_CMAP)
    st = space.status[k]
    img = np.empty(st.shape + (3,))
    for cls, rgb in _CLASS_RGB.items():
        img[st == cls] = rgb
    valid = st == VALID
    c = space.clearance[k]
    finite = np.isfinite(c)
    val = np.where(finite, np.clip(c / vmax, 0.0, 1.0), 1.0) if vmax > 0 else np.ones_like(c)
    img[valid] = cmap(np.where(np.isnan(c), 1.0, val))[valid][:, :3]
    return img


def _draw_space(fig, gs_cell, picture: Picture) -> None:
    space = picture.space
    k = len(space.u)
    cols = 2 if k > 1 else 1
    rows = math.ceil(k / cols)
    sub = gs_cell.subgridspec(rows + 1, cols, height_ratios=[1.0] * rows + [0.06], hspace=0.6, wspace=0.35)
    c = space.clearance[np.isfinite(space.clearance)]
    vmax = float(c.max()) if c.size else 0.0
    deg = np.degrees
    t1, t2 = space.theta1, space.theta2
    h1 = 0.5 * (t1[1] - t1[0]) if len(t1) > 1 else 0.5
    h2 = 0.5 * (t2[1] - t2[0]) if len(t2) > 1 else 0.5
    extent = (deg(t2[0] - h2), deg(t2[-1] + h2), deg(t1[0] - h1), deg(t1[-1] + h1))  # pixel centres = samples
    best = None
    if np.any(space.status == VALID):
        score = np.where(space.status == VALID, np.nan_to_num(space.clearance, nan=0.0, posinf=1e9), -np.inf)
        best = np.unravel_index(int(np.argmax(score)), score.shape)
    for j in range(k):
        ax = fig.add_subplot(sub[j // cols, j % cols])
        ax.imshow(space_image(space, j, vmax), extent=extent, origin="lower", aspect="auto", interpolation="nearest")
        ax.set_title(f"r1 = {space.r1[j]:.4g} (u = {space.u[j]:.2f})", fontsize=8)
        ax.set_xlabel("θ2 [deg]", fontsize=7)
        ax.set_ylabel("θ1 [deg]", fontsize=7)
        ax.tick_params(labelsize=6)
        if picture.marker is not None and abs(picture.marker[0] - space.u[j]) < 1e-9:
            m1, m2 = (float(np.angle(np.exp(1j * a))) for a in picture.marker[1:])  # wrap into [-π, π)
            ax.plot(deg(m2), deg(m1), marker="+", ms=12, mew=2.2, color="black")
        if best is not None and best[0] == j:
            ax.plot(deg(t2[best[2]]), deg(t1[best[1]]), marker="*", ms=11, color="white", markeredgecolor="black")
    cax = fig.add_subplot(sub[rows, :])
    sm = plt.cm.ScalarMappable(cmap=_CLEARANCE_CMAP, norm=plt.Normalize(0.0, max(vmax, 1e-9) * 1000.0))
    cb = fig.colorbar(sm, cax=cax, orientation="horizontal")
    cb.set_label("clearance of valid postures [mm]  (★ largest, + shown posture)", fontsize=7)
    cb.ax.tick_params(labelsize=6)
    handles = [Patch(facecolor=_CLASS_RGB[c], edgecolor="0.5", linewidth=0.6, label=name)
               for c, name in ((NO_IK, "no IK"), (LIMITS, "outside limits"), (COLLISION, "in collision"))]
    cax.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 1.15), fontsize=7, ncol=3, frameon=False)


# ------------------------------------------------------------------------------ figure and file


def render_figure(picture: Picture):
    """The matplotlib Figure of a :class:`Picture` (close it with ``plt.close(fig)``)."""
    w, h = picture.size
    dpi = 100
    fig = plt.figure(figsize=(w / dpi, h / dpi), dpi=dpi)
    if picture.space is not None:
        gs = fig.add_gridspec(1, 2, width_ratios=[1.15, 1.0], left=0.0, right=0.97, top=0.9, bottom=0.08, wspace=0.08)
        ax = fig.add_subplot(gs[0, 0], projection="3d", computed_zorder=False)
        status = _draw_scene(ax, picture)
        _draw_space(fig, gs[0, 1], picture)
    else:
        ax = fig.add_axes((0.0, 0.0, 1.0, 0.92), projection="3d", computed_zorder=False)
        status = _draw_scene(ax, picture)
    title = picture.title if picture.title is not None else picture.scene.name
    fig.suptitle(title, fontsize=11, y=0.985)
    if status:
        fig.text(0.5, 0.935, status, ha="center", fontsize=8.5,
                 color="#b02020" if status.startswith("INVALID") else "0.2")
    return fig


def save_png(fig, path: str | Path, colors: int = 256) -> Path:
    """Write ``fig`` as PNG; quantized to ``colors`` colours (0: full RGB) so pictures stay small."""
    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=fig.dpi)
    plt.close(fig)
    if colors:
        from PIL import Image

        buf.seek(0)
        img = Image.open(buf).convert("RGB").quantize(colors=colors, method=Image.Quantize.FASTOCTREE)
        path.parent.mkdir(parents=True, exist_ok=True)
        img.save(path, format="PNG", optimize=True)
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(buf.getvalue())
    return path


def section_rgb(i: int) -> tuple[float, float, float]:
    """The matplotlib colour of section ``i`` (0-based), e.g. to find it in a picture."""
    return tuple(_rgb(section_color(i)))

