"""Live self-motion around moving obstacles (README, "Live mode"): the replanning engine.

:class:`LivePlanner` keeps a trunk's tip where it is (``hold: tip``) or moves it towards a tip
goal while its body gets out of the way of obstacles that move. Each :meth:`LivePlanner.replan`
starts from the controller's *measured* posture and works in the redundancy space (links,
normalized chain radii, dihedrals; the tip is the state's head, held fixed):

1. the checker's obstacles are moved to their latest reported positions
   (:meth:`TrunkChecker.move_obstacle`), and each moving obstacle's velocity is estimated from its
   reports (the engine never reads a script ahead); its *predicted course* over a horizon is its
   bounding sphere swept along the constant-velocity line — a capsule, so the distance of a
   tube capsule from it is an exact segment–segment distance (:func:`_course_clearance`);
2. candidates: the measured state, local steps around it at four step scales, the target already
   being streamed towards and the *escape library* (valid states for the tip sampled over the
   whole redundancy space at start-up); each must be valid now and clear of the short-horizon
   course (``latency`` + ``reach``) by ``margin + speed × latency``;
3. from the long-horizon course (``lookahead``, longer for slow obstacles) the engine reads when
   it reaches the measured posture (``t_hit``) and picks, among the candidates the actuators reach
   well within that time, the clearest from the whole course (capped at ``WANTED``), then the
   quickest; it keeps its target while that stays as good;
4. the chosen candidates, in order, get a motion check from the measured state over the first
   ``PREFIX`` seconds of the motion: the edge densified to ≤ 1 cm of backbone motion, every state
   valid and clear of the short-horizon course.

The answer is a :class:`Replan`: ``move`` (a short path of postures to stream), ``stay`` (the
current posture is already clear by the wanted amount: the trunk settles) or ``hold`` (no safe
posture and no safe motion exists: stop where it is and say so).

Moving obstacles are measured against with their bounding spheres (exact for spheres,
conservative otherwise); every posture is still checked exactly by the trunk checker.
:func:`evaluate_log` recomputes clearance and tip error from a run's log.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from trunkplan.kinematics import Section, actuator_lengths_from_sections, chain_redundancy_from_endpoints, forward

from .collision import TrunkChecker, _bounding_radius
from .spaces import TrunkSpace, backbones, snap_to_axis
from .validity import Validity

#: Clearance kept from a moving obstacle's short-horizon prediction, on top of speed × latency [m].
MARGIN = 0.01
#: Time the trunk needs to answer a replan (planning, the streamer's period, actuator lag) [s].
LATENCY = 0.06
#: Short horizon beyond the latency over which the prediction must stay clear [s].
REACH = 0.1
#: Long horizon of the predicted course: which side of an obstacle's course to be on [s].
LOOKAHEAD = 3.0
#: States of the escape library sampled over the whole redundancy space at start-up [-].
LIBRARY_SAMPLES = 6000
#: Valid library states kept [-].
LIBRARY_SIZE = 1500
#: A target is reachable in time when the actuators need at most this share of the time before
#: the predicted course reaches the current posture (the rest absorbs acceleration and lag) [-].
IN_TIME = 0.7
#: Horizons at which the time before the course reaches the current posture is read off [s].
HIT_HORIZONS = (0.1, 0.2, 0.3, 0.45, 0.6, 0.8, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.5, 8.0)
#: The long horizon covers at least this much of a slow obstacle's course [m] (at most MAX_LOOKAHEAD) …
COURSE_REACH = 1.0
#: … [s].
MAX_LOOKAHEAD = 8.0
#: Clearance beyond which more is worth nothing [m]: a trunk this clear of every prediction stays.
WANTED = 0.08
#: Candidates a replan draws [-].
CANDIDATES = 64
#: Step scales of the local search: links [m], normalized radii [-], dihedrals [rad].
STEP = (0.006, 0.03, 0.06)
#: Time a replan spends on motion checks beyond the first one [s] (bounds its worst case).
MOTION_BUDGET = 0.015
#: Replans between searches of the library while the current target stays good [-].
LIBRARY_EVERY = 6
#: A replan checks and streams the first this many seconds of actuator motion towards its target;
#: the next replans (30 a second) carry on from where the trunk is by then [s].
PREFIX = 0.25
#: How far the tip moves towards a goal in one replan [m].
TIP_STEP = 0.01


@dataclass
class Track:
    """What the engine knows of one obstacle that moves: its reports (time [s], position [m])."""

    index: int
    radius: float  # bounding radius [m]
    times: list[float] = field(default_factory=list)
    points: list[np.ndarray] = field(default_factory=list)

    def add(self, t: float, p: np.ndarray) -> None:
        self.times.append(t)
        self.points.append(p)
        if len(self.times) > 16:
            del self.times[0], self.points[0]

    @property
    def position(self) -> np.ndarray:
        return self.points[-1]

    def velocity(self, window: float = 0.15) -> np.ndarray:
        """Velocity over the reports of the last ``window`` seconds (0 with fewer than two)."""
        if len(self.times) < 2:
            return np.zeros(3)
        t1 = self.times[-1]
        k = next((i for i, t in enumerate(self.times) if t1 - t <= window), len(self.times) - 2)
        k = min(k, len(self.times) - 2)
        dt = t1 - self.times[k]
        return np.zeros(3) if dt <= 0 else (self.points[-1] - self.points[k]) / dt


@dataclass
class Replan:
    """One replan's answer.

    kind : ``move`` | ``stay`` | ``hold``
    path : ndarray (k, n, 3) of (s, kappa, phi) — postures to stream (``move``), else None
    clearance : float — predicted short-horizon clearance of the chosen posture [m]
    detail : str
    seconds : float — time the replan took [s]
    """

    kind: str
    path: np.ndarray | None
    clearance: float
    detail: str
    seconds: float = 0.0


def _seg_point_distance(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Distances of points p (..., 3) from segments a–b (B, C, 3): shape (B, C) + p.shape[:-1]."""
    ab = b - a  # (B, C, 3)
    L2 = np.maximum(np.einsum("bci,bci->bc", ab, ab), 1e-300)
    pe = p.reshape(-1, 3)  # (P, 3)
    ap = pe[None, None, :, :] - a[:, :, None, :]  # (B, C, P, 3)
    t = np.clip(np.einsum("bcpi,bci->bcp", ap, ab) / L2[..., None], 0.0, 1.0)
    q = a[:, :, None, :] + t[..., None] * ab[:, :, None, :]
    d = np.linalg.norm(pe[None, None] - q, axis=-1)
    return d.reshape(a.shape[:2] + p.shape[:-1])


