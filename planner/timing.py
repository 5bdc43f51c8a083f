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
import logging
import math
import sys
import types

import numpy as np
from trunkplan.kinematics import Robot, actuator_lengths_from_sections

#: Slack on the limits when checking the finite-difference rates of the result [-].
RATE_SLACK = 1e-6

#: Speed of the section arcs [m/s] used when a robot has no actuator description.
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


class _Deferred(types.ModuleType):
    """Stands in for a module while a library that imports it only for plotting is imported;
    the real module is imported on first use of an attribute."""

    def __getattr__(self, attr: str):
        import importlib

        return getattr(importlib.import_module(self.__name__), attr)


@contextlib.contextmanager
def _deferred_matplotlib():
    """toppra imports ``matplotlib.pyplot`` (~0.4 s) only for its plot helpers: import toppra
    with stand-ins so a plan does not pay for it; ``sys.modules`` is restored at once."""
    if "matplotlib" in sys.modules:
        yield
        return
    parent, pyplot = _Deferred("matplotlib"), _Deferred("matplotlib.pyplot")
    parent.pyplot = pyplot
    sys.modules["matplotlib"], sys.modules["matplotlib.pyplot"] = parent, pyplot
    try:
        yield
    finally:
        for name, stand_in in (("matplotlib", parent), ("matplotlib.pyplot", pyplot)):
            if sys.modules.get(name) is stand_in:
                del sys.modules[name]


#: numpy submodules numpy imports on first attribute access, for developers (f2py brings
#: charset_normalizer, testing brings unittest): scipy's vendored array-api-compat reads every
#: attribute of numpy when scipy.interpolate is imported (toppra's import), which imported them.
NUMPY_DEV_MODULES = ("f2py", "testing")


@contextlib.contextmanager
def _deferred_numpy_dev_modules():
    """While toppra (and so scipy) is imported, numpy's developer submodules are stand-ins that
    import the real module on first use; numpy's own attributes are restored at once."""
    placed = {}
    for name in NUMPY_DEV_MODULES:
        if f"numpy.{name}" not in sys.modules and name not in np.__dict__:
            placed[name] = _Deferred(f"numpy.{name}")
            setattr(np, name, placed[name])
    try:
        yield
    finally:
        for name, stand_in in placed.items():
            if np.__dict__.get(name) is stand_in:
                delattr(np, name)  # numpy's lazy __getattr__ serves it again


def _toppra_times(L: np.ndarray, speed: float, accel: float) -> np.ndarray | None:
    with _deferred_matplotlib(), _deferred_numpy_dev_modules():
        import toppra as ta
        import toppra.algorithm as algo
        import toppra.constraint as constraint

    logging.getLogger("toppra").setLevel(logging.ERROR)
    seg = np.linalg.norm(np.diff(L, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-12])
    Lk = L[keep]
    if len(Lk) < 2:
        return None
    ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Lk, axis=0), axis=1))])
    path = ta.SplineInterpolator(ss, Lk)
    dof = L.shape[1]
    vel = constraint.JointVelocityConstraint(np.tile([-speed, speed], (dof, 1)))
    acc = constraint.JointAccelerationConstraint(np.tile([-accel, accel], (dof, 1)))
    inst = algo.TOPPRA([vel, acc], path, gridpoints=ss, parametrizer="ParametrizeConstAccel")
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
        L = np.concatenate([s, s * kappa], axis=1) * 1.0  # arc lengths and bending angles·m as a proxy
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
