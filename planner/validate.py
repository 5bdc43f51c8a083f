"""Validation of a folder of robot and scene files (``trunkplan scenes check``).

Beyond the schema, every stored query is checked for plausibility with the collision model:
a query that expects SUCCESS must start from a valid posture, one that expects
START_STATE_IN_COLLISION must start in contact, one that expects START_STATE_INVALID must start
outside the limits. Running the queries themselves is the planner's job: pass a
``run_query(scene, query) -> mapping`` (the result JSON of ARCHITECTURE.md §5) and its result is
compared with the query's ``expect``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from trunkplan.formats import InputError, load_robot
from trunkplan.kinematics import check_sections

from .scene import Expect, Query, Scene, load_scene

QueryRunner = Callable[[Scene, Query], Mapping]


@dataclass
class QueryReport:
    name: str
    problems: list[str] = field(default_factory=list)
    status: str | None = None  # the planner's status, when queries were run

    @property
    def ok(self) -> bool:
        return not self.problems


@dataclass
class FileReport:
    path: Path
    kind: str  # 'robot' | 'scene'
    problems: list[str] = field(default_factory=list)
    summary: str = ""
    queries: list[QueryReport] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems and all(q.ok for q in self.queries)

    def as_dict(self) -> dict:
        return {"path": str(self.path), "kind": self.kind, "ok": self.ok, "summary": self.summary,
                "problems": self.problems,
                "queries": [{"name": q.name, "ok": q.ok, "status": q.status, "problems": q.problems}
                            for q in self.queries]}


def start_problem(scene: Scene, query: Query, checker) -> str | None:
    """Why a query's start posture contradicts its expected status (None when it fits)."""
    if query.start is None:
        return None
    want = query.expect.status if query.expect is not None else "SUCCESS"
    res = checker.check(query.start)
    if want == "START_STATE_IN_COLLISION":
        touching = res.in_collision or res.self_collision
        return None if touching else "expects START_STATE_IN_COLLISION but the start is free"
    if want == "START_STATE_INVALID":
        return None if not res.within_limits else "expects START_STATE_INVALID but the start is within limits"
    if not res.within_limits:
        return f"start posture is outside the section limits: {check_sections(scene.robot, query.start)}"
    if res.in_collision:
        return f"start posture touches obstacle {res.nearest_obstacle!r} (section {res.section})"
    if res.self_collision:
        return "start posture touches itself"
    return None


def expectation_problems(expect: Expect | None, result: Mapping) -> list[str]:
    """Differences between a planning result (ARCHITECTURE.md §5 JSON) and a query's expectations."""
    if expect is None:
        return []
    out = []
    status = result.get("status")
    if status != expect.status:
        detail = f" ({result.get('detail')})" if result.get("detail") else ""
        out.append(f"status {status}, expected {expect.status}{detail}")
        return out
    metrics = result.get("metrics") or {}
    err = metrics.get("max_tip_error")
    if expect.max_tip_error is not None and (err is None or not err <= expect.max_tip_error):
        out.append(f"max_tip_error {err}, expected <= {expect.max_tip_error}")
    clear = metrics.get("min_clearance")
    if expect.min_clearance is not None and clear is not None and not clear >= expect.min_clearance:
        out.append(f"min_clearance {clear}, expected >= {expect.min_clearance}")
    return out


def direction_problems(query: Query, result: Mapping) -> list[str]:
    """A successful plan of a direction goal must end with its tip tangent within the angle tolerance."""
    d = getattr(query.goal, "direction", None)
    if d is None or result.get("status") != "SUCCESS":
        return []
    err = (result.get("metrics") or {}).get("angle_error")
    if err is None or not err <= query.goal.angle_tolerance:
        return [f"angle_error {err}, expected <= {query.goal.angle_tolerance} (the goal's angle_tolerance)"]
    return []


def check_robot_file(path: Path) -> FileReport:
    rep = FileReport(path, "robot")
    try:
        robot = load_robot(path)
    except InputError as exc:
        rep.problems.append(str(exc))
        return rep
    if robot.name != path.stem:
        rep.problems.append(f"{path}: name: file is named {path.stem!r} but declares robot {robot.name!r}")
    rep.summary = f"robot {robot.name}, {robot.n} sections"
    return rep


def check_scene_file(path: Path, run_query: QueryRunner | None = None) -> FileReport:
    from .collision import TrunkChecker  # fcl is only needed once the schema is fine

    rep = FileReport(path, "scene")
    try:
        scene = load_scene(path)
    except InputError as exc:
        rep.problems.append(str(exc))
        return rep
    clouds = f" ({len(scene.clouds)} point clouds)" if scene.clouds else ""
    rep.summary = f"robot {scene.robot.name}, {scene.obstacle_count} obstacles{clouds}, {len(scene.queries)} queries"
    try:
        checker = TrunkChecker(scene.robot, scene.obstacles)
    except InputError as exc:  # a robot whose tube cannot be built: this file's problem, not the folder's
        rep.problems.append(str(exc.within(path, "robot")))
        return rep
    if checker.buried.any():
        names = [o.name for o, b in zip(scene.obstacles, checker.buried, strict=True) if b]
        rep.problems.append(f"{path}: obstacles: the trunk's base lies inside {', '.join(names)}")
    for q in scene.queries:
        qr = QueryReport(q.name)
        problem = start_problem(scene, q, checker)
        if problem:
            qr.problems.append(problem)
        if run_query is not None and not qr.problems and q.mode != "live":  # live runs with `trunkplan live`
            try:
                result = run_query(scene, q)
            except Exception as exc:  # a planner crash is a failed query, reported, not a traceback
                qr.problems.append(f"planner raised {type(exc).__name__}: {exc}")
            else:
                qr.status = result.get("status")
                qr.problems.extend(expectation_problems(q.expect, result))
                qr.problems.extend(direction_problems(q, result))
        rep.queries.append(qr)
    return rep


def check_folder(folder: str | Path, run_query: QueryRunner | None = None,
                 progress: Callable[[FileReport], None] | None = None) -> list[FileReport]:
    """Validate ``folder/robots/*.yaml`` and ``folder/*.yaml``; run queries when ``run_query`` is given."""
    d = Path(folder)
    reports = []
    for p in sorted((d / "robots").glob("*.yaml")):
        reports.append(check_robot_file(p))
        if progress:
            progress(reports[-1])
    for p in sorted(d.glob("*.yaml")):
        reports.append(check_scene_file(p, run_query))
        if progress:
            progress(reports[-1])
    return reports


def plan_stored_query(path: str, query: str, run_query: str = "trunkplan.planner.plan:run_query") -> dict:
    """Load a scene file and plan one of its queries with ``run_query`` (a Ray task of ``scenes check --ray``).

    Module level and by names, so Ray ships it by reference; a worker caches the scene it loaded last.
    """
    import importlib

    key = (path, Path(path).stat().st_mtime_ns)
    if _LAST.get("key") != key:
        _LAST.update(key=key, scene=load_scene(Path(path)))
    mod, _, name = run_query.partition(":")
    scene = _LAST["scene"]
    return getattr(importlib.import_module(mod), name)(scene, scene.query(query))


_LAST: dict = {}