def _seg_seg_distance(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Distances between segments a0–a1 (..., 3) and b0–b1 (J, 3): shape (..., J) (closest points
    clamped to both segments; degenerate segments are points)."""
    d1 = (a1 - a0)[..., None, :]
    d2 = (b1 - b0)
    r = a0[..., None, :] - b0
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    f = np.einsum("...ji,...ji->...j", r, np.broadcast_to(d2, r.shape))
    c = np.einsum("...i,...i->...", d1, r)
    b = np.einsum("...i,...i->...", np.broadcast_to(d1, r.shape), np.broadcast_to(d2, r.shape))
    a = np.broadcast_to(a, r.shape[:-1])
    denom = a * e - b * b
    eps = 1e-18
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > eps, np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = np.where(e > eps, (b * s + f) / e, 0.0)
        low, high = (t < 0.0) | (e <= eps), (t > 1.0) & (e > eps)
        sa = np.where(a > eps, np.clip(-c / a, 0.0, 1.0), 0.0)
        sb = np.where(a > eps, np.clip((b - c) / a, 0.0, 1.0), 0.0)
        s = np.where(low, sa, np.where(high, sb, s))
        t = np.where(low, 0.0, np.where(high, 1.0, t))
        point = a <= eps  # segment a is a point: the closest point of b to it
        s = np.where(point, 0.0, s)
        t = np.where(point, np.where(e > eps, np.clip(f / e, 0.0, 1.0), 0.0), t)
    t_c = t
    p = a0[..., None, :] + s[..., None] * d1
    q = b0 + t_c[..., None] * d2
    return np.linalg.norm(p - q, axis=-1)


@njit(cache=True)
def _seg_seg_1(p0, p1, q0, q1) -> float:  # pragma: no cover - compiled (equal to _seg_seg_distance)
    d1x, d1y, d1z = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    d2x, d2y, d2z = q1[0] - q0[0], q1[1] - q0[1], q1[2] - q0[2]
    rx, ry, rz = p0[0] - q0[0], p0[1] - q0[1], p0[2] - q0[2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    eps = 1e-18
    if a <= eps and e <= eps:
        s = t = 0.0
    elif a <= eps:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= eps:
            t, s = 0.0, min(max(-c / a, 0.0), 1.0)
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            den = a * e - b * b
            s = min(max((b * f - c * e) / den, 0.0), 1.0) if den > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t, s = 0.0, min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t, s = 1.0, min(max((b - c) / a, 0.0), 1.0)
    dx = rx + s * d1x - t * d2x
    dy = ry + s * d1y - t * d2y
    dz = rz + s * d1z - t * d2z
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True)
def _course_clearance(start, end, radius, a, b, r, out):  # pragma: no cover - compiled
    """out[i] = min over capsules c and courses j of |capsule(i, c) – course j| − radii."""
    for i in range(start.shape[0]):
        best = np.inf
        for c in range(start.shape[1]):
            for j in range(a.shape[0]):
                d = _seg_seg_1(start[i, c], end[i, c], a[j], b[j]) - radius[i, c] - r[j]
                if d < best:
                    best = d
        out[i] = best


class LivePlanner:
    """The replanning engine of one live query.

    scene : planner.scene.Scene
    query : planner.scene.Query — mode ``live``; its start is where the trunk begins
    latency, margin, lookahead : see the module constants
    seed : random seed of the local search
    """

    def __init__(self, scene, query, *, latency: float = LATENCY, margin: float = MARGIN,
                 lookahead: float = LOOKAHEAD, seed: int = 0) -> None:
        if query.mode != "live":
            raise ValueError(f"query {query.name!r}: expected mode live, got {query.mode}")
        self.scene, self.query, self.robot = scene, query, scene.robot
        self.checker = TrunkChecker(scene.robot, scene.obstacles)
        self.latency, self.margin, self.lookahead = latency, margin, lookahead
        self.rng = np.random.default_rng(seed)
        start = tuple(query.start)
        fw = forward(start, self.robot.dead_lengths)
        self.tip0 = snap_to_axis(fw.tip)
        self.hold_tip = query.hold == "tip"
        self.goal = self.tip0 if self.hold_tip else np.asarray(query.goal.tip, dtype=float)
        self.tolerance = float(query.goal.tolerance)
        fixed = None
        if query.links == "fixed":
            fixed = chain_redundancy_from_endpoints(fw.boundaries)[0]
        lo = np.minimum(self.tip0, self.goal) - 1.0
        hi = np.maximum(self.tip0, self.goal) + 1.0
        self.space = TrunkSpace(self.robot, "tip", fixed_links=fixed, tip_bounds=np.stack([lo, hi], axis=1))
        self.validity = Validity(self.space, self.checker)
        moving = {mv.obstacle for mv in query.moving}
        self.static_validity = Validity(self.space, TrunkChecker(
            scene.robot, [o for o in scene.obstacles if o.name not in moving]))
        self.target: np.ndarray | None = None  # the escape target being streamed towards
        self._target_value = -math.inf  # its course clearance (capped at WANTED) when chosen
        self._since_library = 0  # replans since the library was last searched
        self.names = [o.name for o in scene.obstacles]
        self.tracks: dict[str, Track] = {}
        for mv in query.moving:
            self._track(mv.obstacle)
        self.tip_target = self.tip0.copy()
        self.last_state: np.ndarray | None = self.space.state_from_sections(start, head=self.tip0)
        n_real = self.space.n_real
        self._scale = np.zeros(self.space.dim)
        i = 3
        if fixed is None:
            self._scale[i:i + self.robot.n] = STEP[0]
            i += self.robot.n
        self._scale[i:n_real] = STEP[1]
        self._scale[n_real:] = STEP[2]
        self._build_library()
        self._warm_up()

    def _build_library(self) -> None:
        """Escape library: valid states for the start's tip sampled over the whole redundancy
        space (half uniform within bounds, half around the start at large steps), checked against
        the obstacles that are not scripted to move. Targets far from the measured posture come
        from here, so an escape can be planned as soon as a threatening course is predicted
        instead of being found by small local steps."""
        sp, x0, n_real = self.space, self.last_state, self.space.n_real
        rb = sp.real_bounds()[3:]
        N = LIBRARY_SAMPLES
        X = np.tile(x0, (N, 1))
        half = N // 2
        if n_real > 3:
            X[:half, 3:n_real] = self.rng.uniform(rb[:, 0], rb[:, 1], (half, n_real - 3))
        X[:half, n_real:] = self.rng.uniform(-math.pi, math.pi, (half, sp.dim - n_real))
        scales = np.repeat(np.array([4.0, 8.0, 16.0]), -(-(N - half) // 3))[:N - half, None]
        X[half:] += self.rng.standard_normal((N - half, sp.dim)) * self._scale[None] * scales
        X[:, :3] = x0[:3]
        X[:, n_real:] = np.remainder(X[:, n_real:] + math.pi, 2 * math.pi) - math.pi
        X[:, 3:n_real] = np.clip(X[:, 3:n_real], rb[:, 0], rb[:, 1])
        ok = self.static_validity.states(X, sp.solve(X))
        self.library = X[ok][:LIBRARY_SIZE]
        self._lib_head: np.ndarray | None = None
        self._lib_cache: tuple | None = None

    def _library_at(self, head: np.ndarray):
        """(states, solution, capsules, actuator lengths) of the library's valid states re-headed at ``head``."""
        if len(self.library) == 0:
            return self.library, None, None, None
        if self._lib_head is None or not np.array_equal(head, self._lib_head):
            X = self.library.copy()
            X[:, :3] = head
            sol = self.space.solve(X)
            ok = self.static_validity.states(X, sol) if len(X) else np.zeros(0, bool)
            X = X[ok]
            self._lib_head = head.copy()
            if len(X) == 0:
                self._lib_cache = (X, None, None, None)
                return self._lib_cache
            sol = self.space.solve(X)
            self._lib_cache = (X, sol, self._caps(sol.s, sol.kappa, sol.phi), self._lengths(sol, np.arange(len(X))))
            self._lib_head = head.copy()
        return self._lib_cache

    def _warm_up(self) -> None:
        """Run every code path of a replan once, so compilation (numba, first numpy calls) happens
        here and not while a streamer waits for the GIL."""
        x0 = self.last_state
        X = x0[None] + self.rng.standard_normal((CANDIDATES + 1, self.space.dim)) * self._scale[None]
        X[:, :3] = x0[:3]
        sol = self.space.solve(X)
        self.validity.states(X, sol)
        fake = (self.tip0[None] + 1.0, self.tip0[None] + 1.1, np.ones(1) * 0.01)
        self._clearances(sol.s[:8], sol.kappa[:8], sol.phi[:8], fake)
        self._library_at(x0[:3])
        self._motion(x0, X[1], fake, -1.0)
        self._motion(x0, X[2], fake, -1.0)

    # -- obstacles ---------------------------------------------------------------------------------
    def _track(self, name: str) -> Track:
        if name not in self.tracks:
            if name not in self.names:
                raise KeyError(f"scene {self.scene.name!r} has no obstacle {name!r} "
                               f"(obstacles: {', '.join(self.names) or 'none'})")
            j = self.names.index(name)
            ob = self.scene.obstacles[j]
            tr = Track(j, _bounding_radius(ob))
            tr.add(-1e9, np.asarray(ob.position, dtype=float))
            self.tracks[name] = tr
        return self.tracks[name]

    def update_obstacle(self, name: str, position, t: float) -> None:
        """A report: obstacle ``name``'s centre is at ``position`` [m] at time ``t`` [s]. KeyError when unknown."""
        p = np.asarray(position, dtype=float).reshape(3)
        if not np.all(np.isfinite(p)):
            raise ValueError(f"obstacle {name!r}: position must be finite, got {p.tolist()}")
        tr = self._track(name)
        tr.add(t, p)
        self.checker.move_obstacle(tr.index, p)

    def _course(self, horizon: float, tracks=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each moving obstacle's predicted course over [0, horizon] at constant velocity: segment
        starts (J, 3), ends (J, 3) and bounding radii (J,); a sphere swept along a segment is a
        capsule, so distances to it are exact (no sampling in time)."""
        tracks = list(self.tracks.values()) if tracks is None else tracks
        if not tracks:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
        a = np.array([tr.position for tr in tracks])
        v = np.array([tr.velocity() for tr in tracks])
        return a, a + horizon * v, np.array([tr.radius for tr in tracks])

    def _horizon(self) -> float:
        """The long horizon [s]: ``lookahead``, longer for slow obstacles so that the predicted course
        covers COURSE_REACH (a slow ball's 3 s course may stop short of the trunk it is heading for)."""
        v = self.speed()
        return self.lookahead if v <= 0 else float(np.clip(COURSE_REACH / v, self.lookahead,
                                                           max(self.lookahead, MAX_LOOKAHEAD)))

    def speed(self) -> float:
        return max((float(np.linalg.norm(t.velocity())) for t in self.tracks.values()), default=0.0)

    def _caps(self, S, K, P):
        return self.checker.tube.capsules_flat(*(np.require(v, np.float64, ("C", "W")) for v in (S, K, P)))

    def _clear_caps(self, caps, course) -> np.ndarray:
        """Distance of postures' capsules from predicted courses: (B,) [m] (inf without any)."""
        a, b, radii = course
        B = caps.start.shape[0]
        if len(radii) == 0 or B == 0:
            return np.full(B, np.inf)
        out = np.empty(B)
        _course_clearance(caps.start, caps.end, caps.radius, a, b, radii, out)
        return out

    def _clearances(self, S, K, P, course) -> np.ndarray:
        """Distance of postures (B, n) from predicted courses: (B,) [m] (inf without moving obstacles)."""
        if len(course[2]) == 0 or len(S) == 0:
            return np.full(len(S), np.inf)
        return self._clear_caps(self._caps(S, K, P), course)

    def _time_to_hit(self, caps0, need: float) -> float:
        """Time [s] before the predicted course comes within ``need`` of the posture (inf: not within
        the lookahead), read off at :data:`HIT_HORIZONS`."""
        tracks = list(self.tracks.values())
        if not tracks:
            return math.inf
        hs = [h for h in HIT_HORIZONS if h <= self._horizon()] or [self._horizon()]
        a, _, r = self._course(0.0, tracks)
        v = np.array([tr.velocity() for tr in tracks])
        A = np.repeat(a[None], len(hs), 0).reshape(-1, 3)
        Bv = (a[None] + np.asarray(hs)[:, None, None] * v[None]).reshape(-1, 3)
        R = np.tile(r, len(hs))
        d = _seg_seg_distance(caps0.start[0], caps0.end[0], A, Bv) - caps0.radius[0][:, None] - R[None]
        d = d.reshape(-1, len(hs), len(tracks)).min(axis=(0, 2))
        hit = np.nonzero(d < need)[0]
        return float(hs[hit[0]]) if len(hit) else math.inf

    # -- planning ----------------------------------------------------------------------------------
    def state_of(self, sections: np.ndarray, head: np.ndarray) -> np.ndarray | None:
        """The state of a measured posture (n, 3) with its tip moved to ``head`` (None when no IK).

        The measured section boundaries are kept and only the last one is replaced by ``head``:
        re-reading the dihedrals about a slightly different tip would turn their reference frame
        (arbitrarily so for a tip near the z axis) and put the state centimetres from the trunk.
        """
        try:
            fw = forward([Section(*map(float, r)) for r in sections], self.robot.dead_lengths)
            ends = fw.boundaries.copy()
            ends[-1] = head
            links, radii, dihedrals = chain_redundancy_from_endpoints(ends)
            x = self.space.state_from_redundancy(head, links, radii, dihedrals, head)
        except (ValueError, ArithmeticError):
            return None
        return x if np.all(np.isfinite(x)) else None

    def replan(self, measured: np.ndarray) -> Replan:
        """The next move from the measured posture (n, 3) given the obstacles' latest reports."""
        t0 = time.perf_counter()
        out = self._replan(np.asarray(measured, dtype=float))
        out.seconds = time.perf_counter() - t0
        return out

    def _replan(self, measured: np.ndarray, again: bool = False) -> Replan:
        tip_now = forward([Section(*map(float, r)) for r in measured], self.robot.dead_lengths).tip
        if not self.hold_tip and not again:  # work towards the goal a step at a time
            d = self.goal - self.tip_target
            dist = float(np.linalg.norm(d))
            self.tip_target = self.goal.copy() if dist <= TIP_STEP else self.tip_target + d * (TIP_STEP / dist)
        head = self.tip_target
        x0 = self.state_of(measured, head)
        if x0 is None:
            x0 = self.last_state.copy()
            x0[:3] = head
        # motions start at the measured posture; with a goal its tip is not the head of x0
        x_from = x0 if self.hold_tip else self.state_of(measured, snap_to_axis(tip_now))
        if x_from is None:
            x_from = x0
        speed = self.speed()
        short = self._course(self.latency + REACH)
        long = self._course(self._horizon())
        need = self.margin + speed * self.latency
        sol0 = self.space.solve(x0[None])
        here_ok = bool(self.validity.states(x0[None], sol0)[0])
        caps0 = self._caps(sol0.s, sol0.kappa, sol0.phi) if here_ok else None
        c0s = self._clear_caps(caps0, short)[0] if here_ok else -np.inf
        c0l = self._clear_caps(caps0, long)[0] if here_ok else -np.inf
        tip_done = float(np.linalg.norm(head - tip_now)) <= 0.5 * self.tolerance
        if here_ok and c0s >= need and c0l >= WANTED and tip_done:
            self.last_state, self.target = x0, None
            return Replan("stay", None, float(c0s), f"clear by {c0s * 1e3:.0f} mm")

        # candidates: the measured state, a local search around it, the escape library and the
        # target being streamed towards (kept while it stays as good: no dithering between equals)
        B = CANDIDATES
        scales = np.repeat(np.array([1.0, 2.0, 4.0, 8.0]), B // 4)[:, None]
        X = x0[None] + self.rng.standard_normal((B, self.space.dim)) * self._scale[None] * scales
        X[:, :3] = head
        extra = [] if self.target is None else [self.target]
        X = np.vstack([x0[None], X, *(e[None] for e in extra)])
        X[:, :3] = head
        n_real = self.space.n_real
        X[:, n_real:] = np.remainder(X[:, n_real:] + math.pi, 2 * math.pi) - math.pi
        lo, hi = self.space.real_bounds()[3:, 0], self.space.real_bounds()[3:, 1]
        X[:, 3:n_real] = np.clip(X[:, 3:n_real], lo, hi)
        sol = self.space.solve(X)
        ok = self.validity.states(X, sol)
        idx = np.nonzero(ok)[0]
        i_target = len(X) - 1 if extra and ok[-1] else -1
        caps = self._caps(sol.s[idx], sol.kappa[idx], sol.phi[idx])
        cs, cl = self._clear_caps(caps, short), self._clear_caps(caps, long)
        secs = self._seconds(sol0, sol, idx)
        t_hit = self._time_to_hit(caps0, need) if here_ok else 0.0
        budget = IN_TIME * max(t_hit - self.latency, 0.0)
        # the library is searched when there is no target, the target is no longer safe, in time
        # and as clear as when it was chosen, or every LIBRARY_EVERY replans for a better one
        self._since_library += 1
        keep = False
        if i_target >= 0 and self._since_library < LIBRARY_EVERY:
            kt = int(np.nonzero(idx == i_target)[0][0])
            keep = bool(cs[kt] >= need and secs[kt] + 0.05 <= budget
                        and min(cl[kt], WANTED) >= self._target_value - 0.005)
        XL, solL, capsL, lenL = self._library_at(head) if not keep else (np.zeros((0, X.shape[1])),) * 4
        if len(XL):
            self._since_library = 0
            # the library is checked against the static obstacles; the moving ones by their course
            # (which starts where they are now); a chosen target is checked exactly below
            X = np.vstack([X, XL])
            idx = np.concatenate([idx, len(X) - len(XL) + np.arange(len(XL))])
            cs = np.concatenate([cs, self._clear_caps(capsL, short)])
            cl = np.concatenate([cl, self._clear_caps(capsL, long)])
            secs = np.concatenate([secs, self._seconds_between(self._lengths(sol0, [0]), lenL)])
        if len(idx) == 0:
            return self._hold(here_ok, c0s, need, "no candidate posture is valid")
        secs = secs + 0.05
        safe = cs >= need
        if safe.any():
            # the course reaches the measured posture in t_hit: prefer targets the actuators reach
            # well before that, the clearest of them (capped at WANTED), then the quickest
            v = np.minimum(cl, WANTED)
            in_time = safe & (secs <= budget)
            if in_time.any():
                best = float(v[in_time].max())
                pick = in_time & (v >= best - 0.005)
                rank = np.where(pick, -secs, -np.inf)
                what = "escaping in time" if c0l < WANTED else "moving to clearance"
            else:
                rank = np.where(safe, v - 0.1 * secs, -np.inf)
                what = "moving to clearance" if t_hit == math.inf else "escaping late"
            if i_target >= 0:
                kt = int(np.nonzero(idx == i_target)[0][0])
                if rank[kt] > -np.inf and v[kt] >= float(v[rank > -np.inf].max()) - 0.01:
                    rank[kt] = np.inf  # keep going where the trunk already goes
            moving_on = not here_ok or c0s < need or not tip_done
            base = min(c0l, WANTED)
            order = [k for k in np.argsort(-rank) if rank[k] > -np.inf and (v[k] > base + 1e-3 or moving_on)][:6]
            if here_ok and c0s < 2 * need:  # close: also the local steps that gain clearance quickest
                gain = (cs - c0s) / secs
                order += [k for k in np.argsort(-gain)[:4] if gain[k] > 0 and k not in order]
        else:  # nothing is clear by the margin: escape towards more clearance than here, if any
            gain = (cs - c0s) / secs
            order = [k for k in np.argsort(-gain) if gain[k] > 0]
            what = "escaping: under the margin, towards clearance"
        deadline = time.perf_counter() + MOTION_BUDGET
        for n_tried, k in enumerate(order[:10]):
            if n_tried and time.perf_counter() > deadline:  # the next replan comes within 33 ms
                break
            i = int(idx[k])
            if i == 0 and tip_done:  # x0 itself is the best: stay
                self.last_state, self.target = x0, None
                return Replan("stay", None, float(cs[k]), "the measured posture is the best one")
            floor = min(need, c0s) if here_ok else 0.0
            path = self._motion(x_from, X[i], short, max(min(floor, cs[k]), 0.0) if floor > 0 else floor,
                                float(secs[k]) - 0.05)
            if path is not None:
                self.last_state = X[i]
                self.target = X[i].copy() if i > 0 else None
                self._target_value = float(v[k]) if safe.any() else -math.inf
                return Replan("move", path, float(cs[k]), f"{what} {cs[k] * 1e3:.0f} mm")
        self.target = None
        if keep:  # the kept target is no longer reachable: search the library now
            self._since_library = LIBRARY_EVERY
            return self._replan(measured, again=True)
        return self._hold(here_ok, c0s, need, f"none of {len(order)} better postures is reachable by a safe motion"
                          if order else f"no posture clearer than here among {len(idx)} valid ones")

    def _lengths(self, sol, idx) -> np.ndarray | None:
        """Actuator lengths (B, n, m) of postures idx of sol (None without actuators)."""
        act = self.robot.actuators
        if act is None:
            return None
        ang = np.radians(np.asarray(act.angles_deg, dtype=float))
        out = []
        for i in range(self.robot.n):
            rr = act.ring_radius[i] if isinstance(act.ring_radius, tuple | list) else act.ring_radius
            out.append(actuator_lengths_from_sections(sol.s[idx, i], sol.kappa[idx, i], sol.phi[idx, i], rr, ang))
        return np.stack(out, axis=1)

    def _seconds_between(self, l0, L) -> np.ndarray:
        """Time the actuators need (at their speed limit) from lengths l0 (1, n, m) to each of L (B, n, m) [s]."""
        if l0 is None or L is None or len(L) == 0:
            return np.zeros(0 if L is None else len(L))
        return np.abs(L - l0).reshape(len(L), -1).max(axis=1) / float(self.robot.actuators.speed)

    def _seconds(self, sol0, sol, idx) -> np.ndarray:
        """Time the actuators need (at their speed limit) from posture 0 of sol0 to each posture idx of sol [s]."""
        if self.robot.actuators is None:
            return np.zeros(len(idx))
        return self._seconds_between(self._lengths(sol0, [0]), self._lengths(sol, idx))

    def _aligned(self, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
        """xa with the coordinates that do not change its posture set to xb's: a straight (or
        partly straight) chain's dihedrals and collapsed radii are arbitrary, and interpolating
        them from arbitrary values would swing the trunk out of its way first."""
        n_real, x = self.space.n_real, xa.copy()
        ref = self.space.solve(xa[None])
        if not ref.valid[0]:
            return xa
        Q = backbones(self.robot, ref.s, ref.kappa, ref.phi)
        for j in [*range(n_real, self.space.dim), *range(n_real - (self.robot.n - 2), n_real)]:
            if abs(x[j] - xb[j]) < 1e-12:
                continue
            y = x.copy()
            y[j] = xb[j]
            sol = self.space.solve(y[None])
            if sol.valid[0] and np.abs(backbones(self.robot, sol.s, sol.kappa, sol.phi) - Q).max() < 1e-3:
                x = y
        return x

    def _motion(self, xa: np.ndarray, xb: np.ndarray, short, floor: float,
                seconds: float = 0.0) -> np.ndarray | None:
        """Postures (k, n, 3) from xa towards xb, each valid and clear of ``short`` by ``floor``; None
        if not. A motion that takes the actuators ``seconds`` > :data:`PREFIX` is cut to its first
        PREFIX seconds (its end is a checked posture where the trunk may stop)."""
        xa = self._aligned(xa, xb)
        if seconds > PREFIX:
            xb = self.space.interpolate(xa, xb, np.array([PREFIX / seconds]))[0]
        e = self.validity.edge(xa, xb, 0.01)
        if not e.ok:
            return None
        S, K, P = e.sol.s, e.sol.kappa, e.sol.phi
        if not np.all(self.checker.is_valid_many(S[1:], K[1:], P[1:])):
            return None
        if np.any(self._clearances(S[1:], K[1:], P[1:], short) < floor - 1e-4):
            return None
        return np.stack([S, K, P], axis=-1)

    def _hold(self, here_ok: bool, c0s: float, need: float, why: str) -> Replan:
        if here_ok and c0s >= 0.0:  # not safe by the margin, but nothing better: keep still
            return Replan("stay", None, float(c0s), f"{why}; staying (clear by {c0s * 1e3:.0f} mm)")
        return Replan("hold", None, float(c0s), f"no safe posture: {why} (need {need * 1e3:.0f} mm)")


# ---------------------------------------------------------------------------------------- scripts


@dataclass(frozen=True)
class Script:
    """A scripted obstacle motion: the polyline from the obstacle's scene position through its
    waypoints, at ``speed`` [m/s], then still."""

    name: str
    points: np.ndarray  # (m, 3)
    speed: float

    @property
    def cum(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.points, axis=0), axis=1))])

    @property
    def duration(self) -> float:
        return float(self.cum[-1]) / self.speed

    def at(self, t: float) -> np.ndarray:
        d = min(max(t, 0.0) * self.speed, float(self.cum[-1]))
        return np.array([np.interp(d, self.cum, self.points[:, i]) for i in range(3)])


def scripts_of(scene, query, speed: float | None = None) -> list[Script]:
    """The scripted motions of a live query (``speed`` overrides every obstacle's speed)."""
    out = []
    for mv in query.moving:
        start = np.asarray(scene.obstacle(mv.obstacle).position, dtype=float)
        pts = np.vstack([start[None], np.asarray(mv.waypoints, dtype=float)])
        out.append(Script(mv.obstacle, pts, float(speed if speed is not None else mv.speed)))
    return out


# ---------------------------------------------------------------------------------------- the log


def evaluate_log(scene, log: list[dict], hold_tip, goal=None) -> tuple[float, float]:
    """(min clearance, tip error) [m] recomputed from a run's log with a fresh checker, the obstacles
    at their logged positions: with ``hold_tip`` the tip error is the largest distance from it over
    the run, else the final distance from ``goal``."""
    if not log:
        return math.inf, math.nan
    checker = TrunkChecker(scene.robot, scene.obstacles)
    names = [o.name for o in scene.obstacles]
    clear, errs = math.inf, []
    for row in log:
        for name, p in row["obstacles"].items():
            checker.move_obstacle(names.index(name), p)
        secs = [Section(x["s"], x["kappa"], x["phi"]) for x in row["sections"]]
        clear = min(clear, checker.check(secs).min_clearance)
        tip = forward(secs, scene.robot.dead_lengths).tip
        errs.append(float(np.linalg.norm(tip - np.asarray(hold_tip if hold_tip is not None else goal, dtype=float))))
    return clear, (max(errs) if hold_tip is not None else errs[-1])
