"""Trajectories of plan documents (ARCHITECTURE.md §5, read by :mod:`trunkplan.formats`) and their sampling.

:func:`sample_setpoints` is the one sampler: the executor streams what it returns, and the
service's ``GET /v1/plans/{id}/setpoints`` serves the same setpoints.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from trunkplan.formats import PlanResult, plan_from_dict, waypoints_from_list

if TYPE_CHECKING:
    from .model import OctArmModel


@dataclass(frozen=True)
class Trajectory:
    """Time-parameterized postures.

    t : ndarray, shape (K,) — non-decreasing times [s]
    sections : ndarray, shape (K, n, 3) — (s, kappa, phi) per section per waypoint
    robot_hash : str or None — the robot the trajectory was planned for (from a plan document);
        the executor refuses it on a controller whose robot has another hash
    robot_name : str — for messages
    """

    t: np.ndarray
    sections: np.ndarray
    robot_hash: str | None = None
    robot_name: str = ""

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


def trajectory_from_waypoints(waypoints: Sequence[Mapping], where: str = "trajectory") -> Trajectory:
    """Parse a list of ``{t, sections: [{s, kappa, phi}, ...], ...}`` under the plan document's rules
    (:func:`trunkplan.formats.waypoints_from_list`); raises InputError naming the field."""
    wps = waypoints_from_list(list(waypoints) if isinstance(waypoints, tuple) else waypoints, where)
    return _arrays(wps)


def _arrays(wps) -> Trajectory:
    t = np.array([w.t for w in wps], dtype=float)
    q = np.array([[[x["s"], x["kappa"], x["phi"]] for x in w.sections] for w in wps], dtype=float)
    return Trajectory(t, q)


def trajectory_from_plan(plan: Mapping | PlanResult, where: str = "plan") -> Trajectory:
    """The trajectory of a plan document (ARCHITECTURE.md §5), read by :func:`trunkplan.formats.plan_from_dict`.

    Raises InputError unless it is a valid SUCCESS plan.
    """
    doc = plan if isinstance(plan, PlanResult) else plan_from_dict(plan, where)
    doc.require_trajectory(where)
    traj = _arrays(doc.trajectory)
    return Trajectory(traj.t, traj.sections, doc.robot_hash, doc.robot.name)


#: Actuator values of one sampled trajectory at most [-]: setpoints x actuators, 9 000 000 is
#: 1 000 000 setpoints of 3 x 3 actuators (1000 s at 1000 Hz), ~0.15 GB of lengths and pressures.
#: A plan's duration has no bound of its own (a robot's speed limit may be tiny) and a robot may
#: have many more actuators, and sampling must not take the service's memory.
MAX_SETPOINT_VALUES = 9_000_000

#: Setpoints of one trajectory at most for OctArm's 3 x 3 actuators [-]
MAX_SETPOINTS = MAX_SETPOINT_VALUES // 9


class TooManySetpoints(ValueError):
    """The trajectory sampled at the rate would hold more than :data:`MAX_SETPOINT_VALUES` actuator values."""


def max_setpoints(actuators: int) -> int:
    """Setpoints of one trajectory at most for a robot of ``actuators`` actuators (all sections)."""
    return MAX_SETPOINT_VALUES // max(int(actuators), 1)


def setpoint_count(t_wp: np.ndarray, rate_hz: float, actuators: int = 9) -> int:
    """How many setpoints :func:`sample_lengths` makes of waypoint times ``t_wp`` at ``rate_hz``;
    :class:`TooManySetpoints` over :func:`max_setpoints` of ``actuators``."""
    duration = float(t_wp[-1] - t_wp[0])
    count = int(math.ceil(duration / (1.0 / rate_hz) - 1e-9)) + 1  # exactly the sampler's (the bound is on it)
    limit = max_setpoints(actuators)
    if count > limit:
        raise TooManySetpoints(f"rate_hz: the trajectory lasts {duration:.6g} s, {count} setpoints at {rate_hz:g} Hz, "
                               f"over the limit of {limit} for {actuators} actuators; lower the rate")
    return count


def sample_lengths(t_wp: np.ndarray, lengths_wp: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample waypoint actuator lengths at ``rate_hz``, linearly interpolated.

    t_wp : shape (K,); lengths_wp : shape (K, n, m)

    Returns times, shape (S,) from ``t_wp[0]`` in steps of 1/rate_hz, the last clipped onto
    ``t_wp[-1]``; and lengths, shape (S, n, m).
    """
    count = _count(t_wp, lengths_wp, rate_hz)  # the bound, before anything is allocated
    return _sample(t_wp, lengths_wp, rate_hz, 0, count)


def _count(t_wp: np.ndarray, lengths_wp: np.ndarray, rate_hz: float) -> int:
    return setpoint_count(t_wp, rate_hz, int(np.prod(lengths_wp.shape[1:])))


def _sample(t_wp, lengths_wp, rate_hz, start, stop) -> tuple[np.ndarray, np.ndarray]:
    """Setpoints ``start`` to ``stop`` (exclusive) of the ``count`` of :func:`sample_lengths`."""
    times = np.minimum(t_wp[0] + (1.0 / rate_hz) * np.arange(start, stop), t_wp[-1])
    flat = lengths_wp.reshape(len(t_wp), -1)
    samples = np.column_stack([np.interp(times, t_wp, flat[:, c]) for c in range(flat.shape[1])])
    return times, samples.reshape((stop - start, *lengths_wp.shape[1:]))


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


def iter_setpoints(model: OctArmModel, trajectory: Trajectory, rate_hz: float,
                   block_values: int = 1 << 18) -> tuple[int, Iterator[Setpoints]]:
    """The setpoints of :func:`sample_setpoints`, in blocks of about ``block_values`` actuator
    values (2 MiB of lengths): their count, and an iterator of the blocks. Only one block is held at
    a time (the service streams a plan's setpoints this way); :class:`TooManySetpoints` is raised
    here, before anything is sampled."""
    t_wp, lengths_wp = trajectory.t, model.lengths_from_sections(trajectory.sections)
    count = _count(t_wp, lengths_wp, rate_hz)
    chunk = max(1, block_values // int(np.prod(lengths_wp.shape[1:])))

    def blocks() -> Iterator[Setpoints]:
        for start in range(0, count, chunk):
            t, lengths = _sample(t_wp, lengths_wp, rate_hz, start, min(start + chunk, count))
            yield Setpoints(t, lengths, model.pressures_from_lengths(lengths))

    return count, blocks()
