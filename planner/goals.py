"""Goal states: valid, collision-free states that satisfy a goal, sampled in batches.

Every goal form becomes a set of candidate states of the query's :class:`TrunkSpace`:

* a tip (``posture``, ``goal``, and the path end of ``follow``): random links (when free),
  normalized radii and dihedrals at that tip, solved in one batch;
* a redundancy (``self_motion``): the given radii and dihedrals, with links sampled when free;
* a section end (``self_motion``): boundary k at the point, tip held — the chain splits there
  into two sub-chains, each sampled with the endpoint solver and joined.

Candidates are filtered by IK and limits, then by the collision checker. None within limits
means ``NO_IK_SOLUTION``; some within limits but all colliding means ``GOAL_IN_COLLISION``.
Both are found in a few batches (tens of milliseconds), never by waiting for a timeout. Where the
tip's in-limit postures are a thin set (a nearly stretched trunk, a tight fold), no batch sample
may be within limits: the samples nearest to the limits are then refined towards them
(:func:`_refine`, about 0.05 s) before ``NO_IK_SOLUTION`` is said.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from trunkplan.kinematics import (
    frames_from_sections,
    normalized_from_radii_many,
    radii_from_normalized_many,
    solve_chain_many,
)
from trunkplan.kinematics.direction import DirectionUnreachable, solve_direction

from .spaces import TrunkSpace
from .validity import Validity

#: States drawn per batch when searching for goal states [-]; the first batch is smaller, as it
#: usually suffices.
BATCH = 4096
FIRST_BATCH = 1024

#: Batches drawn before a goal is declared unreachable [-]: about 8 × 4096 samples of the redundancy
#: find in-limit postures of every reachable shipped goal many times over.
MAX_BATCHES = 8

#: Share of sampled links and normalized radii set exactly on a bound [-].
SNAP_SHARE = 0.1

#: Goal states handed to the planner [-]: several, so a blocked one does not doom the search.
MAX_GOALS = 16

#: Candidates whose clearance is evaluated to rank goal states [-].
RANKED = 48

#: A fixed-link chord must match the goal's geometry within this [m].
_FIT_TOL = 1e-6


@dataclass
class GoalSet:
    """Valid goal states (best first) or the reason there are none."""

    X: np.ndarray
    status: str = "SUCCESS"
    detail: str = ""
    within_limits: int = 0
    #: perf_counter time at which the first valid state was found (None: none was)
    first_valid_at: float | None = None
    #: NO_IK_SOLUTION only: whether a chain of the robot's link lengths reached the tip at all (only
    #: outside the limits); False: the tip is out of the links' reach
    chains: bool = False

    @property
    def ok(self) -> bool:
        return self.status == "SUCCESS"


def _uniform_angles(rng, B: int, k: int) -> np.ndarray:
    return rng.uniform(-math.pi, math.pi, (B, k))


def _links(space: TrunkSpace, rng, B: int) -> np.ndarray:
    if space.fixed_links is not None:
        return np.broadcast_to(space.fixed_links, (B, space.n)).copy()
    lb = space.link_bounds
    links = rng.uniform(lb[:, 0], lb[:, 1], (B, space.n))
    # some links exactly at their longest: the fully stretched trunk (Fig. 8a) has measure zero
    # under uniform sampling, yet it is the only posture reaching the farthest tips
    snap = rng.random((B, space.n)) < SNAP_SHARE
    return np.where(snap, lb[:, 1], links)


def _normalized(space: TrunkSpace, rng, B: int) -> np.ndarray:
    u = rng.uniform(0.0, 1.0, (B, max(space.n - 2, 0)))
    # and some radii on their bounds: the flat triangles of Figs. 8b and 9
    snap = rng.random(u.shape) < SNAP_SHARE
    return np.where(snap, rng.integers(0, 2, u.shape).astype(float), u)


def _assemble(space: TrunkSpace, head: np.ndarray | None, links: np.ndarray, u: np.ndarray, th: np.ndarray):
    parts = [] if head is None else [head]
    if space.fixed_links is None:
        parts.append(links)
    parts += [u, th]
    return np.concatenate(parts, axis=1)


def tip_sampler(space: TrunkSpace, tip, head: np.ndarray | None):
    """Sampler of states whose IK puts the tip at ``tip``; ``head`` is the state's head value."""

    def draw(rng, B):
        h = None if head is None else np.broadcast_to(head, (B, len(head)))
        return _assemble(
            space, h, _links(space, rng, B), _normalized(space, rng, B), _uniform_angles(rng, B, space.n_angles)
        )

    draw.refinable = True  # every state reaches the tip: its links, radii and dihedrals may move (_refine)
    return draw


