"""OctArm model: section postures -> bending actuator lengths -> commanded pressures.

The length mapping is kinematics' (``l_i = s (1 − κ d cos(σ_i − φ))``, ARCHITECTURE.md §3). Pressures
come from a per-actuator affine calibration ``p = offset + gain · l`` saturated to the robot's
``pressure_kpa`` range. A robot file may give the calibration (``actuators.calibration``, see
:func:`calibration_from_mapping`); without one the default below is used.

Default calibration (an ASSUMPTION, not a measurement): each section's full actuator length
range ``[s_min (1 − κ_max d), s_max (1 + κ_max d)]`` maps linearly onto the full pressure range,
zero pressure at the shortest length. Real OctArm extensors are nonlinear and hysteretic;
measure and put a calibration in the robot file before driving hardware.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from trunkplan.kinematics import (
    Robot,
    actuator_lengths_from_sections,
    sections_from_actuator_lengths,
    within_limits_many,
)

from .errors import LimitViolation
from .tolerances import LENGTH_SLACK, PRESSURE_SLACK, SPEED_REL


@dataclass(frozen=True)
class Calibration:
    """Affine pressure calibration, one (gain, offset) per actuator.

    gain : ndarray, shape (n, m) — [kPa/m]
    offset : ndarray, shape (n, m) — [kPa]
    assumed : bool — True for the default, which is not measured
    """

    gain: np.ndarray
    offset: np.ndarray
    assumed: bool = False


def _per_actuator(value, n: int, m: int, name: str) -> np.ndarray:
    """A number, one a section, or one an actuator -> shape (n, m)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"actuators.calibration.{name}: expected numbers, got {value!r}") from exc
    if arr.ndim == 1 and arr.shape == (n,):
        arr = arr[:, None]
    try:
        arr = np.broadcast_to(arr, (n, m)).copy()
    except ValueError as exc:
        raise ValueError(
            f"actuators.calibration.{name}: expected a number, {n} numbers (one a section) or "
            f"{n} lists of {m} (one an actuator), got shape {arr.shape}"
        ) from exc
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"actuators.calibration.{name}: expected finite numbers, got {arr.tolist()}")
    return arr


def calibration_from_mapping(mapping: Mapping, n: int, m: int) -> Calibration:
    """Parse ``actuators.calibration`` of a robot file.

    ``{model: affine, gain_kpa_per_m: G, offset_kpa: O}`` where G and O are a number, one
    number a section, or one list of m numbers a section. ``p = O + G · l`` [kPa].
    """
    if not isinstance(mapping, Mapping):
        raise ValueError(f"actuators.calibration: expected a mapping, got {type(mapping).__name__}")
    model = mapping.get("model", "affine")
    if model != "affine":
        raise ValueError(f"actuators.calibration.model: only 'affine' is supported, got {model!r}")
    unknown = set(mapping) - {"model", "gain_kpa_per_m", "offset_kpa"}
    if unknown:
        raise ValueError(f"actuators.calibration: unknown fields {sorted(unknown)}")
    for key in ("gain_kpa_per_m", "offset_kpa"):
        if key not in mapping:
            raise ValueError(f"actuators.calibration.{key}: missing")
    gain = _per_actuator(mapping["gain_kpa_per_m"], n, m, "gain_kpa_per_m")
    if np.any(gain <= 0):
        raise ValueError("actuators.calibration.gain_kpa_per_m: expected positive gains (pressure extends)")
    return Calibration(gain, _per_actuator(mapping["offset_kpa"], n, m, "offset_kpa"))


