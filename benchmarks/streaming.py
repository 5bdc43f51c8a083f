"""Streaming benchmark: send-interval jitter and setpoint -> feedback latency on loopback.

The simulated controller runs as its own process (``trunkplan controller-sim``, SCHED_FIFO where
allowed, as a controller's loop would be) so the numbers are the adapter's, not GIL contention
with the simulator. At each rate the executor streams a
self-motion; beside it, in the same process against the same controller, a baseline loop that
sends and then ``time.sleep(period)`` (what a first attempt looks like: it drifts by the send
cost every period). Jitter is ``|interval − period|``; drift is the last send's lateness
against its slot on the ideal grid (slots the executor skipped because it woke too late count
as skipped, not as drift). Target: executor p99 jitter <= 2 ms at 100 Hz.

Each rate runs the executor twice: with its defaults (SCHED_FIFO where the OS allows it; the row
says whether it did) and at normal priority.

Usage: ``trunkplan bench streaming [--rates 100,500] [--duration 3] [--json] [--out FILE]``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from trunkplan.benchmarks.common import out_path, seconds, write_results

TARGET_P99_MS_AT_100HZ = 2.0


def _stats(send_times: list[float], latencies: list[float], rate: float, skipped: int = 0) -> dict:
    t = np.asarray(send_times)
    period = 1.0 / rate
    dev = np.abs(np.diff(t) - period) * 1e3
    lat = np.asarray(latencies) * 1e3
    return {
        "rate_hz": rate, "period_ms": period * 1e3, "sends": int(t.size),
        "jitter_p50_ms": float(np.percentile(dev, 50)), "jitter_p99_ms": float(np.percentile(dev, 99)),
        "jitter_max_ms": float(dev.max()),
        # lateness of the last send against its slot on the grid (skipped slots are not lateness)
        "drift_ms": float((t[-1] - t[0] - (t.size - 1 + skipped) * period) * 1e3),
        "skipped": skipped,
        "latency_p50_ms": float(np.percentile(lat, 50)) if lat.size else None,
        "latency_p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
        "latency_max_ms": float(lat.max()) if lat.size else None,
    }


def _baseline(ctl, pressures: np.ndarray, rate: float) -> tuple[list[float], list[float]]:
    """Send, then sleep one period: no deadline grid."""
    mark = len(ctl.latencies)
    sends = []
    for p in pressures:
        ctl.send_setpoint(p)
        sends.append(time.monotonic())
        time.sleep(1.0 / rate)
    time.sleep(0.02)  # let the last feedback arrive
    ctl.hold()
    return sends, list(ctl.latencies)[mark:]


def _spawn(robot_file: Path, start: list) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "trunkplan.cli", "controller-sim", "--robot", str(robot_file),
                             "--port", "0", "--start", json.dumps(start), "--realtime-priority", "10"],
                            stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if "listening on" not in line:
        proc.kill()
        raise RuntimeError("streaming bench: the simulated controller did not start")
    return proc, line.strip().rsplit(" ", 1)[1]


def run(rates: list[float], duration: float, log) -> dict:
    from trunkplan.hardware.controller import controller_from_url
    from trunkplan.hardware.demo import example_robot, robot_document, self_motion
    from trunkplan.hardware.executor import ExecutionConfig, Executor, Status
    from trunkplan.hardware.model import OctArmModel
    from trunkplan.hardware.trajectory import sample_lengths, trajectory_from_waypoints

    robot = example_robot()
    waypoints = self_motion(robot, swing=0.5, duration=duration)  # out and back: every run starts alike
    traj = trajectory_from_waypoints(waypoints)
    model = OctArmModel(robot)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        robot_file = Path(tmp) / "robot.yaml"
        robot_file.write_text(yaml.safe_dump(robot_document(robot)))
        proc, url = _spawn(robot_file, waypoints[0]["sections"])
        try:
            for rate in rates:
                row = {"rate_hz": rate}
                for who, config in (("executor", ExecutionConfig()),
                                    ("executor_normal", ExecutionConfig(realtime_priority=None))):
                    with controller_from_url(url, robot) as ctl:
                        log(f"streaming bench: {who} at {rate:g} Hz for {traj.duration:.1f} s")
                        record = Executor(ctl, config=config).execute(traj, rate)
                        if record.status != Status.SUCCEEDED:
                            raise RuntimeError(f"streaming bench: execution {record.code}: {record.detail}")
                        row[who] = _stats(record.send_times, list(ctl.latencies), rate, record.missed_deadlines)
                        row[who]["realtime"] = record.timing["realtime"]
                with controller_from_url(url, robot) as ctl:
                    log(f"streaming bench: baseline at {rate:g} Hz")
                    _, lengths = sample_lengths(traj.t, model.lengths_from_sections(traj.sections), rate)
                    sends, lat = _baseline(ctl, model.pressures_from_lengths(lengths), rate)
                    base = _stats(sends, lat, rate)
                ours = row["executor"]
                row.update(baseline=base,
                           ratio_jitter_p99=base["jitter_p99_ms"] / max(ours["jitter_p99_ms"], 1e-9),
                           ratio_abs_drift=abs(base["drift_ms"]) / max(abs(ours["drift_ms"]), 1e-9))
                results.append(row)
        finally:
            proc.kill()
            proc.wait(5)
    at100 = next((r["executor"]["jitter_p99_ms"] for r in results if r["rate_hz"] == 100), None)
    normal100 = next((r["executor_normal"]["jitter_p99_ms"] for r in results if r["rate_hz"] == 100), None)
    realtime = all(r["executor"]["realtime"] for r in results)
    return {"benchmark": "streaming", "targets": _targets(results),
            "controller": "trunkplan controller-sim subprocess on loopback",
            "trajectory_duration_s": traj.duration, "results": results,
            "target": {"jitter_p99_ms_at_100hz": TARGET_P99_MS_AT_100HZ,
                       "executor_realtime": realtime,
                       "met": None if at100 is None else at100 <= TARGET_P99_MS_AT_100HZ,
                       "met_at_normal_priority": None if normal100 is None else normal100 <= TARGET_P99_MS_AT_100HZ}}


def _targets(results: list[dict]) -> list[dict]:
    """Goal / measured / the same run's baseline / met, one row a target (the other benchmarks' form)."""
    rows = []
    for r in results:
        rate, ours, normal, base = r["rate_hz"], r["executor"], r["executor_normal"], r["baseline"]
        if rate == 100:
            prio = "SCHED_FIFO" if ours["realtime"] else "SCHED_FIFO refused"
            rows.append({"target": f"p99 send jitter at 100 Hz [ms] ({prio})", "goal": f"<= {TARGET_P99_MS_AT_100HZ}",
                         "measured": ours["jitter_p99_ms"], "baseline": base["jitter_p99_ms"],
                         "met": ours["jitter_p99_ms"] <= TARGET_P99_MS_AT_100HZ})
            rows.append({"target": "p99 send jitter at 100 Hz [ms], normal priority (informative)",
                         "goal": f"<= {TARGET_P99_MS_AT_100HZ}", "measured": normal["jitter_p99_ms"],
                         "baseline": base["jitter_p99_ms"], "met": normal["jitter_p99_ms"] <= TARGET_P99_MS_AT_100HZ})
        # on the time grid: the last send is late by less than a period (the baseline's lateness grows)
        rows.append({"target": f"|drift| at {rate:g} Hz [ms]", "goal": f"< {ours['period_ms']:g} (one period)",
                     "measured": abs(ours["drift_ms"]), "baseline": abs(base["drift_ms"]),
                     "met": abs(ours["drift_ms"]) < ours["period_ms"]})
    return rows


def _table(doc: dict) -> str:
    head = (f"{'rate':>6} {'period':>7} {'who':>12} {'jit p50':>8} {'jit p99':>8} {'jit max':>8} {'drift':>8} "
            f"{'lat p50':>8} {'lat p99':>8} {'lat max':>8} {'skipped':>8}   [ms]")
    lines = [head, "-" * len(head)]
    for r in doc["results"]:
        for who in ("executor", "executor_normal", "baseline"):
            s = r[who]
            name = {"executor": "exec fifo" if s.get("realtime") else "exec", "executor_normal": "exec normal",
                    "baseline": "baseline"}[who]
            lines.append(f"{s['rate_hz']:>5g}Hz {s['period_ms']:>7.2f} {name:>12} {s['jitter_p50_ms']:>8.3f} "
                         f"{s['jitter_p99_ms']:>8.3f} {s['jitter_max_ms']:>8.3f} {s['drift_ms']:>8.2f} "
                         f"{s['latency_p50_ms']:>8.3f} {s['latency_p99_ms']:>8.3f} {s['latency_max_ms']:>8.3f} "
                         f"{s['skipped']:>8d}")
        lines.append(f"{'':>18} baseline/executor: p99 jitter x{r['ratio_jitter_p99']:.1f}, "
                     f"|drift| x{r['ratio_abs_drift']:.0f}")
    t = doc["target"]
    def verdict(met) -> str:
        return "not measured" if met is None else "met" if met else "NOT met"

    lines.append(f"target p99 jitter <= {t['jitter_p99_ms_at_100hz']} ms at 100 Hz: {verdict(t['met'])} "
                 f"(SCHED_FIFO {'on' if t['executor_realtime'] else 'refused'}; at normal priority: "
                 f"{verdict(t['met_at_normal_priority'])})")
    rows = doc["targets"]
    width = max([len("target")] + [len(r["target"]) for r in rows])
    head = f"{'target':<{width}}  {'goal':>18}  {'measured':>9}  {'baseline':>9}  met"
    lines += ["", head, "-" * len(head)]
    lines += [f"{r['target']:<{width}}  {r['goal']:>18}  {r['measured']:>9.3f}  {r['baseline']:>9.3f}  "
              f"{'yes' if r['met'] else 'NO'}" for r in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="trunkplan bench streaming", description=__doc__.splitlines()[0])
    parser.add_argument("--rates", default="100,500", help="comma-separated rates [Hz] (default 100,500)")
    parser.add_argument("--duration", type=seconds(60.0), default=3.0,
                        help="trajectory duration per run [s] (default 3)")
    parser.add_argument("--json", action="store_true", help="print the result JSON on stdout only")
    parser.add_argument("--out", type=out_path(), default="bench-results/streaming.json",
                        help="write the result JSON here")
    args = parser.parse_args(argv)
    try:
        rates = [float(r) for r in args.rates.split(",") if r.strip()]
    except ValueError:
        print(f"trunkplan bench streaming: error: --rates: expected numbers like 100,500, got {args.rates!r}",
              file=sys.stderr)
        return 2
    if not rates or not all(1 <= r <= 2000 for r in rates):
        print(f"trunkplan bench streaming: error: --rates: expected rates of 1..2000 Hz, got {args.rates!r}",
              file=sys.stderr)
        return 2
    from trunkplan.benchmarks.common import make_progress

    with make_progress() as prog:  # three runs a rate: executor (as configured), executor at normal priority, baseline
        task = prog.add_task("streaming", total=3 * len(rates))

        def log(msg: str) -> None:
            prog.update(task, description=msg.removeprefix("streaming bench: "))
            prog.advance(task)

        try:
            doc = run(rates, args.duration, log)
        except RuntimeError as exc:
            print(exc, file=sys.stderr)
            return 1
    print(json.dumps(doc, indent=2) if args.json else _table(doc))
    sys.stdout.flush()
    if args.out:
        write_results(Path(args.out), json.dumps(doc, indent=2) + "\n", quiet=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
