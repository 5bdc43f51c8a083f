"""Constant-curvature kinematics of multi-section continuum trunks (numpy only).

Implements "A Geometrical Approach to Inverse Kinematics for Continuum
Manipulators": single-section inverse (§II), multi-section inverse (§III) and the
endpoint solver that exposes the redundancy (r1, θ1, θ2) (§IV), with batch forms; the bounds of
the redundancy (eq. 4), normalized radii and chord ranges (:mod:`.bounds`) and the limit checks of
postures (:mod:`.limits`) that planners and viewers build on.
"""

from .actuators import (
    actuator_lengths,
    actuator_lengths_from_sections,
    section_from_actuator_lengths,
    sections_from_actuator_lengths,
)
from .batch import (
    BatchSolution,
    chain_redundancies_from_endpoints,
    endpoints_from_redundancies,
    frames_from_sections,
    redundancies_from_endpoints,
    rotations_from_sections,
    sections_from_points,
    solve_chain_many,
    solve_many,
    tips_from_sections,
)
from .bounds import (
    chain_radius_bounds_many,
    chord_bounds,
    normalized_from_radii,
    normalized_from_radii_many,
    r1_bounds_many,
    radii_from_normalized,
    radii_from_normalized_many,
)
from .direction import (
    DirectionSolutions,
    DirectionUnreachable,
    OrientationGoalError,
    check_direction_goal,
    closest_angle,
    solve_direction,
)
from .endpoints import (
    Redundancy,
    chain_endpoints_from_redundancy,
    chain_radius_bounds,
    chain_redundancy_from_endpoints,
    endpoints_from_redundancy,
    links_from_endpoints,
    r1_bounds,
    redundancy_from_endpoints,
)
from .errors import KinematicsError, RedundancyOutOfBounds, UnreachableError
from .limits import LimitArrays, SectionCheck, SectionViolation, check_sections, limit_arrays, within_limits_many
from .robot import ActuatorSpec, Robot, SectionSpec
from .section import Section, SectionLimits, base2tip, rotation_from_section, section_from_point, tip_from_section
from .solve import Solution, as_limits, solve, solve_chain
from .trunk import Forward, forward, sections_from_endpoints

__all__ = [
    "actuator_lengths",
    "actuator_lengths_from_sections",
    "ActuatorSpec",
    "as_limits",
    "base2tip",
    "BatchSolution",
    "chain_endpoints_from_redundancy",
    "chain_radius_bounds",
    "chain_radius_bounds_many",
    "chain_redundancies_from_endpoints",
    "chain_redundancy_from_endpoints",
    "check_sections",
    "chord_bounds",
    "endpoints_from_redundancies",
    "endpoints_from_redundancy",
    "forward",
    "Forward",
    "frames_from_sections",
    "KinematicsError",
    "limit_arrays",
    "LimitArrays",
    "SectionViolation",
    "links_from_endpoints",
    "normalized_from_radii",
    "normalized_from_radii_many",
    "r1_bounds",
    "r1_bounds_many",
    "radii_from_normalized",
    "radii_from_normalized_many",
    "redundancies_from_endpoints",
    "Redundancy",
    "redundancy_from_endpoints",
    "RedundancyOutOfBounds",
    "Robot",
    "rotation_from_section",
    "rotations_from_sections",
    "Section",
    "section_from_actuator_lengths",
    "section_from_point",
    "SectionCheck",
    "SectionLimits",
    "sections_from_actuator_lengths",
    "sections_from_endpoints",
    "sections_from_points",
    "SectionSpec",
    "Solution",
    "solve",
    "solve_chain",
    "solve_chain_many",
    "solve_many",
    "tip_from_section",
    "tips_from_sections",
    "UnreachableError",
    "within_limits_many",
    # tip direction goals (direction.py)
    "check_direction_goal",
    "closest_angle",
    "DirectionSolutions",
    "DirectionUnreachable",
    "OrientationGoalError",
    "solve_direction",
]
