"""The planning result is the plan document of :mod:`trunkplan.formats.plan` (ARCHITECTURE.md §5).

Re-exported here for the planner's modules; every reader and writer of the document is there.
"""

from trunkplan.formats.plan import METRICS, PlanResult, SceneRef, Waypoint, redundancy_dict
from trunkplan.formats.status import PlanStatus

__all__ = ["METRICS", "PlanResult", "PlanStatus", "SceneRef", "Waypoint", "redundancy_dict"]
