"""The pydantic schema of robot files (:mod:`.robot` reads and writes them; this module is imported
when a robot mapping is validated)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from .common import MAX_CURVATURE, MAX_LENGTH
from .robot import (
    MAX_ACCELERATION,
    MAX_ACTUATORS,
    MAX_PRESSURE_KPA,
    MAX_SECTIONS,
    MAX_SPEED,
    MIN_ACCELERATION,
    MIN_SPEED,
    NAME,
)
from .schema import Curvature, Length, Name, PositiveLength, Strict, Text

Pressure = Annotated[float, Field(strict=True, ge=-MAX_PRESSURE_KPA, le=MAX_PRESSURE_KPA, allow_inf_nan=False)]
Gain = Annotated[float, Field(strict=True, ge=-1e9, le=1e9, allow_inf_nan=False)]



class SectionFile(Strict):
    name: Name | None = None
    length: tuple[Length, Length] = Field(description=f"arc-length limits s_min, s_max [m] (<= {MAX_LENGTH:g})")
    max_curvature: Curvature = Field(description=f"[1/m] (<= {MAX_CURVATURE:g})")
    radius: PositiveLength
    dead_length: Length = 0.0

    @model_validator(mode="after")
    def _consistent(self) -> SectionFile:
        lo, hi = self.length
        if lo > hi:
            raise ValueError(f"length: expected s_min <= s_max, got [{lo}, {hi}]")
        if hi <= 0:
            raise ValueError("length: s_max must be > 0")
        if self.radius * self.max_curvature >= 1.0:
            # a tube thicker than its bend radius folds into itself: no physical trunk does that
            raise ValueError(
                f"radius * max_curvature = {self.radius * self.max_curvature:.3g}: the tube radius must be "
                "smaller than the tightest bend radius 1/max_curvature"
            )
        return self


#: a number, one number a section, or one list of m numbers a section
PerActuator = Gain | list[Gain] | list[list[Gain]]


class CalibrationFile(Strict):
    """``p = offset_kpa + gain_kpa_per_m · l`` per actuator [kPa] (hardware's pressure model)."""

    model: Literal["affine"] = "affine"
    gain_kpa_per_m: PerActuator
    offset_kpa: PerActuator


class ActuatorsFile(Strict):
    angles_deg: list[Annotated[float, Field(strict=True, ge=-360, le=360, allow_inf_nan=False)]] = Field(
        min_length=3, max_length=MAX_ACTUATORS)
    ring_radius: list[PositiveLength] | PositiveLength
    pressure_kpa: tuple[Pressure, Pressure]
    speed: Annotated[float, Field(strict=True, ge=MIN_SPEED, le=MAX_SPEED, allow_inf_nan=False)]
    acceleration: Annotated[float, Field(strict=True, ge=MIN_ACCELERATION, le=MAX_ACCELERATION, allow_inf_nan=False)]
    calibration: CalibrationFile | None = None

    @field_validator("pressure_kpa")
    @classmethod
    def _ordered(cls, v: tuple[float, float]) -> tuple[float, float]:
        if v[0] >= v[1]:
            raise ValueError(f"expected [low, high] with low < high, got {list(v)}")
        return v


class RobotFile(Strict):
    format: Literal["trunkplan-robot/1"]
    name: Name
    description: Text = ""
    assumptions: list[Text] | Text | None = None
    sections: list[SectionFile] = Field(min_length=1, max_length=MAX_SECTIONS)
    actuators: ActuatorsFile | None = None

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not NAME.match(v):
            raise ValueError(f"expected letters, digits, '-', '_' or '.', got {v!r}")
        return v
