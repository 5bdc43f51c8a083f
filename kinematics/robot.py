"""The geometry of a trunk as the rest of trunkplan sees it: section limits, tube radii,
dead lengths and the actuator layout. Plain data; files are parsed in :mod:`planner`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .section import SectionLimits


@dataclass(frozen=True)
class SectionSpec:
    """One section of a robot.

    name : str
    s_min, s_max : float — arc-length limits of the bending part [m]
    kappa_max : float — curvature limit [1/m]
    radius : float — tube radius for collision [m]
    dead_length : float — straight piece after the bending part [m]
    """

    name: str
    s_min: float
    s_max: float
    kappa_max: float
    radius: float
    dead_length: float = 0.0

    @property
    def limits(self) -> SectionLimits:
        return SectionLimits(self.s_min, self.s_max, self.kappa_max)

    @property
    def extensible(self) -> bool:
        return self.s_max > self.s_min


@dataclass(frozen=True)
class ActuatorSpec:
    """Bending actuators, the same layout on every section.

    angles_deg : tuple of float — actuator group angles σ_i around each section [deg]
    ring_radius : tuple of float, one per section — radius of the actuator ring [m]
    pressure_kpa : (low, high) — commandable pressure range [kPa]
    speed : float — max actuator length rate [m/s]
    acceleration : float — max actuator length acceleration [m/s²]
    calibration : mapping, optional — raw pressure calibration, interpreted by :mod:`hardware`
    """

    angles_deg: tuple[float, ...]
    ring_radius: tuple[float, ...]
    pressure_kpa: tuple[float, float]
    speed: float
    acceleration: float
    calibration: Mapping | None = None

    @property
    def angles(self) -> np.ndarray:
        """Actuator angles [rad], shape (m,)."""
        return np.radians(np.asarray(self.angles_deg, dtype=float))


@dataclass(frozen=True)
class Robot:
    """A multi-section trunk: sections base first, and optionally its actuators."""

    name: str
    sections: tuple[SectionSpec, ...]
    actuators: ActuatorSpec | None = None
    description: str = ""
    extra: Mapping = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.sections:
            raise ValueError("sections: a robot needs at least one section")
        for i, sec in enumerate(self.sections):
            vals = (sec.s_min, sec.s_max, sec.kappa_max, sec.radius, sec.dead_length)
            if not all(math.isfinite(v) for v in vals):
                raise ValueError(f"sections[{i}]: expected finite numbers, got {vals}")
        if self.actuators is not None and len(self.actuators.ring_radius) != len(self.sections):
            raise ValueError(
                f"actuators.ring_radius: expected {len(self.sections)} radii (one a section), "
                f"got {len(self.actuators.ring_radius)}"
            )

    @property
    def n(self) -> int:
        return len(self.sections)

    @property
    def limits(self) -> tuple[SectionLimits, ...]:
        return tuple(sec.limits for sec in self.sections)

    @property
    def dead_lengths(self) -> np.ndarray:
        return np.array([sec.dead_length for sec in self.sections])

    @property
    def radii(self) -> np.ndarray:
        return np.array([sec.radius for sec in self.sections])
