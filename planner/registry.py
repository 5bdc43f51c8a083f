"""OMPL planners by name: a name → constructor registry."""

from __future__ import annotations

from dataclasses import dataclass

DEFAULT_PLANNER = "RRTConnect"


@dataclass(frozen=True)
class PlannerSpec:
    """How to build one planner.

    name : OMPL class name in :mod:`ompl.geometric`
    optimizing : whether it keeps improving the cost until the time limit
    projection : whether it needs a default projection of the state space (KPIECE family)
    threaded : whether OMPL runs part of it in a second thread (PRM family). OMPL's ``solve``
        keeps the GIL, so that thread must never call Python while the main thread waits for
        the roadmap lock: it gets one goal state (more would be added from that thread, with
        Python motion checks) and a C++ objective.
    quiet : OMPL's log is off while it searches: it reports, as an error line naming OMPL's build
        path, a case trunkplan handles (AORRTC's "Zero-length path found" when its path holds goal
        states only: the start is then prepended through a checked motion)
    """

    name: str
    optimizing: bool = False
    projection: bool = False
    threaded: bool = False
    quiet: bool = False

    def create(self, si, space) -> object:
        """A planner on SpaceInformation ``si``; ``space`` is the OMPL state space (for projections)."""
        from ompl import base as ob
        from ompl import geometric as og

        if self.projection:
            # the real-vector part (tip / progress, links, normalized radii) is a good coarse grid
            space.registerDefaultProjection(ob.SubspaceProjectionEvaluator(space, 0))
        return getattr(og, self.name)(si)


PLANNERS: dict[str, PlannerSpec] = {
    spec.name: spec
    for spec in (
        PlannerSpec("RRTConnect"),
        PlannerSpec("RRT"),
        PlannerSpec("RRTstar", optimizing=True),
        PlannerSpec("BITstar", optimizing=True),
        PlannerSpec("AORRTC", optimizing=True, quiet=True),
        PlannerSpec("PRM", threaded=True),
        PlannerSpec("PRMstar", optimizing=True, threaded=True),
        PlannerSpec("KPIECE1", projection=True),
        PlannerSpec("BKPIECE1", projection=True),
        PlannerSpec("LBKPIECE1", projection=True),
    )
}


def planner_spec(name: str | None) -> PlannerSpec:
    """The spec of a planner name (None: the default); ValueError naming the known ones."""
    name = name or DEFAULT_PLANNER
    try:
        return PLANNERS[name]
    except KeyError:
        raise ValueError(f"planner: unknown planner {name!r}; known: {', '.join(PLANNERS)}") from None


def available() -> list[str]:
    """Registered names whose class exists in the installed OMPL."""
    from ompl import geometric as og

    return [n for n in PLANNERS if hasattr(og, n)]