def redundancy_sampler(space: TrunkSpace, radii, dihedrals):
    """Sampler of fixed-tip states with the given radii [m] and dihedrals [rad], links free or fixed."""
    radii = np.asarray(radii, dtype=float)
    th = np.asarray(dihedrals, dtype=float)
    tip = np.asarray(space.tip, dtype=float)

    def draw(rng, B):
        links = _links(space, rng, B)
        u, ok = normalized_from_radii_many(np.broadcast_to(tip, (B, 3)), links, np.broadcast_to(radii, (B, len(radii))))
        X = _assemble(space, None, links, u, np.broadcast_to(th, (B, len(th))))
        if space.fixed_links is not None:
            return X[ok][:1]  # with fixed links the goal is one state
        return X[ok]

    draw.exhaustive = space.fixed_links is not None  # one batch says it all
    return draw


def _sub_chain(rng, links: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boundaries (B, m, 3) of m-link chains from the origin to ``target`` (3,), and a mask."""
    B, m = links.shape
    R = float(np.linalg.norm(target))
    if m == 1:
        return np.broadcast_to(target, (B, 1, 3)).copy(), np.abs(links[:, 0] - R) <= _FIT_TOL
    tips = np.broadcast_to(target, (B, 3))
    radii, ok = radii_from_normalized_many(tips, links, rng.uniform(0.0, 1.0, (B, max(m - 2, 0))))
    sol = solve_chain_many(tips, links, radii, _uniform_angles(rng, B, m - 1))
    return sol.endpoints, ok & sol.exists


def section_end_sampler(space: TrunkSpace, section: int, point):
    """Sampler of fixed-tip states whose boundary after section ``section`` (1-based) is ``point``."""
    q = np.asarray(point, dtype=float)
    tip = np.asarray(space.tip, dtype=float)
    k, n = section, space.n
    lb = space.link_bounds

    def draw(rng, B):
        links = _links(space, rng, B)
        if space.fixed_links is None:
            # single-link sub-chains have their chord fixed by the geometry
            if k == 1:
                links[:, 0] = np.linalg.norm(q)
            if n - k == 1:
                links[:, -1] = np.linalg.norm(tip - q)
        inb = np.all((links >= lb[:, 0] - _FIT_TOL) & (links <= lb[:, 1] + _FIT_TOL), axis=1)
        A, okA = _sub_chain(rng, links[:, :k], q)
        Bp, okB = _sub_chain(rng, links[:, k:], tip - q)
        ends = np.concatenate([A, Bp + q], axis=1)
        ok = inb & okA & okB
        ends = ends[ok]
        ends[:, -1] = tip  # exact: round-off off the z axis would turn the dihedral frame (eqs. 7-10)
        return space.states_from_endpoints(ends)

    return draw


#: Direction solutions asked of the closed form per draw [-] (it stops at this many).
DIRECTION_COUNT = 32


def direction_sampler(space: TrunkSpace, tip, direction, angle_tolerance: float, head: np.ndarray | None):
    """Sampler of states whose posture puts the tip at ``tip`` with its tangent within
    ``angle_tolerance`` [rad] of the unit ``direction``: the closed form of
    :func:`trunkplan.kinematics.direction.solve_direction` (free links only), its boundaries
    turned into states of ``space``, each checked again by forward kinematics of the state's IK.

    The first draw raises :class:`~trunkplan.kinematics.direction.DirectionUnreachable` (with the
    closest angle) when no posture within limits exists; later draws then return nothing.
    """
    tip = np.asarray(tip, dtype=float)
    d = np.asarray(direction, dtype=float)
    if space.fixed_links is not None:
        raise ValueError("a direction goal needs free links")
    first = [True]

    def draw(rng, B):
        try:
            sols = solve_direction(space.robot, tip, d, angle_tolerance, count=min(B, DIRECTION_COUNT), rng=rng)
        except DirectionUnreachable:
            if first[0]:
                raise
            return np.empty((0, space.dim))
        finally:
            first[0] = False
        ends = sols.endpoints.copy()
        ends[:, -1] = tip  # exact: the state's tip is the goal's
        X = space.states_from_endpoints(ends, head)
        return X[direction_errors(space, X, d) <= angle_tolerance]

    return draw


def direction_errors(space: TrunkSpace, X: np.ndarray, direction) -> np.ndarray:
    """Angle [rad] between the tip tangent of each state's posture (FK of its IK) and ``direction``;
    NaN-free: a state without IK gets π."""
    sol = space.solve(X)
    F = frames_from_sections(sol.s, sol.kappa, sol.phi, space.robot.dead_lengths)
    tz = F[:, -1, :3, 2]
    d = np.asarray(direction, dtype=float)
    ang = np.arctan2(np.linalg.norm(np.cross(tz, d), axis=-1), tz @ d)
    return np.where(sol.exists & np.isfinite(ang), ang, math.pi)


#: Near the edge of reach (a nearly stretched trunk) or folded tight, the in-limit postures at a tip
#: are a thin set that uniform samples miss: when none of the batches is within limits, the
#: REFINE samples nearest to the limits are moved towards them, REFINE_CHILDREN perturbations
#: each per round, for at most REFINE_ROUNDS rounds (a vectorized (1 + λ) evolution strategy in
#: the state space; each state's IK still puts the tip exactly at the goal) [-].
REFINE = 64
REFINE_CHILDREN = 8
REFINE_ROUNDS = 120


def limit_violation(space: TrunkSpace, sol) -> np.ndarray:
    """How far each state's posture is outside its section limits (0 within them; lengths as a
    share of their range, curvatures of their bound; summed over sections); inf without IK."""
    s_min, s_max, k_max = space._limit_arrays
    span = s_max - s_min
    with np.errstate(invalid="ignore"):
        v = (np.maximum(s_min - sol.s, 0.0) + np.maximum(sol.s - s_max, 0.0)) / span
        v = v + np.maximum(np.abs(sol.kappa) - k_max, 0.0) / np.maximum(k_max, 1e-12)
        total = v.sum(axis=1)
    return np.where(sol.exists & np.isfinite(total), total, np.inf)


def _refine(space: TrunkSpace, X: np.ndarray, v: np.ndarray, rng, deadline: float, validity: Validity) -> np.ndarray:
    """States within limits found by moving the states X (their violations v) towards the limits."""
    lo = np.full(space.dim, -np.inf)
    hi = np.full(space.dim, np.inf)
    rb = space.real_bounds()
    lo[: space.n_real], hi[: space.n_real] = rb[:, 0], rb[:, 1]
    free = np.arange(space.n_head, space.dim)  # the head (the goal tip, a path's end) stays
    scale = np.where(np.isfinite(hi - lo), hi - lo, 2 * math.pi)[free]
    sigma = np.full((len(X), 1), 0.05)
    found = []
    for _ in range(REFINE_ROUNDS):
        P = len(X)
        kids = np.repeat(X[:, None, :], REFINE_CHILDREN, axis=1)
        kids[:, :, free] += rng.standard_normal((P, REFINE_CHILDREN, len(free))) * sigma[:, :, None] * scale
        kids = np.clip(kids, lo, hi)
        kids[:, :, space.n_real:] = np.remainder(kids[:, :, space.n_real:] + math.pi, 2 * math.pi) - math.pi
        flat = kids.reshape(-1, space.dim)
        vk = limit_violation(space, space.solve(flat)).reshape(P, REFINE_CHILDREN)
        best = np.argmin(vk, axis=1)
        vb = vk[np.arange(P), best]
        better = vb < v
        X = np.where(better[:, None], kids[np.arange(P), best], X)
        v = np.where(better, vb, v)
        sigma = np.where(better[:, None], sigma * 1.5, sigma * 0.8).clip(1e-6, 0.5)
        if (v == 0).any():
            found.append(X[v == 0])
            keep = v > 0
            X, v, sigma = X[keep], v[keep], sigma[keep]
            if sum(len(f) for f in found) >= 8 or not len(X):
                break
        if time.perf_counter() > deadline or validity.past():
            break
    return np.concatenate(found) if found else np.empty((0, space.dim))


def find_goals(
    validity: Validity,
    draw,
    rng: np.random.Generator,
    rank,
    what: str,
    deadline: float,
    max_goals: int = MAX_GOALS,
) -> GoalSet:
    """Draw candidate states in batches until enough valid ones are found, then rank them.

    draw : (rng, B) -> states (≤ B, dim);  rank : (X, sol) -> costs (lower is better)
    what : the goal in words, for the detail sentence;  deadline : perf_counter time to stop drawing
    (after two batches at least); the validity's own deadline (:attr:`Validity.deadline`) stops it at
    once, its states then count as unchecked (:attr:`Validity.expired`)
    """
    space = validity.space
    valid_rows, within, first_at, drawn = [], 0, None, 0
    refinable = getattr(draw, "refinable", False)
    near, near_v = np.empty((0, space.dim)), np.empty(0)  # the samples nearest to the limits (refinement)
    for i in range(MAX_BATCHES):
        X = draw(rng, FIRST_BATCH if i == 0 else BATCH)
        drawn += len(X)
        if len(X):
            sol = space.solve(X)
            within += int(sol.valid.sum())
            if refinable and within == 0:
                near, near_v = np.concatenate([near, X]), np.concatenate([near_v, limit_violation(space, sol)])
                keep = np.argsort(near_v, kind="stable")[:REFINE]
                near, near_v = near[keep], near_v[keep]
            # only the first RANKED valid states are ranked: the rest of the batch is not checked
            ok = validity.states(X, sol, enough=RANKED - sum(len(v) for v in valid_rows))
            if ok.any():
                valid_rows.append(X[ok])
                first_at = first_at or time.perf_counter()
        found = sum(len(v) for v in valid_rows)
        if found >= RANKED or getattr(draw, "exhaustive", False) or (i >= 1 and time.perf_counter() > deadline):
            break
        if validity.past():  # the plan's hard deadline: the caller ends it TIMED_OUT
            break
    if within == 0 and len(near) and np.isfinite(near_v).any() and not validity.past():
        reach = np.isfinite(near_v)
        X = _refine(space, near[reach], near_v[reach], rng, max(deadline, time.perf_counter() + 0.2), validity)
        if len(X):
            sol = space.solve(X)
            within = int(sol.valid.sum())
            ok = validity.states(X, sol, enough=RANKED)
            if ok.any():
                valid_rows.append(X[ok])
                first_at = first_at or time.perf_counter()
    if not valid_rows:
        if within == 0:
            searched = (f" ({drawn} samples; the {int(np.isfinite(near_v).sum())} nearest to the limits refined)"
                        if np.isfinite(near_v).any() else f" ({drawn} samples)")
            return GoalSet(
                np.empty((0, space.dim)), "NO_IK_SOLUTION",
                f"no posture within the section limits reaches {what}{searched}", 0,
                chains=bool(np.isfinite(near_v).any())
            )
        return GoalSet(
            np.empty((0, space.dim)),
            "GOAL_IN_COLLISION",
            f"{within} postures within limits reach {what}, but every one collides",
            within,
        )
    X = np.concatenate(valid_rows)[:RANKED]
    sol = space.solve(X)
    order = np.argsort(rank(X, sol), kind="stable")
    return GoalSet(X[order[:max_goals]], within_limits=within, first_valid_at=first_at)