class OctArmModel:
    """Actuator and pressure model of a robot with an ``actuators`` description.

    robot : kinematics.Robot — must have ``actuators``
    """

    def __init__(self, robot: Robot) -> None:
        if robot.actuators is None:
            raise ValueError(f"robot {robot.name!r}: no 'actuators' section; hardware needs one")
        act = robot.actuators
        self.robot = robot
        self.angles = act.angles
        self.ring_radius = np.asarray(act.ring_radius, dtype=float)
        self.n, self.m = robot.n, self.angles.size
        lo, hi = (float(v) for v in act.pressure_kpa)
        if not lo < hi:
            raise ValueError(f"actuators.pressure_kpa: expected [low, high] with low < high, got {[lo, hi]}")
        self.pressure_range = (lo, hi)
        self.speed = float(act.speed)
        s_min = np.array([sec.s_min for sec in robot.sections])
        s_max = np.array([sec.s_max for sec in robot.sections])
        kd = np.array([sec.kappa_max for sec in robot.sections]) * self.ring_radius
        if np.any(kd >= 1):
            raise ValueError("actuators.ring_radius: kappa_max * ring_radius >= 1 gives non-positive actuator lengths")
        # Per-section actuator length range over every in-limit posture; shape (n, 1) to broadcast on m.
        self.length_min = (s_min * (1 - kd))[:, None]
        self.length_max = (s_max * (1 + kd))[:, None]
        if act.calibration is not None:
            self.calibration = calibration_from_mapping(act.calibration, self.n, self.m)
        else:
            gain = (hi - lo) / (self.length_max - self.length_min)
            gain = np.broadcast_to(gain, (self.n, self.m)).copy()
            self.calibration = Calibration(gain, lo - gain * self.length_min, assumed=True)

    # --- mappings -----------------------------------------------------------------------------
    def lengths_from_sections(self, sections) -> np.ndarray:
        """Actuator lengths of postures.

        sections : array-like, shape (..., n, 3) — (s, kappa, phi) per section [m, 1/m, rad]

        Returns ndarray, shape (..., n, m) [m].
        """
        q = np.asarray(sections, dtype=float)
        if q.shape[-2:] != (self.n, 3):
            raise ValueError(f"sections: expected shape (..., {self.n}, 3), got {q.shape}")
        return np.stack(
            [
                actuator_lengths_from_sections(*np.moveaxis(q[..., i, :], -1, 0), self.ring_radius[i], self.angles)
                for i in range(self.n)
            ],
            axis=-2,
        )

    def sections_from_lengths(self, lengths, phi_hint=None) -> np.ndarray:
        """Postures from actuator lengths (exact inverse), shape (..., n, 3).

        phi_hint : array-like, shape (n,), optional — φ reported for straight sections
        """
        L = np.asarray(lengths, dtype=float)
        hints = np.zeros(self.n) if phi_hint is None else np.asarray(phi_hint, dtype=float)
        cols = [sections_from_actuator_lengths(L[..., i, :], self.ring_radius[i], self.angles, hints[i])
                for i in range(self.n)]
        return np.stack([np.stack(c, axis=-1) for c in cols], axis=-2)

    def pressures_from_lengths(self, lengths, *, saturate: bool = False) -> np.ndarray:
        """Pressures for actuator lengths [kPa], shape (..., n, m).

        Not saturated by default: the adapter refuses an out-of-range setpoint rather than send a
        clipped one that would put the trunk somewhere else. ``saturate=True`` clips to the range.
        """
        p = self.calibration.offset + self.calibration.gain * np.asarray(lengths, dtype=float)
        return np.clip(p, *self.pressure_range) if saturate else p

    def lengths_from_pressures(self, pressures) -> np.ndarray:
        """Actuator lengths the calibration predicts for pressures, saturated to the pressure range [m]."""
        p = np.clip(np.asarray(pressures, dtype=float), *self.pressure_range)
        return (p - self.calibration.offset) / self.calibration.gain

    # --- limits -------------------------------------------------------------------------------
    def _actuator_name(self, i: int, j: int) -> str:
        return f"section {i + 1} actuator {j + 1} ({np.degrees(self.angles[j]):g}°)"

    def check_pressures(self, pressures, label: str = "setpoint") -> None:
        """Raise :class:`LimitViolation` naming the first actuator outside the pressure range."""
        p = np.asarray(pressures, dtype=float)
        lo, hi = self.pressure_range
        bad = ~np.isfinite(p) | (p < lo - PRESSURE_SLACK) | (p > hi + PRESSURE_SLACK)
        if np.any(bad):
            *k, i, j = np.argwhere(bad)[0]
            where = f"{label} {k[0]}" if k else label
            raise LimitViolation(
                f"{where}: {self._actuator_name(i, j)}: pressure {p[(*k, i, j)]:.1f} kPa outside [{lo:g}, {hi:g}] kPa"
            )

    def check_lengths(self, lengths, label: str = "setpoint") -> None:
        """Raise :class:`LimitViolation` naming the first actuator outside its length range."""
        L = np.asarray(lengths, dtype=float)
        lo, hi = np.broadcast_to(self.length_min, L.shape), np.broadcast_to(self.length_max, L.shape)
        bad = ~np.isfinite(L) | (lo - LENGTH_SLACK > L) | (hi + LENGTH_SLACK < L)
        if np.any(bad):
            idx = tuple(np.argwhere(bad)[0])
            *k, i, j = idx
            where = f"{label} {k[0]}" if k else label
            raise LimitViolation(
                f"{where}: {self._actuator_name(i, j)}: length {L[idx]:.4f} m outside "
                f"[{lo[idx]:.4f}, {hi[idx]:.4f}] m"
            )

    def check_sections(self, sections, label: str = "waypoint") -> None:
        """Raise :class:`LimitViolation` naming the first section outside its (s, kappa) limits.

        The limits and their slack are kinematics' (:func:`trunkplan.kinematics.within_limits_many`),
        the same as the planner's.
        """
        q = np.asarray(sections, dtype=float).reshape(-1, self.n, 3)
        ok = within_limits_many(self.robot, q[..., 0], q[..., 1])
        if ok.all():
            return
        k, i = (int(v) for v in np.argwhere(~ok)[0])
        lim = self.robot.sections[i].limits
        s, kappa = q[k, i, 0], q[k, i, 1]
        if within_limits_many(self.robot, q[k, :, 0], np.zeros(self.n))[i]:  # s is fine: kappa is not
            raise LimitViolation(f"{label} {k}: section {i + 1}: kappa = {kappa:.4f} 1/m outside "
                                 f"[0, {lim.kappa_max:g}] 1/m")
        raise LimitViolation(f"{label} {k}: section {i + 1}: s = {s:.4f} m outside "
                             f"[{lim.s_min:g}, {lim.s_max:g}] m")

    def check_speeds(self, t, lengths, label: str = "waypoint") -> None:
        """Raise :class:`LimitViolation` when an actuator moves faster than ``speed`` between waypoints."""
        t = np.asarray(t, dtype=float)
        L = np.asarray(lengths, dtype=float)
        if t.size < 2:
            return
        rate = np.abs(np.diff(L, axis=0)) / np.diff(t)[:, None, None]
        limit = self.speed * (1 + SPEED_REL) + 1e-9
        bad = rate > limit
        if np.any(bad):
            k, i, j = np.argwhere(bad)[0]
            raise LimitViolation(
                f"{label} {k}->{k + 1} (t={t[k]:.3f}..{t[k + 1]:.3f} s): {self._actuator_name(i, j)}: "
                f"speed {rate[k, i, j]:.3f} m/s above {self.speed:g} m/s"
            )
