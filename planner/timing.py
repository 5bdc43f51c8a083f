"""Time parameterization under actuator speed and acceleration limits (ARCHITECTURE.md §3 mapping).

Each section's bending actuators have lengths ``l_i = s (1 − κ d cos(σ_i − φ))``
(:func:`kinematics.actuator_lengths_from_sections`). The dense waypoints are mapped to
actuator space, a cubic spline through them is time-parameterized by TOPP-RA (time-optimal
under ``|dl/dt| ≤ speed`` and ``|d²l/dt²| ≤ acceleration``, at rest at both ends), and the
waypoints get the times at which the spline passes them. A final pass checks the limits on
the waypoints themselves, by finite differences, and stretches time uniformly if round-off
or the spline's curvature between knots left a small excess: what is returned honours the
limits waypoint to waypoint.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import sys

import numpy as np
from trunkplan.kinematics import Robot, actuator_lengths_from_sections
from trunkplan.standins import Deferred, DeferredNames, stand_ins

#: Slack on the limits when checking the finite-difference rates of the result [-].
RATE_SLACK = 1e-6

#: Speed [m/s] (and a tenth of the acceleration [m/s²]) of the virtual actuators of a robot with no
#: actuator description: three a section on its tube radius.
FALLBACK_SPEED = 0.05

#: A conservative cost of TOPP-RA per waypoint [s] (about 65 µs measured on one idle core): the
#: pipeline does not start a time parameterization whose estimate would pass the plan's deadline.
SECONDS_PER_WAYPOINT = 2e-4


def actuator_paths(robot: Robot, s: np.ndarray, kappa: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Actuator lengths along a path: (m, n) section arrays -> (m, n · a) [m]."""
    act = robot.actuators
    cols = [
        actuator_lengths_from_sections(s[:, i], kappa[:, i], phi[:, i], act.ring_radius[i], act.angles)
        for i in range(robot.n)
    ]
    return np.concatenate(cols, axis=1)


