"""Trajectories as the planner writes them (ARCHITECTURE.md §5) and their sampling at a control rate.

:func:`sample_setpoints` is the one sampler: the executor streams what it returns, and the
service's ``GET /v1/plans/{id}/setpoints`` serves the same setpoints.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .model import OctArmModel


@dataclass(frozen=True)
class Trajectory:
    """Time-parameterized postures.

    t : ndarray, shape (K,) — strictly increasing times [s]
    sections : ndarray, shape (K, n, 3) — (s, kappa, phi) per section per waypoint
    """

    t: np.ndarray
    sections: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def trajectory_from_waypoints(waypoints: Sequence[Mapping], where: str = "trajectory") -> Trajectory:
    """Parse a list of ``{t, sections: [{s, kappa, phi}, ...], ...}``; ValueError names the field."""
    if not isinstance(waypoints, Sequence) or isinstance(waypoints, str) or len(waypoints) == 0:
        raise ValueError(f"{where}: expected a non-empty list of waypoints")
    times, postures = [], []
    for k, wp in enumerate(waypoints):
        at = f"{where}[{k}]"
        if not isinstance(wp, Mapping):
            raise ValueError(f"{at}: expected a mapping, got {type(wp).__name__}")
        if "t" not in wp or "sections" not in wp:
            raise ValueError(f"{at}: expected fields 't' and 'sections'")
        times.append(_number(wp["t"], f"{at}.t"))
        secs = wp["sections"]
        if not isinstance(secs, Sequence) or not secs:
            raise ValueError(f"{at}.sections: expected a non-empty list")
        row = []
        for i, sec in enumerate(secs):
            if not isinstance(sec, Mapping):
                raise ValueError(f"{at}.sections[{i}]: expected {{s, kappa, phi}}, got {sec!r}")
            row.append([_number(sec.get(key), f"{at}.sections[{i}].{key}") for key in ("s", "kappa", "phi")])
        if postures and len(row) != len(postures[0]):
            raise ValueError(f"{at}.sections: expected {len(postures[0])} sections, got {len(row)}")
        postures.append(row)
    t = np.array(times)
    if np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0))
        raise ValueError(f"{where}[{k + 1}].t: times must strictly increase, got {t[k]} then {t[k + 1]}")
    return Trajectory(t, np.array(postures))


def trajectory_from_plan(plan: Mapping, where: str = "plan") -> Trajectory:
    """The trajectory of a planner result (ARCHITECTURE.md §5)."""
    if not isinstance(plan, Mapping):
        raise ValueError(f"{where}: expected a JSON object, got {type(plan).__name__}")
    if plan.get("status", "SUCCESS") != "SUCCESS":
        raise ValueError(f"{where}: status {plan.get('status')!r}: only a SUCCESS plan has a trajectory to execute")
    if "trajectory" not in plan:
        raise ValueError(f"{where}: missing field 'trajectory'")
    return trajectory_from_waypoints(plan["trajectory"], f"{where}: trajectory")


def sample_lengths(t_wp: np.ndarray, lengths_wp: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample waypoint actuator lengths at ``rate_hz``, linearly interpolated.

    t_wp : shape (K,); lengths_wp : shape (K, n, m)

    Returns times, shape (S,) from ``t_wp[0]`` in steps of 1/rate_hz, the last clipped onto
    ``t_wp[-1]``; and lengths, shape (S, n, m).
    """
    period = 1.0 / rate_hz
    count = int(math.ceil((t_wp[-1] - t_wp[0]) / period - 1e-9)) + 1
    times = np.minimum(t_wp[0] + period * np.arange(count), t_wp[-1])
    flat = lengths_wp.reshape(len(t_wp), -1)
    samples = np.column_stack([np.interp(times, t_wp, flat[:, c]) for c in range(flat.shape[1])])
    return times, samples.reshape((count, *lengths_wp.shape[1:]))


@dataclass(frozen=True)
class Setpoints:
    """A trajectory sampled at a control rate: what the executor sends, one row a period.

    t : ndarray, shape (S,) — sample times [s], from the first waypoint's in steps of 1/rate_hz,
        the last clipped onto the final waypoint
    lengths : ndarray, shape (S, n, m) — actuator lengths [m], linear between waypoints
    pressures : ndarray, shape (S, n, m) — the commanded pressures [kPa] (the model's calibration)
    """

    t: np.ndarray
    lengths: np.ndarray
    pressures: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


def sample_setpoints(model: OctArmModel, trajectory: Trajectory, rate_hz: float) -> Setpoints:
    """The setpoints of ``trajectory`` at ``rate_hz``: waypoint actuator lengths interpolated linearly."""
    t, lengths = sample_lengths(trajectory.t, model.lengths_from_sections(trajectory.sections), rate_hz)
    return Setpoints(t, lengths, model.pressures_from_lengths(lengths))
