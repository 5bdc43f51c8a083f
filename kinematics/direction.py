"""Tip direction goals: the tip at a point with its tangent along a given direction (closed form).

The goal is a tip position p and a unit direction t: the z axis of the last section frame
(after the dead piece). With free links a 3-section trunk has 9 numbers (s, κ, φ) and the
goal fixes 5, leaving a 4-dimensional family. It is searched in closed form, without a
numerical IK:

**One section as a chord.** A constant-curvature section from a with start tangent tₐ to its
bending end b with end tangent t_b bends in the plane of tₐ and the chord u = (b − a)/|b − a|,
and ``t_b = 2 (tₐ·u) u − tₐ``: the end tangent is the start tangent rotated by π about the
chord (its mirror image *in the chord line*; mirroring in the plane perpendicular to the chord
gives −t_b). The relation is an involution, so ``tₐ = 2 (t_b·u) u − t_b`` too, and
``θ = 2 acos(tₐ·u)``, ``s = |b − a| / sinc(θ/2)``.

**The last sections, backwards.** For n ≥ 3 the last n − 2 sections are sampled within their
limits as (s, κ, ψ), ψ the bending plane's roll about the known end tangent, and walked
backwards from the tip: bending end ``b = p − d t``, start ``a = b − s sinc θ t + s (θ/2)
sinc²(θ/2) m`` (m the bending direction at the end), start tangent ``cos θ t − sin θ m``.
This leaves the first two sections to reach a boundary p₂ with tangent t₂.

**Two sections in closed form.** Section 1 runs from the base (tangent z) along its chord
u₁ to b₁, its dead piece d₁ along t₁ = 2 (u₁·z) u₁ − z, then section 2 along its chord u₂,
which lies in the plane of t₁ and t₂ (it bisects them), to b₂ = p₂ − d₂ t₂. The closure
``λ₁ u₁ + d₁ t₁ + λ₂ u₂ = b₂`` needs ``det[b₂ − d₁ t₁, u₁, t₁ + t₂] = 0``; subtracting the
multiples of u₁ (t₁ = 2 (u₁·z) u₁ − z) turns it into
``u₁ · ((t₂ − z) × (b₂ + d₁ z)) = 0`` — linear in u₁. So u₁ is any unit vector on the
great circle perpendicular to N = (t₂ − z) × (b₂ + d₁ z), one angle ω, and λ₁, λ₂ follow
from a 2×2 solve. Every sample (sections n … 3, ω) is thus an exact solution; only the
section limits of sections 1 and 2 select among them. Each returned posture is checked with
forward kinematics (tip error and angle) before it is returned.

**What a torsion-free trunk can do with its tip frame.** Each section turns its frame about
an axis perpendicular to its start tangent (``Rz(φ) Ry(θ) Rz(−φ)``): the tangent moves along
a great-circle arc of the unit sphere and the frame is parallel-transported along it (no
twist about the backbone). The tip frame is therefore fixed by the tangent path: its roll,
measured against the shortest rotation taking z onto the tip tangent, is the signed area
(solid angle) enclosed by the tangent path z → t₁ → … → tₙ closed by the great-circle arc
from tₙ back to z (the holonomy of parallel transport, Gauss–Bonnet). One section has no
roll at all (the area is zero); with more sections the roll is a function of the posture,
not a joint: at a given tip position and direction it takes the values of that function
over the 4-dimensional family (sections with limits bound it to an interval), and nothing
holds it while the trunk moves. trunkplan therefore accepts tip *directions*, reports the
roll each solution ends up with (:attr:`DirectionSolutions.roll`), and rejects full
orientation goals (:func:`check_direction_goal`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .batch import frames_from_sections, rotations_from_sections, solve_chain_many, tips_from_sections
from .checks import check_point, check_scalar
from .errors import UnreachableError
from .robot import Robot
from .tolerances import LIMIT_REL

#: Default angle tolerance of a direction goal [rad].
DEFAULT_ANGLE_TOLERANCE = 0.05

#: Default tip tolerance used to accept a posture [m]; the closed form is exact to round-off,
#: so this only guards the forward-kinematics check against numerical failure.
DEFAULT_TOLERANCE = 1e-6

#: Random configurations of the leading sections per round [-]; about one in five admits an
#: in-limit pair of last sections (octarm-vi), whose ω arc is ~1 % of the circle wide.
SAMPLES = 24

#: ω angles scanned per sample on the arc where section n − 1 can bend enough, then ZOOMS
#: times around the best of them [-].
COARSE = 24
FINE = 11
ZOOMS = 1

#: Best leading configurations (by limit margin of the last two sections) kept as parents of
#: half the next round's samples, and their spread relative to each limit range [-].
ELITES = 6
SPREAD = 0.08

#: Directions tried per round inside the tolerance cone [-].
CONE_DIRECTIONS = 8

#: Rounds of sampling before falling back to directions inside the tolerance cone [-].
ROUNDS = 10

#: Rounds for directions inside the tolerance cone, then for the closest angle [-].
CONE_ROUNDS = 4

#: Postures of random redundancy sampled to estimate the closest reachable angle [-], and the
#: bisection steps that then narrow it along the great circle towards the direction [-].
CLOSEST_SAMPLES = 4096
NARROW_STEPS = 10


class DirectionUnreachable(UnreachableError):
    """No posture within limits reaches the tip with its tangent within the angle tolerance.

    closest_angle : float — the smallest angle to the requested direction found among
        postures within limits that reach the tip [rad] (an upper bound of the true minimum;
        NaN when no posture within limits reaches the tip position at all)
    """

    def __init__(self, message: str, closest_angle: float, field: str | None = None):
        super().__init__(message, field)
        self.closest_angle = closest_angle


class OrientationGoalError(ValueError):
    """A full tip orientation (with roll) was given as a goal; only a direction is accepted."""


@dataclass(frozen=True)
class DirectionSolutions:
    """Postures that put the tip at a point with its tangent along a direction.

    sections : ndarray, shape (m, n, 3) — (s, κ, φ) of each section, base first
    endpoints : ndarray, shape (m, n, 3) — section boundaries p₁ … pₙ (pₙ = the tip) [m]
    links : ndarray, shape (m, n) — chord lengths between boundaries [m] (the planner's links)
    within_limits : ndarray of bool, shape (m, n) — per section
    valid : ndarray of bool, shape (m,) — every section within limits
    tip_error : ndarray, shape (m,) — |FK tip − goal| [m]
    angle : ndarray, shape (m,) — angle between the FK tip tangent and the direction [rad]
    roll : ndarray, shape (m,) — twist of the tip frame about its tangent relative to the
        shortest rotation taking z onto the tangent [rad], in (−π, π]
    direction : ndarray, shape (m, 3) — the direction each posture was solved for: the requested
        one, or one inside its tolerance cone when the exact direction has no posture in limits
    """

    sections: np.ndarray
    endpoints: np.ndarray
    links: np.ndarray
    within_limits: np.ndarray
    valid: np.ndarray
    tip_error: np.ndarray
    angle: np.ndarray
    roll: np.ndarray
    direction: np.ndarray

    def __len__(self) -> int:
        return len(self.valid)


# ----------------------------------------------------------------------------- input checks
def check_direction_goal(direction=None, orientation=None) -> np.ndarray:
    """The unit direction of a goal; rejects full orientations.

    direction : array-like, shape (3,) — the tip tangent wanted; normalized here (non-zero)
    orientation : anything but None raises :class:`OrientationGoalError`: a torsion-free
        trunk's roll is not free (see the module docstring), so a quaternion cannot be a goal.
        The message gives the quaternion's z axis to use as ``direction`` when it can read it.
    """
    if orientation is not None:
        hint = ""
        try:
            q = np.asarray(orientation, dtype=float)
            if q.shape == (4,) and np.all(np.isfinite(q)) and np.linalg.norm(q) > 0:
                w, x, y, z = q / np.linalg.norm(q)  # [w, x, y, z]
                axis = [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)]
                axis = np.round(axis, 6).tolist()
                hint = f"; this orientation's z axis (taking it as [w, x, y, z]) is direction: {axis}"
        except (TypeError, ValueError):
            pass
        raise OrientationGoalError(
            "orientation: a full tip orientation cannot be a goal: a constant-curvature trunk without "
            "torsion has no roll joint, its tip frame is the base frame parallel-transported along the "
            "tangent path, so the roll about the tip tangent follows from the posture. Give the tip "
            "tangent as direction: [dx, dy, dz] (with angle_tolerance) instead" + hint
        )
    if direction is None:
        raise ValueError("direction: expected a vector [dx, dy, dz], got nothing")
    d = check_point(direction, "direction")
    norm = float(np.linalg.norm(d))
    if norm < 1e-9:
        raise ValueError(f"direction: expected a non-zero vector, got {d.tolist()}")
    return d / norm


# ----------------------------------------------------------------------------- geometry
_I1, _I2 = [1, 2, 0], [2, 0, 1]


def _cross(a, b):
    """Row-wise cross product of (m, 3) arrays (np.cross costs more than the arithmetic here)."""
    return a[..., _I1] * b[..., _I2] - a[..., _I2] * b[..., _I1]


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _perp_basis(t):
    """Two unit vectors e1, e2 completing t (…, 3) to a right-handed basis."""
    helper = np.where(np.abs(t[..., 2:3]) < 0.9, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    e1 = _unit(_cross(helper, t))
    e2 = _cross(t, e1)
    return e1, e2


def _pair_frame(p2, t2, d1, d2):
    """Per-goal part of :func:`_pair`: components of b2, t2 and the basis e1, e2 of N's great circle.

    p2, t2 : (m, 3) boundary and end tangent in the pair's base frame. Returns a tuple of
    (m, 1) component columns, so that ω arrays of shape (m, k) broadcast against it.
    """
    tx, ty, tz = (t2[:, i : i + 1] for i in range(3))
    bx, by, bz = (p2[:, i : i + 1] - d2 * t2[:, i : i + 1] for i in range(3))
    # N = (t2 − z) × (b2 + d1 z)
    cz = bz + d1
    nx = ty * cz - (tz - 1.0) * by
    ny = (tz - 1.0) * bx - tx * cz
    nz = tx * by - ty * bx
    nn = np.sqrt(nx * nx + ny * ny + nz * nz)
    # degenerate N (t2 = z, or b2 + d1 z parallel to t2 − z): every u1 meets the determinant;
    # take the circle through z and b2 (the planar case) and let the checks decide
    bad = nn <= 1e-12
    if bad.any():
        nx, ny, nz = np.where(bad, 0.0, nx), np.where(bad, cz, ny), np.where(bad, -by, nz)
        nn = np.sqrt(nx * nx + ny * ny + nz * nz)
        nn = np.where(nn > 0, nn, 1.0)
    nx, ny, nz = nx / nn, ny / nn, nz / nn
    # e1 = unit(h × n) with h = z (or x when n is near z), e2 = n × e1
    hx = (np.abs(nz) >= 0.9).astype(float)
    hz = 1.0 - hx
    e1x, e1y, e1z = -hz * ny, hz * nx - hx * nz, hx * ny
    en = np.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
    e1x, e1y, e1z = e1x / en, e1y / en, e1z / en
    e2x, e2y, e2z = ny * e1z - nz * e1y, nz * e1x - nx * e1z, nx * e1y - ny * e1x
    return bx, by, bz, tx, ty, tz, e1x, e1y, e1z, e2x, e2y, e2z


def _sinc(x):
    """sin(x)/x for x >= 0, 1 at 0 (the shift by 1e-300 is below round-off for every x > 0)."""
    x = x + 1e-300
    return np.sin(x) / x


def _pair(frame, d1, omega, full: bool = False):
    """Two sections from the pair's base (tangent z) to boundary p2 with end tangent t2, in closed form.

    frame : :func:`_pair_frame` of the goal; d1 : dead length of the first of the two sections;
    omega : angle of the first chord u1 on the great circle perpendicular to
    N = (t2 − z) × (b2 + d1 z), broadcastable against the frame's (m, 1) columns.

    Returns s (2 arrays), κ (2 arrays) and a mask of entries with positive chords; with
    ``full`` also u1, p1 and t1 as (x, y, z) component tuples.
    """
    bx, by, bz, tx, ty, tz, e1x, e1y, e1z, e2x, e2y, e2z = frame
    co, so = np.cos(omega), np.sin(omega)
    ux, uy, uz = co * e1x + so * e2x, co * e1y + so * e2y, co * e1z + so * e2z
    uz = np.minimum(np.maximum(uz, -1.0), 1.0)
    half1 = np.arccos(uz)  # θ1 / 2
    # t1 = 2 (u1·z) u1 − z, the first section's end tangent
    t1x, t1y, t1z = 2.0 * uz * ux, 2.0 * uz * uy, 2.0 * uz * uz - 1.0
    vx, vy, vz = t1x + tx, t1y + ty, t1z + tz
    vn = np.sqrt(vx * vx + vy * vy + vz * vz)
    inv = 1.0 / np.maximum(vn, 1e-12)
    vx, vy, vz = vx * inv, vy * inv, vz * inv  # u2: the second chord bisects t1 and t2
    wx, wy, wz = bx - d1 * t1x, by - d1 * t1y, bz - d1 * t1z
    wu1 = wx * ux + wy * uy + wz * uz
    wu2 = wx * vx + wy * vy + wz * vz
    c12 = ux * vx + uy * vy + uz * vz
    cc = 1.0 - c12 * c12
    ok = (vn > 1e-12) & (cc > 1e-12) & (half1 < math.pi - 1e-9)
    inv = 1.0 / np.maximum(cc, 1e-12)
    lam1 = (wu1 - wu2 * c12) * inv  # w = λ1 u1 + λ2 u2 (Cramer with |u1| = |u2| = 1)
    lam2 = (wu2 - c12 * wu1) * inv
    dx, dy, dz = t1x - tx, t1y - ty, t1z - tz
    half2 = np.arctan2(np.sqrt(dx * dx + dy * dy + dz * dz), vn)  # θ2/2 on the short branch
    back = lam2 < 0.0  # the chord points against the bisector: θ2 > π
    half2 = half2 + back * (math.pi - 2.0 * half2)
    lam2 = np.abs(lam2)
    ok &= lam1 > 0.0
    s1 = lam1 / _sinc(half1)
    s2 = lam2 / _sinc(half2)
    k1 = 2.0 * half1 / np.maximum(s1, 1e-300)
    k2 = 2.0 * half2 / np.maximum(s2, 1e-300)
    if not full:
        return (s1, s2), (k1, k2), ok
    p1 = (lam1 * ux + d1 * t1x, lam1 * uy + d1 * t1y, lam1 * uz + d1 * t1z)
    return (s1, s2), (k1, k2), ok, (ux, uy, uz), p1, (t1x, t1y, t1z)


def _margin(lim, s, kappa):
    """Smallest normalized slack of two sections' limits (negative when violated).

    lim : (2, 3) rows [s_min, s_max, kappa_max]; s, kappa : pairs of equally shaped arrays.
    """
    out = None
    for i in range(2):
        lo, hi, kmax = lim[i]
        span = max(hi - lo, 1e-3 * max(hi, 1e-9))
        m = np.minimum(np.minimum(s[i] - lo, hi - s[i]) / span, (kmax - kappa[i]) / max(kmax, 1e-9))
        out = m if out is None else np.minimum(out, m)
    return out


def _lead(robot: Robot, rng, m: int, parents=None, spread: float = 0.1):
    """m in-limit configurations of sections 1 … n − 2 and the frame (R, P) at boundary n − 2.

    Random within the limits, or (``parents``: (s, κ, φ) arrays of shape (q, n − 2)) Gaussian
    children of the parents, ``spread`` times each range wide, clipped into the limits.
    """
    j = robot.n - 2
    s, k, phi = np.empty((m, j)), np.empty((m, j)), np.empty((m, j))
    R = np.broadcast_to(np.eye(3), (m, 3, 3))
    P = np.zeros((m, 3))
    pick = None if parents is None else rng.integers(0, len(parents[0]), m)
    for i in range(j):
        sec = robot.sections[i]
        if pick is None:
            s[:, i] = rng.uniform(sec.s_min, sec.s_max, m)
            k[:, i] = sec.kappa_max * np.sqrt(rng.uniform(0.0, 1.0, m))  # θ spread evenly in area
            phi[:, i] = rng.uniform(-math.pi, math.pi, m)
        else:
            noise = rng.normal(0.0, spread, (3, m))
            s[:, i] = np.clip(parents[0][pick, i] + noise[0] * (sec.s_max - sec.s_min), sec.s_min, sec.s_max)
            k[:, i] = np.clip(parents[1][pick, i] + noise[1] * sec.kappa_max, 0.0, sec.kappa_max)
            phi[:, i] = parents[2][pick, i] + noise[2] * math.pi
        Ri = rotations_from_sections(s[:, i], k[:, i], phi[:, i])
        ti = tips_from_sections(s[:, i], k[:, i], phi[:, i]) + sec.dead_length * Ri[:, :, 2]
        P = P + np.einsum("bij,bj->bi", R, ti)
        R = R @ Ri
    return s, k, phi, R, P


def _search(robot: Robot, lim, tip, dirs, rng, samples: int, coarse: int, fine: int, parents=None, spread=0.1):
    """One round: exact solutions for the goal rows (tip (3,), dirs (D, 3)).

    For each of ``samples`` random leading configurations a goal row, the ω circle of the
    last two sections is scanned on ``coarse`` angles, and around its best angle on ``fine``
    more; the best-margin ω is kept when every section is within limits.
    With ``parents`` half the leading configurations are children of them (see :func:`_lead`).
    Returns row indices, lead (s, κ, φ) (m, n − 2), ω (m,) and local goals (m, 3) ×2 of the
    solutions, and the lead (s, κ, φ) of the best-margin samples (elites for the next round).
    """
    n = robot.n
    dA, dB = robot.sections[n - 2].dead_length, robot.sections[n - 1].dead_length
    D = len(dirs)
    m = D * samples
    rows = np.repeat(np.arange(D), samples)
    if parents is None or robot.n == 2:
        s0, k0, ph0, R, P = _lead(robot, rng, m)
    else:
        g = _lead(robot, rng, m - m // 2)
        c = _lead(robot, rng, m // 2, parents, spread)
        s0, k0, ph0, R, P = (np.concatenate([x, y]) for x, y in zip(g, c, strict=True))
    tipl = np.einsum("bji,bj->bi", R, tip - P)
    dirl = np.einsum("bji,bj->bi", R, dirs[rows])
    frame = _pair_frame(tipl, dirl, dA, dB)
    pair_lim = lim[n - 2 :]
    # only the arc of the circle where u1·z >= cos(θmax/2) can keep section A within κ s <= θmax
    e1z, e2z = frame[8], frame[11]
    amp = np.sqrt(e1z * e1z + e2z * e2z)
    theta_max = min(pair_lim[0, 1] * pair_lim[0, 2], 2.0 * math.pi)
    ratio = math.cos(0.5 * theta_max) / np.where(amp > 1e-12, amp, 1e-12)
    reach = ratio <= 1.0
    half = np.arccos(np.clip(ratio, -1.0, 1.0))
    grid = (np.arange(coarse)[None, :] + rng.uniform(0.0, 1.0, (m, 1))) * (2.0 / coarse) - 1.0
    om = np.arctan2(e2z, e1z) + half * grid
    step = 2.0 * half / coarse
    idx = np.arange(m)
    s2, k2, ok = _pair(frame, dA, om)
    mg = np.where(ok & reach, _margin(pair_lim, s2, k2), -np.inf)
    offsets = np.linspace(-1.0, 1.0, fine)[None, :]
    for _ in range(ZOOMS):  # zoom in around the best angle: ω arcs in limits can be ~0.02 rad wide
        om = om[idx, np.argmax(mg, axis=1)][:, None] + step * offsets
        s2, k2, ok = _pair(frame, dA, om)
        mg = np.where(ok & reach, _margin(pair_lim, s2, k2), -np.inf)
        step = step * (2.0 / (fine - 1))
    best = np.argmax(mg, axis=1)
    keep = mg[idx, best] >= -LIMIT_REL
    omega = om[idx, best]
    top = np.argsort(-mg[idx, best])[:ELITES]
    elites = (s0[top], k0[top], ph0[top])
    return rows[keep], s0[keep], k0[keep], ph0[keep], omega[keep], tipl[keep], dirl[keep], elites


def _assemble(robot: Robot, s0, k0, ph0, omega, tipl, dirl):
    """Full sections (s, κ, φ), each (m, n), from the lead configurations and ω."""
    n = robot.n
    dA, dB = robot.sections[n - 2].dead_length, robot.sections[n - 1].dead_length
    frame = _pair_frame(tipl, dirl, dA, dB)
    s2, k2, _, u1, p1, t1 = _pair(frame, dA, omega[:, None], full=True)
    s2, k2 = np.concatenate(s2, axis=1), np.concatenate(k2, axis=1)
    u1, p1, t1 = (np.concatenate(v, axis=1) for v in (u1, p1, t1))
    phA = np.arctan2(u1[:, 1], u1[:, 0])
    chordB = tipl - dB * dirl - p1
    mB = chordB - np.einsum("ij,ij->i", chordB, t1)[:, None] * t1
    RA = rotations_from_sections(s2[:, 0], k2[:, 0], phA)
    mloc = np.einsum("bji,bj->bi", RA, mB)
    phB = np.arctan2(mloc[:, 1], mloc[:, 0])
    s = np.concatenate([s0, s2], axis=1)
    k = np.concatenate([k0, k2], axis=1)
    phi = np.concatenate([ph0, phA[:, None], phB[:, None]], axis=1)
    return s, k, phi


def _roll(R, t):
    """Twist of rotations R (m, 3, 3) about their z column t relative to the shortest rotation z → t.

    The shortest rotation takes the base x axis to ``x − t_x/(1 + t_z) (t + z)``; the roll is the
    angle from that vector to R's x column about t (undefined for t = −z, reported as 0 there).
    """
    x = R[:, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(t[:, 2] > -1.0 + 1e-12, t[:, 0] / (1.0 + t[:, 2]), 0.0)
    xs = -f[:, None] * t
    xs[:, 0] += 1.0
    xs[:, 2] -= f
    ys = _cross(t, xs)
    return np.arctan2(np.einsum("ij,ij->i", x, ys), np.einsum("ij,ij->i", x, xs))


def _limits_arrays(robot: Robot):
    lim = np.array([[sec.s_min, sec.s_max, sec.kappa_max] for sec in robot.sections])
    tol_s = LIMIT_REL * np.maximum(1.0, lim[:, 1])
    tol_k = LIMIT_REL * np.maximum(1.0, lim[:, 2])
    return lim, tol_s, tol_k


def _within(lim, tol_s, tol_k, s, kappa):
    with np.errstate(invalid="ignore"):
        return (s >= lim[:, 0] - tol_s) & (s <= lim[:, 1] + tol_s) & (kappa <= lim[:, 2] + tol_k)


def solve_direction(
    robot: Robot,
    tip,
    direction,
    angle_tolerance: float = DEFAULT_ANGLE_TOLERANCE,
    tolerance: float = DEFAULT_TOLERANCE,
    count: int = 8,
    rng: np.random.Generator | int | None = None,
    orientation=None,
) -> DirectionSolutions:
    """Postures within limits whose tip is at ``tip`` with its tangent within ``angle_tolerance`` of ``direction``.

    Parameters
    ----------
    robot : Robot — two or more sections (one section: its tangent follows from the tip)
    tip : array-like, shape (3,) — tip position in the base frame [m]
    direction : array-like, shape (3,) — wanted tip tangent (normalized here)
    angle_tolerance : float — accepted angle between the tip tangent and ``direction`` [rad]
    tolerance : float — accepted tip error [m] of the forward-kinematics check
    count : int — postures wanted (distinct samples of the 4-dimensional family)
    rng : numpy Generator or seed — the sampling of the family
    orientation : must be None: full orientations are rejected (:func:`check_direction_goal`)

    Returns
    -------
    DirectionSolutions with up to ``count`` postures, all within limits (``valid``), exact
    in direction when the exact direction has in-limit postures, otherwise inside the cone.

    Raises
    ------
    DirectionUnreachable (an UnreachableError) with ``closest_angle`` when none is found;
    OrientationGoalError for an orientation; ValueError for malformed inputs.
    """
    d = check_direction_goal(direction, orientation)
    p = check_point(tip, "tip")
    tol_a = check_scalar(angle_tolerance, "angle_tolerance")
    tol_p = check_scalar(tolerance, "tolerance")
    if not (0.0 <= tol_a < math.pi):
        raise ValueError(f"angle_tolerance: expected an angle in [0, π) rad, got {tol_a}")
    if not tol_p > 0.0:
        raise ValueError(f"tolerance: expected a positive length, got {tol_p}")
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or not 1 <= count <= 10**6:
        raise ValueError(f"count: expected a whole number 1..1000000, got {count!r}")
    count = int(count)
    if not isinstance(robot, Robot):
        raise TypeError(f"robot: expected a Robot (trunkplan.formats.load_robot(name) loads one), got "
                        f"{type(robot).__name__}")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    if robot.n == 1:
        return _single(robot, p, d, tol_a, tol_p)
    lim, tol_s, tol_k = _limits_arrays(robot)
    parts, found, elites = [], 0, None
    # the exact direction first (elites of each round guide half the next round's samples),
    # then directions spread inside the tolerance cone
    for r in range(ROUNDS + (CONE_ROUNDS if tol_a > 0 else 0)):
        if r < ROUNDS:
            dirs, samples, parents = d[None, :], SAMPLES, elites
        else:
            dirs, samples, parents = _cone(d, tol_a, CONE_DIRECTIONS, rng), max(2, SAMPLES // CONE_DIRECTIONS), None
        coarse = COARSE
        if robot.n == 2:  # nothing to sample before the pair: the family is the ω circle alone
            samples, coarse = 1, COARSE * SAMPLES
        *hit, elites = _search(robot, lim, p, dirs, rng, samples, coarse, FINE, parents, SPREAD)
        if len(hit[0]):
            parts.append((*hit[1:], dirs[hit[0]]))
            found += len(hit[0])
        if found >= count:
            break
    out = _accept(robot, lim, tol_s, tol_k, p, d, tol_a, tol_p, parts, count)
    if out is not None:
        return out
    closest, trial, hit = _closest(robot, p, d, rng)
    if hit is not None and closest <= tol_a:  # the narrowing found a direction the rounds missed
        part = (*hit[1:-1], np.repeat(trial[None], len(hit[0]), 0))
        out = _accept(robot, lim, tol_s, tol_k, p, d, tol_a, tol_p, [part], count)
        if out is not None:
            return out
    if math.isnan(closest):
        raise DirectionUnreachable(
            f"tip: no posture within the section limits reaches {np.round(p, 6).tolist()} at all", closest, "tip"
        )
    raise DirectionUnreachable(
        f"direction: no posture within the section limits reaches the tip {np.round(p, 6).tolist()} with its "
        f"tangent within {tol_a:.4g} rad of {np.round(d, 6).tolist()}; the closest angle found is "
        f"{closest:.4g} rad",
        closest,
        "direction",
    )


def _accept(robot, lim, tol_s, tol_k, p, d, tol_a, tol_p, parts, count):
    """Assemble the solutions of the rounds, check them with FK and the limits, pack up to ``count``."""
    if not parts:
        return None
    s0, k0, ph0, omega, tipl, dirl, dd = (np.concatenate(c) for c in zip(*parts, strict=True))
    s, k, phi = _assemble(robot, s0, k0, ph0, omega, tipl, dirl)
    F = frames_from_sections(s, k, phi, robot.dead_lengths)
    tip_err = np.linalg.norm(F[:, -1, :3, 3] - p, axis=-1)
    tz = F[:, -1, :3, 2]
    angle = np.arctan2(np.linalg.norm(_cross(tz, d), axis=-1), tz @ d)
    keep = (tip_err <= tol_p) & (angle <= tol_a + 1e-12) & np.all(_within(lim, tol_s, tol_k, s, k), axis=-1)
    idx = np.flatnonzero(keep)[:count]  # exact-direction solutions come first
    if not len(idx):
        return None
    return _pack(robot, s[idx], k[idx], phi[idx], F[idx], tip_err[idx], angle[idx], dd[idx])


def _cone(d, tol, m, rng):
    """m unit directions spread inside the cone of half-angle tol about d (area-uniform)."""
    e1, e2 = _perp_basis(d[None, :])
    a = np.arccos(1.0 - rng.uniform(0.0, 1.0, m) * (1.0 - math.cos(tol)))
    b = rng.uniform(-math.pi, math.pi, m)
    v = np.cos(a)[:, None] * d + np.sin(a)[:, None] * (np.cos(b)[:, None] * e1 + np.sin(b)[:, None] * e2)
    return _unit(v)


def _pack(robot, s, k, phi, F, tip_err, angle, solved_dir) -> DirectionSolutions:
    lim, tol_s, tol_k = _limits_arrays(robot)
    within = _within(lim, tol_s, tol_k, s, k)
    ends = F[:, :, :3, 3]
    starts = np.concatenate([np.zeros((len(s), 1, 3)), ends[:, :-1]], axis=1)
    return DirectionSolutions(
        sections=np.stack([s, k, phi], axis=-1),
        endpoints=ends,
        links=np.linalg.norm(ends - starts, axis=-1),
        within_limits=within,
        valid=np.all(within, axis=-1),
        tip_error=tip_err,
        angle=angle,
        roll=_roll(F[:, -1, :3, :3], F[:, -1, :3, 2]),
        direction=np.asarray(solved_dir, dtype=float),
    )


def _single(robot, p, d, tol_a, tol_p) -> DirectionSolutions:
    """One section: the tip fixes (s, κ, φ) and with them the tangent."""
    sec = robot.sections[0]
    sol = solve_chain_many(p[None, :], [float(np.linalg.norm(p))], np.empty((1, 0)), np.empty((1, 0)),
                           [sec.dead_length], [sec.limits])
    if not sol.valid[0]:
        raise DirectionUnreachable("tip: no posture of the single section within its limits reaches it", math.nan,
                                   "tip")
    s, k, phi = sol.s, sol.kappa, sol.phi
    F = frames_from_sections(s, k, phi, [sec.dead_length])
    tz = F[:, -1, :3, 2]
    angle = np.arctan2(np.linalg.norm(_cross(tz, d), axis=-1), tz @ d)
    tip_err = np.linalg.norm(F[:, -1, :3, 3] - p, axis=-1)
    if angle[0] > tol_a or tip_err[0] > tol_p:
        raise DirectionUnreachable(
            f"direction: a single section's tangent at this tip is fixed, {float(angle[0]):.4g} rad from the "
            f"requested direction (tolerance {tol_a:.4g} rad)", float(angle[0]), "direction"
        )
    return _pack(robot, s, k, phi, F, tip_err, angle, tz)


def closest_angle(robot: Robot, tip, direction, rng=None) -> float:
    """Smallest angle to ``direction`` found among in-limit postures that reach ``tip`` [rad].

    Samples the redundancy of the position-only problem (random links within each section's
    chord range, radii and dihedrals; the §IV closed form), then narrows the gap with the
    direction solver along the great circle towards ``direction``. The result is an upper
    bound of the true minimum; NaN when no sampled posture within limits reaches ``tip``.
    """
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    return _closest(robot, check_point(tip, "tip"), check_direction_goal(direction), rng)[0]


def _closest(robot: Robot, p, d, rng):
    """(closest angle, the direction reached there, the last successful :func:`_search` hit or None)."""
    n = robot.n
    dead = robot.dead_lengths
    lim = _limits_arrays(robot)[0]
    chords = _chord_ranges(robot)
    best_dir, best = None, math.inf
    R = float(np.linalg.norm(p))
    samples = CLOSEST_SAMPLES
    for _ in range(2):
        links = rng.uniform(chords[:, 0], chords[:, 1], (samples, n))
        radii = np.empty((samples, max(n - 2, 0)))
        ok = np.ones(samples, dtype=bool)
        Rk = np.full(samples, R)
        for j in range(n - 1, 1, -1):
            inner = links[:, :j]
            lo = np.maximum(np.abs(Rk - links[:, j]), np.maximum(0.0, 2 * inner.max(axis=1) - inner.sum(axis=1)))
            hi = np.minimum(Rk + links[:, j], inner.sum(axis=1))
            ok &= hi >= lo
            radii[:, j - 2] = lo + rng.uniform(0.0, 1.0, samples) * np.maximum(hi - lo, 0.0)
            Rk = radii[:, j - 2]
        dih = rng.uniform(-math.pi, math.pi, (samples, n - 1))
        sol = solve_chain_many(np.broadcast_to(p, (samples, 3)), links, radii, dih, dead,
                               [sec.limits for sec in robot.sections])
        good = sol.valid & ok
        if good.any():
            F = frames_from_sections(sol.s[good], sol.kappa[good], sol.phi[good], dead)
            tz = F[:, -1, :3, 2]
            ang = np.arccos(np.clip(tz @ d, -1.0, 1.0))
            i = int(np.argmin(ang))
            if ang[i] < best:
                best, best_dir = float(ang[i]), tz[i]
    if best_dir is None:
        return math.nan, None, None
    # narrow along the great circle from the best direction found towards the requested one
    lo_a, hi_a, found_dir, found = 0.0, best, best_dir, None
    e = best_dir - (best_dir @ d) * d
    if np.linalg.norm(e) > 1e-12 and n >= 2:
        e = e / np.linalg.norm(e)
        samples, coarse = (1, COARSE * SAMPLES) if n == 2 else (2 * SAMPLES, COARSE)
        parents = None
        for _ in range(NARROW_STEPS):
            mid = 0.5 * (lo_a + hi_a)
            trial = math.cos(mid) * d + math.sin(mid) * e
            for _attempt in range(2):  # near the boundary hits are rare: a second, guided try
                hit = _search(robot, lim, p, trial[None, :], rng, samples, coarse, FINE, parents, SPREAD)
                parents = hit[-1]  # the best margins so far guide the next samples
                if len(hit[0]):
                    break
            if len(hit[0]):
                hi_a, found_dir, found = mid, trial, hit
                parents = (hit[1], hit[2], hit[3])
            else:
                lo_a = mid
    return float(hi_a), found_dir, found


_CHORD_CACHE: dict[tuple, np.ndarray] = {}


def _chord_ranges(robot: Robot, grid: int = 41) -> np.ndarray:
    """Boundary-to-boundary chord range of each section within its limits (grid over s, κ) [m]."""
    key = robot.sections
    if key not in _CHORD_CACHE:
        out = np.empty((robot.n, 2))
        for i, sec in enumerate(robot.sections):
            s, k = np.meshgrid(np.linspace(sec.s_min, sec.s_max, grid), np.linspace(0.0, sec.kappa_max, grid))
            F = frames_from_sections(s[..., None], k[..., None], np.zeros_like(s)[..., None], [sec.dead_length])
            c = np.linalg.norm(F[..., 0, :3, 3], axis=-1)
            out[i] = c.min(), c.max()
        _CHORD_CACHE[key] = out
    return _CHORD_CACHE[key].copy()