def finite_rates(L: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """Largest |velocity| and |acceleration| of waypoints L (m, k) at times t (m,) by finite differences."""
    if len(t) < 2:
        return 0.0, 0.0
    dt = np.diff(t)
    moving = dt > 0
    v = np.zeros((len(dt), L.shape[1]))
    v[moving] = np.diff(L, axis=0)[moving] / dt[moving, None]
    vmax = float(np.abs(v).max(initial=0.0))
    if len(t) < 3:
        return vmax, 0.0
    mid = 0.5 * (dt[1:] + dt[:-1])
    a = np.diff(v, axis=0) / np.maximum(mid, 1e-300)[:, None]
    return vmax, float(np.abs(a).max(initial=0.0))


def _deferred_matplotlib():
    """toppra imports ``matplotlib.pyplot`` (~0.4 s) only for its plot helpers: import toppra
    with stand-ins so a plan does not pay for it; ``sys.modules`` is restored at once."""
    if "matplotlib" in sys.modules:
        return contextlib.nullcontext()
    return stand_ins({"matplotlib": Deferred("matplotlib"), "matplotlib.pyplot": Deferred("matplotlib.pyplot")})


#: What toppra's import takes from scipy (~0.25 s of import, 40 MiB): ``toppra.interpolator`` and
#: ``toppra.simplepath`` take spline classes (``from scipy.interpolate import …``), the ECOS wrapper
#: ``import scipy.sparse``. A plan uses none of them: its path is :func:`_spline_path` (numpy) and its
#: solver the seidel wrapper (compiled, no scipy).
SCIPY_AT_TOPPRA_IMPORT = ("scipy", "scipy.interpolate", "scipy.sparse")


def _deferred_scipy():
    """While toppra is imported, scipy's modules are stand-ins: toppra's names for scipy's classes
    import the real ones when they are first used (a ``toppra.SplineInterpolator`` still works)."""
    if "scipy" in sys.modules:  # already paid for (a process that uses scipy anyway): the real thing
        return contextlib.nullcontext()
    return stand_ins({"scipy": Deferred("scipy"), "scipy.interpolate": DeferredNames("scipy.interpolate"),
                      "scipy.sparse": Deferred("scipy.sparse")})


#: numpy submodules numpy imports on first attribute access, for developers (f2py brings
#: charset_normalizer, testing brings unittest): scipy's vendored array-api-compat reads every
#: attribute of numpy when scipy.interpolate is imported, which imported them.
NUMPY_DEV_MODULES = ("f2py", "testing")


@contextlib.contextmanager
def _deferred_numpy_dev_modules():
    """While toppra (and so, where it is real, scipy) is imported, numpy's developer submodules are
    stand-ins that import the real module on first use; numpy's own attributes are restored at once."""
    placed = {}
    for name in NUMPY_DEV_MODULES:
        if f"numpy.{name}" not in sys.modules and name not in np.__dict__:
            placed[name] = Deferred(f"numpy.{name}")
            setattr(np, name, placed[name])
    try:
        yield
    finally:
        for name, stand_in in placed.items():
            if np.__dict__.get(name) is stand_in:
                delattr(np, name)  # numpy's lazy __getattr__ serves it again


def _import_toppra():
    """toppra, imported without matplotlib and scipy (see the stand-ins above)."""
    with _deferred_matplotlib(), _deferred_scipy(), _deferred_numpy_dev_modules():
        import toppra
        import toppra.algorithm
        import toppra.constraint
    logging.getLogger("toppra").setLevel(logging.ERROR)
    return toppra


def solve_tridiagonal(lower: np.ndarray, diag: np.ndarray, upper: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """x (n, k) with ``lower[i]·x[i-1] + diag[i]·x[i] + upper[i]·x[i+1] = rhs[i]`` (``lower[0]`` and
    ``upper[-1]`` unused), for a diagonally dominant system: cyclic reduction, each level halves the
    unknowns in a few whole-array operations (log2 n levels, no loop over the rows)."""
    n = len(diag)
    if n == 1:
        return rhs / diag[0]
    # a virtual row (0·x + 1·x = 0) on each side, so every row has both neighbours
    a = np.concatenate([[0.0], lower, [0.0]])
    b = np.concatenate([[1.0], diag, [1.0]])
    c = np.concatenate([[0.0], upper, [0.0]])
    a[1], c[-2] = 0.0, 0.0
    d = np.concatenate([np.zeros((1,) + rhs.shape[1:]), rhs, np.zeros((1,) + rhs.shape[1:])])
    x = np.zeros_like(d)
    _reduce(a, b, c, d, x)
    return x[1:-1]


def _reduce(a, b, c, d, x) -> None:
    """Solve the padded system (first and last rows virtual) into x by eliminating the odd rows."""
    n = len(b)
    if n <= 3:  # one real row between the virtual ones
        x[1:-1] = d[1:-1] / b[1:-1, None]
        return
    ev = slice(2, n - 1, 2)  # real rows kept: 2, 4, …; their neighbours 1, 3, … are eliminated
    lo, hi = slice(1, n - 2, 2), slice(3, n, 2)
    alpha = -a[ev] / b[lo]
    gamma = -c[ev] / b[hi]
    ra = np.concatenate([[0.0], alpha * a[lo], [0.0]])
    rb = np.concatenate([[1.0], b[ev] + alpha * c[lo] + gamma * a[hi], [1.0]])
    rc = np.concatenate([[0.0], gamma * c[hi], [0.0]])
    rd = np.concatenate([d[:1] * 0.0, d[ev] + alpha[:, None] * d[lo] + gamma[:, None] * d[hi], d[:1] * 0.0])
    rx = np.zeros_like(rd)
    _reduce(ra, rb, rc, rd, rx)
    x[ev] = rx[1:-1]
    odd = slice(1, n - 1, 2)
    x[odd] = (d[odd] - a[odd, None] * x[0:n - 2:2] - c[odd, None] * x[2:n:2]) / b[odd, None]


def not_a_knot_slopes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """First derivatives (m, k) at the knots x (m,) of the C2 cubic spline through y (m, k) with
    not-a-knot ends: the linear system of ``scipy.interpolate.CubicSpline`` (the same rows, and
    its line for two knots and parabola for three)."""
    n = len(x)
    dx = np.diff(x)
    slope = np.diff(y, axis=0) / dx[:, None]
    if n == 2:
        return np.vstack([slope[0], slope[0]])
    if n == 3:
        A = np.array([[1.0, 1.0, 0.0], [dx[1], 2.0 * (dx[0] + dx[1]), dx[0]], [0.0, 1.0, 1.0]])
        b = np.stack([2.0 * slope[0], 3.0 * (dx[0] * slope[1] + dx[1] * slope[0]), 2.0 * slope[1]])
        return np.linalg.solve(A, b)
    # rows 1 … n-2: dx[i]·s[i-1] + 2 (dx[i-1] + dx[i])·s[i] + dx[i-1]·s[i+1] = rhs[i]
    lower, upper = dx[1:].copy(), dx[:-1].copy()
    diag = 2.0 * (dx[:-1] + dx[1:])
    rhs = 3.0 * (dx[1:, None] * slope[:-1] + dx[:-1, None] * slope[1:])
    # the not-a-knot rows (scipy's): dx[1]·s[0] + (x[2] − x[0])·s[1] = r0, and at the end
    # (x[-1] − x[-3])·s[-2] + dx[-2]·s[-1] = r1; s[0] and s[-1] are eliminated from rows 1 and n-2
    # with them, which leaves a diagonally dominant system in s[1] … s[n-2]
    d0, d1 = x[2] - x[0], x[-1] - x[-3]
    r0 = ((dx[0] + 2.0 * d0) * dx[1] * slope[0] + dx[0] ** 2 * slope[1]) / d0
    r1 = (dx[-1] ** 2 * slope[-2] + (2.0 * d1 + dx[-1]) * dx[-2] * slope[-1]) / d1
    w0, w1 = lower[0] / dx[1], upper[-1] / dx[-2]
    diag[0] -= w0 * d0
    rhs[0] -= w0 * r0
    diag[-1] -= w1 * d1
    rhs[-1] -= w1 * r1
    inner = solve_tridiagonal(lower, diag, upper, rhs)
    s = np.empty((n, y.shape[1]))
    s[1:-1] = inner
    s[0] = (r0 - d0 * inner[0]) / dx[1]
    s[-1] = (r1 - d1 * inner[-1]) / dx[-2]
    return s


_SPLINE_PATH = None


def _spline_path(ss: np.ndarray, waypoints: np.ndarray):
    """The geometric path TOPP-RA parameterizes: the not-a-knot cubic spline through the waypoints
    (m, k) at path positions ss (m,), as ``toppra.SplineInterpolator(ss, waypoints)`` builds with
    scipy's CubicSpline, here in numpy (a toppra ``AbstractGeometricPath``)."""
    global _SPLINE_PATH
    if _SPLINE_PATH is None:
        _SPLINE_PATH = _spline_path_class(_import_toppra().interpolator.AbstractGeometricPath)
    return _SPLINE_PATH(ss, waypoints)


def _spline_path_class(base):
    class CubicSplinePath(base):
        """Piecewise cubic in local coordinates u = s − ss[i] on [ss[i], ss[i+1]] (the last
        interval also beyond the ends), evaluated in the order scipy's PPoly sums the terms."""

        def __init__(self, ss, waypoints):
            x = np.asarray(ss, dtype=float)
            y = np.asarray(waypoints, dtype=float)
            if y.ndim != 2 or len(x) != len(y) or len(x) < 2 or np.any(np.diff(x) <= 0):
                raise ValueError("a spline path needs increasing positions (m,) and waypoints (m, k), m >= 2")
            self.ss_waypoints, self._q_waypoints = x, y
            dx = np.diff(x)[:, None]
            s = not_a_knot_slopes(x, y)
            slope = np.diff(y, axis=0) / dx
            t = (s[:-1] + s[1:] - 2.0 * slope) / dx
            c3 = t / dx  # the coefficients of u³, u², u, 1 (as CubicHermiteSpline forms them)
            c2 = (slope - s[:-1]) / dx - t
            self._coeffs = (
                (c3, c2, s[:-1], y[:-1]),
                (3.0 * c3, 2.0 * c2, s[:-1]),
                (6.0 * c3, 2.0 * c2),
            )

        def __call__(self, path_positions, order=0):
            if order not in (0, 1, 2):
                raise ValueError(f"Invalid order {order}")
            p = np.asarray(path_positions, dtype=float)
            flat = p.reshape(-1)
            x = self.ss_waypoints
            i = np.clip(np.searchsorted(x, flat, side="right") - 1, 0, len(x) - 2)
            u = (flat - x[i])[:, None]
            coeffs = self._coeffs[order]
            res = coeffs[-1][i].copy()
            z = np.ones_like(u)
            for c in coeffs[-2::-1]:
                z = z * u
                res += c[i] * z
            return res.reshape(p.shape + (self.dof,))

        @property
        def dof(self):
            return self._q_waypoints.shape[1]

        @property
        def path_interval(self):
            return np.array([self.ss_waypoints[0], self.ss_waypoints[-1]])

        @property
        def waypoints(self):
            return self.ss_waypoints, self._q_waypoints

    return CubicSplinePath


@functools.lru_cache(maxsize=64)
def _limit_constraints(dof: int, speed: float, accel: float) -> tuple:
    """toppra's joint velocity and acceleration constraints ``|v| <= speed``, ``|a| <= accel`` for
    ``dof`` joints. They hold no state of a path, so one pair serves every path of a robot: building
    them formats every joint's limits into a description string (about half of a warm TOPP-RA call
    for 16 actuators)."""
    ta = _import_toppra()
    vel = ta.constraint.JointVelocityConstraint(np.tile([-speed, speed], (dof, 1)))
    acc = ta.constraint.JointAccelerationConstraint(np.tile([-accel, accel], (dof, 1)))
    return vel, acc


def _toppra_times(L: np.ndarray, speed: float, accel: float, path_class=None) -> np.ndarray | None:
    """TOPP-RA's times of the waypoints L (m, k) (None where it finds none); ``path_class`` (a
    toppra geometric path class, e.g. ``toppra.SplineInterpolator``) replaces the numpy spline."""
    ta = _import_toppra()
    seg = np.linalg.norm(np.diff(L, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-12])
    Lk = L[keep]
    if len(Lk) < 2:
        return None
    ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Lk, axis=0), axis=1))])
    path = _spline_path(ss, Lk) if path_class is None else path_class(ss, Lk)
    inst = ta.algorithm.TOPPRA(list(_limit_constraints(L.shape[1], speed, accel)), path, gridpoints=ss,
                               parametrizer="ParametrizeConstAccel", solver_wrapper="seidel")
    out = inst.compute_parameterization(0.0, 0.0)
    sd = out[1]
    if sd is None or not np.all(np.isfinite(sd)):
        return None
    sd = np.maximum(sd, 0.0)
    ds = np.diff(ss)
    denom = sd[1:] + sd[:-1]
    dt = np.where(denom > 0, 2.0 * ds / np.maximum(denom, 1e-300), math.inf)
    if not np.all(np.isfinite(dt)):
        return None
    tk = np.concatenate([[0.0], np.cumsum(dt)])
    # waypoints dropped as duplicates share the time of the one before them
    return tk[np.cumsum(keep) - 1]


