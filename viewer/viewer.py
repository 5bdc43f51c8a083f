"""The interactive viewer (viser): a scene, the trunk in operator mode, plan playback, planning a query.

viser serves its web client from the installed wheel, so the viewer works offline. The
:class:`Viewer` owns one :class:`viser.ViserServer` and binds its GUI to plain state:

* **Operator mode** — sliders for the tip, the redundancy (r1 … normalized to its eq. (4)
  bounds, θ1 …) and, where sections extend, the link lengths move the trunk live through the
  closed-form IK (:class:`~trunkplan.viewer.operator.Operator`);
* **Status** — every posture is checked with the planner's :class:`TrunkChecker`: sections out
  of limits turn yellow, a section touching an obstacle (and the obstacle) red, a self-contact
  turns the whole trunk red; clearance and the nearest obstacle are shown;
* **Plan** — a timeline slider (and play) over the waypoints of a plan, with the tip path;
* **Plan a query** — runs :func:`planner.plan.plan` on a scene query (imported lazily: the
  viewer says so when the planner is not installed) and loads the result on the timeline.

Server-side slider assignments run the same callbacks as a browser's, which is how the tests
drive it.
"""

from __future__ import annotations

import contextlib
import math
import sys
import threading
import time
from collections.abc import Callable

import numpy as np
import viser
from trunkplan.kinematics import KinematicsError, chord_bounds

from .geometry import (
    COLLISION_COLOR,
    GOAL_COLOR,
    LIMIT_COLOR,
    OBSTACLE_COLOR,
    obstacle_meshes,
    posture_geometry,
    scene_bounds,
    section_color,
    section_violations,
    tube_mesh,
)
from .inputs import InputError, PlanView, goal_marks, initial_posture, plan_from_mapping
from .operator import Operator

#: Backbone samples a section and vertices around the tube (fixed: meshes update in place).
SAMPLES, AROUND = 24, 16
#: Playback rate of the timeline [plan seconds per wall second] and its frame period [s].
PLAY_RATE, PLAY_PERIOD = 1.0, 0.05


def default_planner() -> tuple[Callable | None, str]:
    """``planner.plan.plan`` if it is installed, else (None, why not)."""
    try:
        from trunkplan.planner.plan import plan
    except ImportError as exc:
        return None, f"the planner is not available in this installation ({exc})"
    return plan, ""


