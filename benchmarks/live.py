"""Live self-motion around a moving obstacle: replanning rate, reaction latency, clearance and tip error.

A sphere crosses the trunk (the shipped live queries of fig1-hold-tip and duo-reach) at 0.1, 0.2
and 0.3 m/s while the trunk holds its tip, in real time against the embedded simulated
controller (loopback TCP). Side by side in the same process, the naive baseline: when the
current posture is less than 5 cm from the obstacle, stop the trunk, plan a new posture for the
same tip from scratch with the normal planner (``posture`` mode, clearance objective), then move
there. Clearance and tip error are recomputed from each run's log (measured postures, true
obstacle positions at 25 Hz).
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np

from .common import Report, parser

SCENES = (("fig1-hold-tip", "live-ball-crossing"), ("duo-reach", "live-ball-crossing"))
SPEEDS = (0.1, 0.2, 0.3)
#: The baseline replans once the measured posture is closer than this to an obstacle [m].
NAIVE_TRIGGER = 0.05
#: The baseline's planning time limit [s].
NAIVE_TIME = 0.5


def _naive_planner(scene, query):
    """The baseline: a :class:`LivePlanner` whose replan stops the trunk and plans from scratch."""
    from trunkplan.kinematics import Section
    from trunkplan.planner.live import LivePlanner, Replan
    from trunkplan.planner.plan import plan
    from trunkplan.planner.scene import Query, TipGoal

    class Naive(LivePlanner):
        stop_trunk = None

        def _replan(self, measured):
            secs = tuple(Section(*map(float, r)) for r in measured)
            res = self.checker.check(secs)
            if res.valid and res.min_clearance >= NAIVE_TRIGGER:
                return Replan("stay", None, res.min_clearance, "clear")
            if self.stop_trunk is not None:
                self.stop_trunk()
            moved = dataclasses.replace(self.scene, obstacles=self.checker.obstacles, queries=())
            q = Query("naive", "posture", TipGoal(tuple(map(float, self.tip0)), self.tolerance), links=self.query.links,
                      start=secs, time_limit=NAIVE_TIME, seed=0)
            r = plan(moved, q, checker=self.checker, objective="clearance")
            if str(r.status) != "SUCCESS" or not r.trajectory:
                return Replan("hold", None, res.min_clearance, f"no new posture: {r.status}")
            end = r.trajectory[-1].sections
            target = np.array([[x["s"], x["kappa"], x["phi"]] for x in end])
            return Replan("move", np.stack([np.asarray(measured, dtype=float), target]), res.min_clearance,
                          "moving to a new posture")

    return Naive(scene, query)


def run_one(scene, query, speed: float, method: str) -> dict:
    from trunkplan.hardware.controller import controller_from_url
    from trunkplan.hardware.sim import SimulatorThread
    from trunkplan.hardware.tolerances import REALTIME_PRIORITY
    from trunkplan.planner.live import scripts_of
    from trunkplan.service.live import LiveSession

    limit = max(sc.duration for sc in scripts_of(scene, query, speed)) + 4.0
    start = [[s.s, s.kappa, s.phi] for s in query.start]
    with SimulatorThread(scene.robot, start, realtime_priority=REALTIME_PRIORITY) as sim, \
            controller_from_url(sim.url, scene.robot) as ctl:
        planner = _naive_planner(scene, query) if method == "naive" else None
        session = LiveSession(scene, query, ctl, speed=speed, time_limit=limit, planner=planner)
        return session.run()


def main(argv=None) -> int:
    args = parser("live", __doc__.splitlines()[0]).parse_args(argv)
    from trunkplan import locations
    from trunkplan.planner.scene import load_scene

    cases = [(s, q, v) for s, q in SCENES for v in SPEEDS]
    if args.quick:
        cases = [(SCENES[0][0], SCENES[0][1], 0.3)]
    report = Report("live", meta={"speeds_m_per_s": list(SPEEDS), "quick": args.quick,
                                  "naive_trigger_m": NAIVE_TRIGGER, "naive_time_limit_s": NAIVE_TIME})
    live_rows = []
    details = {}
    if True:  # no progress bar: its normal-priority thread would take the GIL from the real-time ones
        for name, qname, speed in cases:
            scene = load_scene(locations.scene_file(name))
            query = scene.query(qname)
            for method in ("live", "naive"):
                t0 = time.perf_counter()
                doc = run_one(scene, query, speed, method)
                row = {"case": f"{name}:{qname}", "method": method, "speed": speed, "status": doc["status"],
                       "replans": doc["replans"], "replan_hz": doc["replan_rate_hz"],
                       "latency_p50_ms": _ms(doc["reaction_latency_p50"]),
                       "latency_p99_ms": _ms(doc["reaction_latency_p99"]),
                       "min_clearance_mm": _ms(doc["min_clearance"]), "max_tip_error_mm": _ms(doc["max_tip_error"]),
                       "tolerance_mm": _ms(doc["tolerance"]), "holds": doc["holds"],
                       "log_hz": doc["log_rate_hz"], "wall_s": time.perf_counter() - t0}
                details[f"{name}:{qname}:{method}:{speed}"] = doc["detail"]
                print(f"{name} {method} {speed} m/s: {doc['status']}: {doc['detail']}", file=sys.stderr)
                report.row(**row)
                if method == "live":
                    live_rows.append(row)
    report.meta["details"] = details
    rate = min(r["replan_hz"] for r in live_rows)
    p99 = max(r["latency_p99_ms"] or float("inf") for r in live_rows)
    clear = min(r["min_clearance_mm"] if r["min_clearance_mm"] is not None else float("inf") for r in live_rows)
    tip_ok = [r["max_tip_error_mm"] <= r["tolerance_mm"] for r in live_rows]
    naive = [r for r in report.rows if r["method"] == "naive"]  # the baseline, the same cases in the same run
    b_rate = min(r["replan_hz"] for r in naive)
    b_p99 = max(r["latency_p99_ms"] or float("inf") for r in naive)
    b_clear = min(r["min_clearance_mm"] if r["min_clearance_mm"] is not None else float("inf") for r in naive)
    report.target("replanning rate (slowest run)", ">= 20 Hz", rate, rate >= 20, baseline=b_rate)
    report.target("reaction latency p99 (worst run)", "<= 50 ms", p99, p99 <= 50, baseline=b_p99)
    report.target("min clearance (all runs)", ">= 0 mm", clear, clear >= 0, baseline=b_clear)
    report.target("tip error within tolerance (runs)", f"{len(tip_ok)} of {len(tip_ok)}", float(sum(tip_ok)),
                  all(tip_ok))
    report.emit(args)
    return 0


def _ms(v):
    return None if v is None else float(v) * 1e3