def _trapezoid_times(L: np.ndarray, speed: float, accel: float) -> np.ndarray:
    """Fallback: a rest-to-rest trapezoid in σ = cumulative largest actuator change (|dl_i/dσ| ≤ 1)."""
    sigma = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(L, axis=0)).max(axis=1))])
    total = sigma[-1]
    ramp = speed * speed / accel  # distance to speed up and slow down
    if total >= ramp:
        t_c = (total - ramp) / speed
        t_acc = speed / accel

        def time_at(x):
            if x <= ramp / 2:
                return math.sqrt(2 * x / accel)
            if x <= total - ramp / 2:
                return t_acc + (x - ramp / 2) / speed
            return 2 * t_acc + t_c - math.sqrt(max(0.0, 2 * (total - x) / accel))
    else:
        peak = math.sqrt(total * accel)

        def time_at(x):
            if x <= total / 2:
                return math.sqrt(2 * x / accel)
            return 2 * peak / accel - math.sqrt(max(0.0, 2 * (total - x) / accel))

    return np.array([time_at(x) for x in sigma])


def time_parameterize(robot: Robot, s: np.ndarray, kappa: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Times (m,) [s] of the waypoints (m, n) so actuator speed and acceleration stay within limits."""
    m = len(s)
    if m < 2:
        return np.zeros(m)
    if robot.actuators is None:
        # virtual actuators: three at 0, 120 and 240 degrees on each section's tube radius. A proxy
        # of [s, s·κ] did not depend on φ: a swing about the axis at constant bend took no time
        radii, angles = np.maximum(robot.radii, 1e-3), np.radians([0.0, 120.0, 240.0])  # (a radius of 0: 1 mm)
        L = np.concatenate([actuator_lengths_from_sections(s[:, i], kappa[:, i], phi[:, i], radii[i], angles)
                            for i in range(robot.n)], axis=1)
        speed, accel = FALLBACK_SPEED, 10.0 * FALLBACK_SPEED
    else:
        L = actuator_paths(robot, s, kappa, phi)
        speed, accel = robot.actuators.speed, robot.actuators.acceleration
    t = None
    try:
        t = _toppra_times(L, speed, accel)
    except (ValueError, RuntimeError, np.linalg.LinAlgError):  # degenerate splines; the fallback is valid
        t = None
    if t is None:
        t = _trapezoid_times(L, speed, accel)
    vmax, amax = finite_rates(L, t)
    stretch = max(1.0, vmax / speed, math.sqrt(amax / accel) if accel > 0 else 1.0)
    if stretch > 1.0 + RATE_SLACK:
        t = t * stretch * (1.0 + RATE_SLACK)
    return t