class Viewer:
    """A viser server showing one scene.

    Parameters
    ----------
    scene : planner.scene.Scene
    plan : PlanView, optional — shown on the timeline
    posture : ndarray (n, 3), optional — the first posture (default: plan start, query start, straight)
    query : str, optional — the scene query whose goal is marked first
    host, port : where to listen (port 0: any free port)
    planner : callable ``(scene, query, seed=…) -> result with .to_dict()``, optional — default
        :func:`planner.plan.plan` when installed
    """

    def __init__(self, scene, plan: PlanView | None = None, posture=None, query: str | None = None,
                 host: str = "127.0.0.1", port: int = 8080, planner: Callable | None = None) -> None:
        from trunkplan.planner.collision import TrunkChecker

        self.scene = scene
        self.robot = scene.robot
        self.plan = plan
        self.checker = TrunkChecker(self.robot, scene.obstacles)
        self.query = scene.query(query) if query else (scene.queries[0] if scene.queries else None)
        self._start = np.asarray(posture, dtype=float) if posture is not None else initial_posture(
            scene, self.query, plan)
        self.operator = Operator(self.robot, self._start) if self.robot.n >= 2 else None
        self.sections = self._start.copy()
        self.result = None  # CheckResult of the shown posture
        self.message = ""
        if planner is None:
            self._planner, self._no_planner = default_planner()
        else:
            self._planner, self._no_planner = planner, ""
        self._host, self._port = host, port
        self._lock = threading.RLock()
        self._syncing = False
        self._stop = threading.Event()
        self._planning = threading.Event()
        self.server: viser.ViserServer | None = None

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> str:
        """Start serving; return the URL."""
        with contextlib.redirect_stdout(sys.stderr):  # viser's banner: stdout is for our own URL line
            self.server = viser.ViserServer(host=self._host, port=self._port,
                                            label=f"trunkplan · {self.scene.name}", verbose=False)
        # never open viser's public share tunnel (an outside relay): the viewer is local by design
        self.server.request_share_url = lambda verbose=True: None
        self.server.gui.configure_theme(show_share_button=False, control_width="large")
        with self._lock:
            self._build_scene()
            self._build_gui()
            self.show(self.sections, sync=True)
        self._player = threading.Thread(target=self._play_loop, name="trunkplan-view-play", daemon=True)
        self._player.start()
        return self.url

    @property
    def url(self) -> str:
        host = self.server.get_host()
        shown = "127.0.0.1" if host in ("0.0.0.0", "") else ("[::1]" if host == "::" else host)
        if ":" in shown and not shown.startswith("["):  # an IPv6 address goes in brackets in a URL
            shown = f"[{shown}]"
        return f"http://{shown}:{self.server.get_port()}/"

    def stop(self) -> None:
        """Stop the server and the playback thread (idempotent)."""
        self._stop.set()
        with self._lock:  # a frame being drawn finishes first; none starts after
            server, self.server = self.server, None
        if server is not None:
            with contextlib.redirect_stdout(sys.stderr):
                server.stop()

    def __enter__(self) -> Viewer:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def wait(self) -> None:
        """Block until :meth:`stop` or KeyboardInterrupt."""
        while not self._stop.wait(0.5):
            pass

    # ------------------------------------------------------------------ scene

    def _build_scene(self) -> None:
        sc = self.server.scene
        sc.set_up_direction("+z")
        g0 = posture_geometry(self.robot, self.sections, 4)
        extra = [] if self.plan is None else [self.plan.tips]
        lo, hi = scene_bounds(self.scene.obstacles, [g0], np.vstack(extra) if extra else ())
        reach = float(chord_bounds(self.robot)[:, 1].sum())
        lo, hi = np.minimum(lo, -0.5 * reach), np.maximum(hi, 0.5 * reach)
        self._size = float(np.max(hi - lo))
        cell = 10 ** math.floor(math.log10(self._size / 5))
        sc.add_grid("/grid", width=float(hi[0] - lo[0]) * 1.2, height=float(hi[1] - lo[1]) * 1.2,
                    position=(float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2), 0.0),
                    cell_size=cell, section_size=cell * 5)
        sc.add_frame("/base", axes_length=0.12 * self._size, axes_radius=0.004 * self._size)
        self._obstacles = {}
        self._ob_index = {o.name: j for j, o in enumerate(self.scene.obstacles)}
        self._ob_origin = {o.name: np.asarray(o.position, dtype=float) for o in self.scene.obstacles}
        for name, v, f in obstacle_meshes(self.scene.obstacles):
            self._obstacles[name] = sc.add_mesh_simple(f"/obstacles/{name}", v, f, color=OBSTACLE_COLOR,
                                                       opacity=0.55, side="double")
        self._tubes = []
        self._joints = []
        geom = posture_geometry(self.robot, self.sections, SAMPLES)
        for i, curve in enumerate(geom.curves):
            v, f = tube_mesh(curve, AROUND)
            self._tubes.append(sc.add_mesh_simple(f"/trunk/section{i + 1}", v, f, color=section_color(i)))
            self._joints.append(sc.add_icosphere(f"/trunk/p{i + 1}", radius=1.2 * curve.radius, color=(60, 60, 60),
                                                 opacity=0.7, position=geom.boundaries[i]))
        self._skeleton = sc.add_line_segments("/trunk/skeleton", self._skeleton_segments(geom), (40, 40, 40),
                                              thickness=0.004 * self._size)
        self._goal_nodes: list = []
        self._show_goal(self.query)
        self._plan_path = None
        self._show_plan_path()
        centre = 0.5 * (lo + hi)
        self.server.initial_camera.look_at = tuple(centre)
        self.server.initial_camera.position = tuple(centre + self._size * np.array([0.55, -0.85, 0.35]))

    @staticmethod
    def _skeleton_segments(geom) -> np.ndarray:
        sk = geom.skeleton
        return np.stack([sk[:-1], sk[1:]], axis=1)

    def _show_goal(self, query) -> None:
        for node in self._goal_nodes:
            node.remove()
        self._goal_nodes = []
        if query is None:
            return
        sc = self.server.scene
        marks = goal_marks(query)
        r = 0.02 * self._size
        for j, p in enumerate(marks.tips):
            self._goal_nodes.append(sc.add_icosphere(f"/goal/tip{j}", radius=r, color=GOAL_COLOR, position=p))
        for j, p in enumerate(marks.section_ends):
            self._goal_nodes.append(sc.add_icosphere(f"/goal/section_end{j}", radius=r, color=GOAL_COLOR,
                                                     position=p, wireframe=True))
        if len(marks.path) > 1:
            seg = np.stack([marks.path[:-1], marks.path[1:]], axis=1)
            self._goal_nodes.append(sc.add_line_segments("/goal/path", seg, GOAL_COLOR, thickness=0.006 * self._size))

    def _show_plan_path(self) -> None:
        if self._plan_path is not None:
            self._plan_path.remove()
            self._plan_path = None
        if self.plan is not None and len(self.plan) > 1:
            seg = np.stack([self.plan.tips[:-1], self.plan.tips[1:]], axis=1)
            self._plan_path = self.server.scene.add_line_segments("/plan/tip_path", seg, (20, 20, 20),
                                                                  thickness=0.004 * self._size)

    def move_obstacle(self, name: str, position) -> None:
        """Put obstacle ``name``'s centre at ``position`` [m] (live sessions): its mesh moves and the
        status check sees it there. KeyError when the scene has no such obstacle."""
        p = np.asarray(position, dtype=float).reshape(3)
        with self._lock:
            self.checker.move_obstacle(self._ob_index[name], p)
            mesh = self._obstacles.get(name)
            if mesh is not None:
                mesh.position = tuple(float(x) for x in p - self._ob_origin[name])

    # ------------------------------------------------------------------ GUI

    def _build_gui(self) -> None:
        gui = self.server.gui
        self._status = gui.add_markdown("")
        op = self.operator
        self._tip_sliders, self._u_sliders, self._theta_sliders, self._link_sliders = [], [], [], []
        with gui.add_folder("Operator mode"):
            if op is None:
                gui.add_markdown("A one-section trunk has no redundancy to steer.")
            else:
                reach = float(chord_bounds(self.robot)[:, 1].sum())
                step = 10 ** math.floor(math.log10(reach / 500))
                for axis, value in zip("xyz", op.tip, strict=True):
                    # a posture beyond the limits (shown, its section marked) can put the tip out of reach
                    s = gui.add_slider(f"tip {axis}", -reach, reach, step, float(np.clip(value, -reach, reach)),
                                       hint="tip position [m]")
                    s.on_update(lambda _e: self._from_sliders("tip"))
                    self._tip_sliders.append(s)
                for k in range(self.robot.n - 2):
                    s = gui.add_slider(f"r{k + 1} (normalized)", 0.0, 1.0, 0.001, float(np.clip(op.u[k], 0.0, 1.0)),
                                       hint=f"r{k + 1} = |p{k + 2}| within its bounds (eq. 4): 0 lower, 1 upper")
                    s.on_update(lambda _e: self._from_sliders("redundancy"))
                    self._u_sliders.append(s)
                for j in range(self.robot.n - 1):
                    s = gui.add_slider(f"θ{j + 1} [deg]", -180.0, 180.0, 0.5,
                                       float(np.clip(_deg(op.dihedrals[j]), -180.0, 180.0)),
                                       hint="dihedral angle of §IV")
                    s.on_update(lambda _e: self._from_sliders("redundancy"))
                    self._theta_sliders.append(s)
                for k, sec in enumerate(self.robot.sections):
                    if not sec.extensible:
                        continue
                    lo, hi = (float(v) for v in chord_bounds(self.robot)[k])
                    s = gui.add_slider(f"l{k + 1} [m]", round(lo, 4), round(hi, 4), 0.001,
                                       float(np.clip(op.links[k], lo, hi)), hint=f"chord length of section {k + 1}")
                    s.on_update(lambda _e: self._from_sliders("links"))
                    self._link_sliders.append((k, s))
            self._skeleton_box = gui.add_checkbox("show skeleton p1 … pn", True)
            self._skeleton_box.on_update(lambda _e: setattr(self._skeleton, "visible", self._skeleton_box.value))
            gui.add_button("reset posture").on_click(lambda _e: self.show(self._start, sync=True))
        with gui.add_folder("Plan"):
            self._plan_info = gui.add_markdown(self._plan_text())
            self._timeline = gui.add_slider("t [s]", 0.0, max(self._duration(), 1e-3), 0.01, 0.0,
                                            disabled=self.plan is None)
            self._timeline.on_update(lambda _e: self._from_timeline())
            self._play = gui.add_checkbox("play", False, disabled=self.plan is None)
        with gui.add_folder("Plan a query"):
            names = [q.name for q in self.scene.queries]
            if not names:
                gui.add_markdown("This scene has no queries.")
                self._query_box = None
            else:
                self._query_box = gui.add_dropdown("query", names, initial_value=self.query.name)
                self._query_box.on_update(lambda _e: self.select_query(self._query_box.value))
                self._seed = gui.add_number("seed", 0, min=0, step=1)
                self._plan_button = gui.add_button("plan", disabled=self._planner is None)
                self._plan_button.on_click(lambda _e: self._plan_in_background())
                self._plan_msg = gui.add_markdown(self._no_planner or "Plans the selected query from its start.")

    # ------------------------------------------------------------------ showing a posture

    def show(self, sections, sync: bool = False) -> None:
        """Show a posture, check it, update the status (and the sliders when ``sync``)."""
        with self._lock:
            secs = np.asarray(sections, dtype=float)
            if self.operator is not None and sync:
                self.operator.set_posture(secs)
                self._sync_sliders()
            self.sections = secs
            self.result = self.checker.check(secs)
            geom = posture_geometry(self.robot, secs, SAMPLES)
            colors = self._colors(secs, self.result)
            for tube, joint, curve, p, c in zip(self._tubes, self._joints, geom.curves, geom.boundaries, colors,
                                                strict=True):
                tube.vertices = tube_mesh(curve, AROUND)[0].astype(np.float32)
                tube.color = c
                joint.position = tuple(p)
            self._skeleton.points = self._skeleton_segments(geom).astype(np.float32)
            hit = self.result.nearest_obstacle if self.result.in_collision else None
            for name, mesh in self._obstacles.items():
                mesh.color = COLLISION_COLOR if name == hit else OBSTACLE_COLOR
            self._status.content = self._status_text(geom)

    def _colors(self, secs, result) -> list[tuple[int, int, int]]:
        out = [section_color(i) for i in range(self.robot.n)]
        for i, bad in enumerate(section_violations(self.robot, secs)):
            if bad:
                out[i] = LIMIT_COLOR
        if result.self_collision:
            out = [COLLISION_COLOR] * self.robot.n
        elif result.in_collision and result.section is not None:
            out[result.section - 1] = COLLISION_COLOR
        return out

    def _status_text(self, geom) -> str:
        r = self.result
        if r.valid:
            head = "**valid**"
        else:
            bad = ([] if r.within_limits else ["outside limits"]) + (
                [f"in collision with {r.nearest_obstacle} (section {r.section})"] if r.in_collision else []) + (
                ["self-collision"] if r.self_collision else [])
            head = "**INVALID**: " + ", ".join(bad)
        if math.isfinite(r.min_clearance):
            clear = f"clearance **{1000 * r.min_clearance:.1f} mm** to {r.nearest_obstacle} (section {r.section})"
        else:
            clear = "no obstacles"
        tip = ", ".join(f"{v:.3f}" for v in geom.tip)
        lines = [f"{head} · {clear}", "", f"tip [{tip}] m"]
        op = self.operator
        if op is not None and op.n >= 3:
            for k, (lo, hi) in enumerate(op.radius_bounds()):
                lines += ["", f"r{k + 1} = {op.radii[k]:.4f} m in [{lo:.4f}, {hi:.4f}] (eq. 4)"]
        if self.message:
            lines += ["", f"_{self.message}_"]
        lines += ["", "| section | s [m] | κ [1/m] | φ [deg] | limits |", "|---|---|---|---|---|"]
        bad = section_violations(self.robot, self.sections)
        for i, (s, k, p) in enumerate(self.sections):
            lines.append(f"| {i + 1} | {s:.3f} | {k:.3f} | {_deg(p):.1f} | {'**out**' if bad[i] else 'ok'} |")
        return "\n".join(lines)

    def _sync_sliders(self) -> None:
        op = self.operator
        self._syncing = True
        try:
            for s, v in zip(self._tip_sliders, op.tip, strict=True):
                s.value = float(np.clip(v, s.min, s.max))
            for s, v in zip(self._u_sliders, op.u, strict=True):
                s.value = float(np.clip(v, s.min, s.max))
            for s, v in zip(self._theta_sliders, op.dihedrals, strict=True):
                s.value = float(np.clip(_deg(v), s.min, s.max))
            for k, s in self._link_sliders:
                s.value = float(np.clip(op.links[k], s.min, s.max))
        finally:
            self._syncing = False

    def _from_sliders(self, what: str) -> None:
        """A slider moved: solve the IK for the new tip / redundancy / links and show the posture."""
        if self._syncing or self.operator is None:
            return
        with self._lock:
            op = self.operator
            try:
                if what == "tip":
                    op.set_tip([s.value for s in self._tip_sliders])
                elif what == "links":
                    links = op.links.copy()
                    for k, s in self._link_sliders:
                        links[k] = s.value
                    op.set_links(links)
                else:
                    op.set_redundancy([s.value for s in self._u_sliders],
                                      [math.radians(s.value) for s in self._theta_sliders])
                self.message = ""
            except (KinematicsError, ValueError) as exc:
                self.message = f"no IK: {exc}"
                self._sync_sliders()  # back to the last posture that has one
            self.show(np.array(op.sections, dtype=float))

    # ------------------------------------------------------------------ plan and playback

    def _duration(self) -> float:
        return 0.0 if self.plan is None else self.plan.duration

    def _plan_text(self) -> str:
        if self.plan is None:
            return "No plan loaded (`--plan PLAN.json`, or plan a query below)."
        p = self.plan
        m = p.metrics
        clear = m.get("min_clearance")
        extra = f", min clearance {1000 * clear:.1f} mm" if isinstance(clear, int | float) else ""
        return f"**{p.status}** · {p.mode} · {len(p)} waypoints over {p.duration:.2f} s{extra}"

    def set_plan(self, plan: PlanView) -> None:
        """Put a plan on the timeline and show its first waypoint."""
        with self._lock:
            self.plan = plan
            self._plan_info.content = self._plan_text()
            self._timeline.max = max(plan.duration, 1e-3)
            self._timeline.disabled = False
            self._play.disabled = False
            self._show_plan_path()
            self._syncing = True
            try:
                self._timeline.value = float(plan.times[0])
            finally:
                self._syncing = False
            self.show(plan.sections[0], sync=True)

    def _from_timeline(self) -> None:
        if self._syncing or self.plan is None:
            return
        with self._lock:
            k = self.plan.index_at(self._timeline.value)
            self.show(self.plan.sections[k], sync=True)

    def _play_loop(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(PLAY_PERIOD):
            now = time.monotonic()
            dt, last = now - last, now
            if self.plan is None or self.server is None or not self._play.value:
                continue
            t = self._timeline.value + PLAY_RATE * dt
            if t > self.plan.times[-1]:
                t = float(self.plan.times[0])  # loop
            self._timeline.value = float(t)

    # ------------------------------------------------------------------ queries

    def select_query(self, name: str) -> None:
        """Mark a query's goal and show its start posture (if it has one)."""
        with self._lock:
            self.query = self.scene.query(name)
            self._show_goal(self.query)
            if self.query.start is not None:
                self.show(np.array([tuple(s) for s in self.query.start], dtype=float), sync=True)

    def plan_query(self, name: str | None = None, seed: int | None = None) -> str:
        """Plan a scene query (blocking) and load the result; return the message shown in the GUI."""
        if self._planner is None:
            msg = self._no_planner
        else:
            query = self.query if name is None else self.scene.query(name)
            try:
                result = self._planner(self.scene, query, seed=seed).to_dict()
                plan = plan_from_mapping(result, self.robot, f"plan of {query.name}")
            except InputError as exc:
                msg = f"{query.name}: no trajectory: {exc}"
            except Exception as exc:  # a planner failure must not kill the viewer; show it instead
                msg = f"{query.name}: planning raised {type(exc).__name__}: {exc}"
            else:
                self.set_plan(plan)
                msg = f"{query.name}: {plan.status} ({len(plan)} waypoints, {plan.duration:.2f} s)"
        if self.server is not None and self._query_box is not None:
            self._plan_msg.content = msg
        return msg

    def _plan_in_background(self) -> None:
        if self._planning.is_set():
            return
        self._planning.set()
        self._plan_button.disabled = True
        self._plan_msg.content = f"planning {self._query_box.value} …"

        def work() -> None:
            try:
                self.plan_query(self._query_box.value, int(self._seed.value))
            finally:
                self._planning.clear()
                if self.server is not None:
                    self._plan_button.disabled = False

        threading.Thread(target=work, name="trunkplan-view-plan", daemon=True).start()


def _deg(rad: float) -> float:
    """Degrees wrapped into [-180, 180] (the dihedral sliders' range)."""
    return float(math.degrees(math.atan2(math.sin(rad), math.cos(rad))))
