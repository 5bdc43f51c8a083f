"""Plan statuses (ARCHITECTURE.md §5): one enumeration for the planner, plan documents, ``expect`` and the API."""

from __future__ import annotations

from enum import StrEnum


class PlanStatus(StrEnum):
    """Outcome of a planning request; the names follow MoveIt's error codes where they fit."""

    SUCCESS = "SUCCESS"
    PLANNING_FAILED = "PLANNING_FAILED"
    TIMED_OUT = "TIMED_OUT"
    START_STATE_IN_COLLISION = "START_STATE_IN_COLLISION"
    START_STATE_INVALID = "START_STATE_INVALID"
    GOAL_IN_COLLISION = "GOAL_IN_COLLISION"
    NO_IK_SOLUTION = "NO_IK_SOLUTION"
    INVALID_GOAL = "INVALID_GOAL"
