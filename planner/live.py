"""Live self-motion around moving obstacles (README, "Live mode"): the replanning engine.

:class:`LivePlanner` keeps a trunk's tip where it is (``hold: tip``) or moves it towards a tip
goal while its body gets out of the way of obstacles that move. Each :meth:`LivePlanner.replan`
starts from the controller's *measured* posture and works in the redundancy space (links,
normalized chain radii, dihedrals; the tip is the state's head, held fixed):

1. the checker's obstacles are moved to their latest reported positions
   (:meth:`TrunkChecker.move_obstacle`), and each moving obstacle's velocity is estimated from its
   reports (the engine never reads a script ahead);
2. local search: candidate states around the measured one at four step scales; each must have
   IK, be within limits and collide with nothing now (the checker's batch fast path);
3. each candidate is scored by its distance to the obstacles' *predicted* positions (constant
   velocity): a hard condition over the short horizon (``latency`` + ``reach``: what can happen
   before the trunk has answered) with the margin ``margin + speed × latency``, and a soft score
   over the long horizon ``lookahead`` (which side of the obstacle's course to be on) minus a
   small cost of motion;
4. the best candidates, in order, get a motion check from the measured state: the edge densified
   to ≤ 1 cm of backbone motion, every state valid and clear of the short-horizon prediction.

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
from trunkplan.kinematics import Section, actuator_lengths_from_sections, chain_redundancy_from_endpoints, forward

from .collision import TrunkChecker, _bounding_radius
from .spaces import TrunkSpace, snap_to_axis
from .validity import Validity

#: Clearance kept from a moving obstacle's short-horizon prediction, on top of speed × latency [m].
MARGIN = 0.01
#: Time the trunk needs to answer a replan (planning, the streamer's period, actuator lag) [s].
LATENCY = 0.06
#: Short horizon beyond the latency over which the prediction must stay clear [s].
REACH = 0.1
#: Long horizon of the soft score: which side of an obstacle's course to be on [s].
LOOKAHEAD = 3.0
#: Clearance beyond which more is worth nothing [m]: a trunk this clear of every prediction stays.
WANTED = 0.08
#: Candidates a replan draws [-].
CANDIDATES = 64
#: Step scales of the local search: links [m], normalized radii [-], dihedrals [rad].
STEP = (0.006, 0.03, 0.06)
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
        self._warm_up()

    def _warm_up(self) -> None:
        """Run every code path of a replan once, so compilation (numba, first numpy calls) happens
        here and not while a streamer waits for the GIL."""
        x0 = self.last_state
        X = x0[None] + self.rng.standard_normal((CANDIDATES + 1, self.space.dim)) * self._scale[None]
        X[:, :3] = x0[:3]
        sol = self.space.solve(X)
        self.validity.states(X, sol)
        fake = (np.zeros((1, 4, 3)) + self.tip0, np.ones(1) * 0.01)
        self._clearances(sol.s[:8], sol.kappa[:8], sol.phi[:8], fake)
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

    def _predictions(self, horizon: float, samples: int) -> tuple[np.ndarray, np.ndarray]:
        """Predicted centres (J, samples, 3) over [0, horizon] and their radii (J,), the samples'
        spacing added to each radius so the spheres cover the course between them."""
        if not self.tracks:
            return np.zeros((0, samples, 3)), np.zeros(0)
        tau = np.linspace(0.0, horizon, samples)
        cs, rs = [], []
        for tr in self.tracks.values():
            v = tr.velocity()
            cs.append(tr.position[None] + tau[:, None] * v[None])
            rs.append(tr.radius + 0.5 * float(np.linalg.norm(v)) * horizon / max(samples - 1, 1))
        return np.array(cs), np.array(rs)

    def speed(self) -> float:
        return max((float(np.linalg.norm(t.velocity())) for t in self.tracks.values()), default=0.0)

    def _clearances(self, S, K, P, preds) -> np.ndarray:
        """Distance of postures (B, n) from predicted spheres: (B,) [m] (inf without moving obstacles)."""
        centres, radii = preds
        if len(radii) == 0 or len(S) == 0:
            return np.full(len(S), np.inf)
        caps = self.checker.tube.capsules_flat(*(np.require(v, np.float64, ("C", "W")) for v in (S, K, P)))
        d = _seg_point_distance(caps.start, caps.end, centres)  # (B, C, J, T)
        d = d - caps.radius[:, :, None, None] - radii[None, None, :, None]
        return d.reshape(len(S), -1).min(axis=1)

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

    def _replan(self, measured: np.ndarray) -> Replan:
        tip_now = forward([Section(*map(float, r)) for r in measured], self.robot.dead_lengths).tip
        if not self.hold_tip:  # work towards the goal a step at a time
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
        short = self._predictions(self.latency + REACH, 4)
        long = self._predictions(self.lookahead, 16)
        need = self.margin + speed * self.latency
        sol0 = self.space.solve(x0[None])
        here_ok = bool(self.validity.states(x0[None], sol0)[0])
        c0s = self._clearances(sol0.s, sol0.kappa, sol0.phi, short)[0] if here_ok else -np.inf
        c0l = self._clearances(sol0.s, sol0.kappa, sol0.phi, long)[0] if here_ok else -np.inf
        tip_done = float(np.linalg.norm(head - tip_now)) <= 0.5 * self.tolerance
        if here_ok and c0s >= need and c0l >= WANTED and tip_done:
            self.last_state = x0
            return Replan("stay", None, float(c0s), f"clear by {c0s * 1e3:.0f} mm")

        # local search around the measured state
        B = CANDIDATES
        scales = np.repeat(np.array([1.0, 2.0, 4.0, 8.0]), B // 4)[:, None]
        X = x0[None] + self.rng.standard_normal((B, self.space.dim)) * self._scale[None] * scales
        X[:, :3] = head
        X = np.vstack([x0[None], X])
        n_real = self.space.n_real
        X[:, n_real:] = np.remainder(X[:, n_real:] + math.pi, 2 * math.pi) - math.pi
        lo, hi = self.space.real_bounds()[3:, 0], self.space.real_bounds()[3:, 1]
        X[:, 3:n_real] = np.clip(X[:, 3:n_real], lo, hi)
        sol = self.space.solve(X)
        ok = self.validity.states(X, sol)
        idx = np.nonzero(ok)[0]
        if len(idx) == 0:
            return self._hold(here_ok, c0s, need, "no candidate posture is valid")
        cs = self._clearances(sol.s[idx], sol.kappa[idx], sol.phi[idx], short)
        cl = self._clearances(sol.s[idx], sol.kappa[idx], sol.phi[idx], long)
        # what a candidate gains per second the actuators need to get there
        secs = self._seconds(sol0, sol, idx) + 0.05
        safe = cs >= need
        if safe.any():
            gain = (np.minimum(cl, WANTED) - min(c0l, WANTED)) / secs
            rank = gain - 1e-3 * secs  # among equal gains, the quickest motion
            moving_on = not here_ok or c0s < need or not tip_done
            order = [k for k in np.argsort(-rank) if safe[k] and (gain[k] > 0 or moving_on)]
            what = "moving to clearance"
        else:  # nothing is clear by the margin: escape towards more clearance than here, if any
            gain = (cs - c0s) / secs
            order = [k for k in np.argsort(-gain) if gain[k] > 0]
            what = "escaping: under the margin, towards clearance"
        for k in order[:6]:
            i = int(idx[k])
            if i == 0 and tip_done:  # x0 itself is the best: stay
                self.last_state = x0
                return Replan("stay", None, float(cs[k]), "the measured posture is the best one")
            floor = min(need, c0s) if here_ok else 0.0
            path = self._motion(x_from, X[i], short, max(min(floor, cs[k]), 0.0) if floor > 0 else floor)
            if path is not None:
                self.last_state = X[i]
                return Replan("move", path, float(cs[k]), f"{what} {cs[k] * 1e3:.0f} mm")
        return self._hold(here_ok, c0s, need, f"none of {len(order)} better postures is reachable by a safe motion"
                          if order else f"no posture clearer than here among {len(idx)} valid ones")

    def _seconds(self, sol0, sol, idx) -> np.ndarray:
        """Time the actuators need (at their speed limit) from posture 0 of sol0 to each posture idx of sol [s]."""
        act = self.robot.actuators
        if act is None:
            return np.zeros(len(idx))
        ang = np.radians(np.asarray(act.angles_deg, dtype=float))
        worst = np.zeros(len(idx))
        for i in range(self.robot.n):
            rr = act.ring_radius[i] if isinstance(act.ring_radius, tuple | list) else act.ring_radius
            la = actuator_lengths_from_sections(sol0.s[0, i], sol0.kappa[0, i], sol0.phi[0, i], rr, ang)
            lb = actuator_lengths_from_sections(sol.s[idx, i], sol.kappa[idx, i], sol.phi[idx, i], rr, ang)
            worst = np.maximum(worst, np.abs(lb - la[None]).max(axis=1))
        return worst / float(act.speed)

    def _motion(self, xa: np.ndarray, xb: np.ndarray, short, floor: float) -> np.ndarray | None:
        """Postures (k, n, 3) from xa to xb, each valid and clear of ``short`` by ``floor``; None if not."""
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
