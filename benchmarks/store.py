"""Store benchmark: what SQLite and PostgreSQL add per plan, and the execution log at 500 Hz.

Side by side in one run:

- **per plan (write + read)**: ``put_plan`` then ``get_plan`` of a plan document with a
  200-waypoint trajectory (~60 KB of JSON, about what a 120-waypoint plan of
  ``cluttered-shelf`` weighs); also a *cold* read by a second store on the same database
  (another service process: no decoded copy at hand), on an in-memory dict store (the baseline: what the service did
  before, an ordered dict behind a lock), on SQLite (a file, WAL, ``synchronous=NORMAL``) and
  on PostgreSQL (a throwaway local cluster with its durable defaults: ``fsync=on``,
  ``synchronous_commit=on``). Target: SQLite adds <= 2 ms at p50.
- **execution-log throughput**: rows queued as fast as one thread can, until all are
  committed. Target >= 10 000 rows/s (10x a 500 Hz stream of one setpoint plus one feedback
  frame a period).
- **sender jitter**: a 500 Hz loop (sleep, then spin the last 0.5 ms, as the executor
  waits) logging a setpoint and a feedback row each period; p99 of |interval - 2 ms| with
  the writer thread committing behind it, against the same loop appending to a list.
  Target p99 <= 2 ms.

On a shared machine wall times swing with the other load; ``cpu_ms`` (process CPU time per
plan, all threads) is the steadier figure, and the baselines show what the load alone does.

Usage: ``trunkplan bench store [--quick] [--json] [--no-postgres]``
"""

from __future__ import annotations

import tempfile
import threading
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np
from trunkplan.benchmarks.common import Report, make_progress, parser

TARGET_ADDED_P50_MS = 2.0
TARGET_ROWS_PER_S = 10_000
TARGET_JITTER_P99_MS = 2.0
RATE_HZ = 500.0
SPIN_S = 0.0005


def plan_document(i: int, rng: np.random.Generator, waypoints: int = 200) -> tuple[dict, dict]:
    t = np.linspace(0.0, 4.0, waypoints)
    secs = rng.uniform([0.3, -2.0, -np.pi], [0.45, 2.0, np.pi], size=(waypoints, 3, 3))
    traj = [{"t": float(t[k]), "sections": [{"s": float(s), "kappa": float(kp), "phi": float(ph)}
                                            for s, kp, ph in secs[k]]} for k in range(waypoints)]
    request = {"scene": "cluttered-shelf", "mode": "self_motion", "time_limit": 1.0, "seed": i}
    result = {"id": f"{i:032x}", "status": "SUCCESS", "mode": "self_motion", "trajectory": traj,
              "metrics": {"planning_time": 0.031, "path_length": 1.2, "min_clearance": 0.012}}
    return request, result


class DictStore:
    """The baseline: the most recent plans in an ordered dict behind a lock."""

    def __init__(self, size: int = 10**9):
        self.size, self._items, self._lock = size, OrderedDict(), threading.Lock()

    def put_plan(self, *, request, result, robot_hash, **kw):
        with self._lock:
            self._items[result["id"]] = {"request": request, "result": result, "robot_hash": robot_hash, **kw}
            while len(self._items) > self.size:
                self._items.popitem(last=False)

    def get_plan(self, plan_id):
        with self._lock:
            return self._items[plan_id]

    def close(self):
        pass


def per_plan(store, docs, cold=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per plan: write, read back (same store), read by ``cold`` (another store on the same database)."""
    write, read, read_cold = np.empty(len(docs)), np.empty(len(docs)), np.empty(len(docs))
    for k, (req, res) in enumerate(docs):
        t0 = time.perf_counter()
        store.put_plan(request=req, result=res, robot_hash="sha256:robot", scene_name="cluttered-shelf",
                       scene_revision=1, scene_hash="sha256:scene", client="127.0.0.1")
        t1 = time.perf_counter()
        got = store.get_plan(res["id"])
        t2 = time.perf_counter()
        write[k], read[k] = t1 - t0, t2 - t1
        if cold is not None:
            other = cold.get_plan(res["id"])
            read_cold[k] = time.perf_counter() - t2
            assert other.result["trajectory"][-1] == res["trajectory"][-1]
        assert got is not None
    return write, read, read_cold


def _row(i: int):
    from trunkplan.store import LogRow

    if i % 2 == 0:
        return LogRow("setpoint", i * 0.001, lengths=[0.30, 0.31, 0.32, 0.30, 0.31, 0.32, 0.30, 0.31, 0.32],
                      pressures=[110.0, 95.5, 80.25, 110.0, 95.5, 80.25, 110.0, 95.5, 80.25], seq=i)
    return LogRow("feedback", i * 0.001, sections=[[0.35, 1.2, 0.3], [0.33, -0.8, 1.1], [0.30, 0.4, -2.0]],
                  lengths=[0.30, 0.31, 0.32, 0.30, 0.31, 0.32, 0.30, 0.31, 0.32],
                  pressures=[110.0, 95.5, 80.25, 110.0, 95.5, 80.25, 110.0, 95.5, 80.25],
                  tracking_error=1.5e-4, seq=i)


def _execution(store) -> str:
    req, res = plan_document(10**9 + int(time.time() * 1e6) % 10**6, np.random.default_rng(0), waypoints=2)
    p = store.put_plan(request=req, result=res, robot_hash="sha256:robot")
    return store.create_execution(plan_id=p.id, controller="bench", robot_hash="sha256:robot").id


def log_throughput(store, rows: int) -> dict:
    ex = _execution(store)
    made = [_row(i) for i in range(rows)]
    t0 = time.perf_counter()
    for r in made:
        store.log(ex, r)
    queued = time.perf_counter() - t0
    assert store.flush_log(120.0), "the log writer did not finish"
    total = time.perf_counter() - t0
    got = sum(1 for _ in store.read_log(ex))
    assert got == rows, f"log: {got} of {rows} rows read back"
    w = store.log_writer
    return {"rows": rows, "rows_per_s": rows / total, "queue_us_per_row": queued / rows * 1e6,
            "batches": w.batches}


def sender(duration: float, send) -> np.ndarray:
    """A 500 Hz loop; returns the wake-up times (s)."""
    period = 1.0 / RATE_HZ
    n = int(duration * RATE_HZ)
    wakes = np.empty(n)
    deadline = time.monotonic() + period
    for k in range(n):
        remaining = deadline - SPIN_S - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)
        while time.monotonic() < deadline:
            time.sleep(0)
        wakes[k] = time.monotonic()
        send(2 * k)
        send(2 * k + 1)
        deadline += period
    return wakes


def jitter(wakes: np.ndarray) -> dict:
    dev = np.abs(np.diff(wakes) - 1.0 / RATE_HZ) * 1e3
    return {"jitter_p50_ms": float(np.percentile(dev, 50)), "jitter_p99_ms": float(np.percentile(dev, 99)),
            "jitter_max_ms": float(dev.max())}


def main(argv=None) -> int:
    p = parser("store", __doc__.splitlines()[0])
    p.add_argument("--no-postgres", action="store_true", help="skip PostgreSQL (SQLite and the baseline only)")
    args = p.parse_args(argv)
    from trunkplan.store import open_store
    from trunkplan.store.testing import ThrowawayPostgres, unavailable_reason

    rng = np.random.default_rng(args.seed)
    n_plans = 150 if args.quick else 1000
    n_rows = 20_000 if args.quick else 200_000
    duration = 1.0 if args.quick else 5.0
    docs = [plan_document(i, rng) for i in range(n_plans)]
    report = Report("store", meta={"plans": n_plans, "plan_waypoints": 200, "log_rows": n_rows,
                                   "sender_rate_hz": RATE_HZ, "sender_seconds": duration})
    pg_reason = "--no-postgres" if args.no_postgres else unavailable_reason()
    pg = None
    with tempfile.TemporaryDirectory(prefix="trunkplan-bench-store-") as tmp, make_progress() as prog:
        task = prog.add_task("store", total=3 + (0 if pg_reason else 3))
        try:
            backends = [("sqlite", lambda: open_store(f"sqlite:///{Path(tmp) / 'bench.sqlite3'}"))]
            if not pg_reason:
                pg = ThrowawayPostgres(durable=True).start()
                url = pg.create_database("bench")
                backends.append(("postgresql", lambda: open_store(url, migrate=True)))
            else:  # said in the table too, not only in the JSON
                report.meta["postgresql"] = f"not measured: {pg_reason}"
                report.row(case=f"postgresql: not measured ({pg_reason})")

            cpu = time.process_time()
            bw, br, _ = per_plan(DictStore(), docs)
            cpu = (time.process_time() - cpu) / len(docs)
            base = bw + br
            base_p50 = float(np.median(base))
            report.row(case="per plan: dict (baseline)", p50_ms=base_p50 * 1e3,
                       p99_ms=float(np.percentile(base, 99)) * 1e3, added_p50_ms=0.0,
                       cpu_ms=cpu * 1e3)
            prog.advance(task)
            wakes = sender(duration, lambda i: None)
            base_jitter = jitter(wakes)
            report.row(case="500 Hz sender: no store (baseline)", **base_jitter)
            prog.advance(task)
            added = {}
            for name, opener in backends:
                store, cold = opener(), opener()
                try:
                    per_plan(store, [plan_document(10**6 + i, rng) for i in range(20)], cold)   # warm the pools
                    cpu = time.process_time()
                    w, r, _ = per_plan(store, docs)
                    cpu = (time.process_time() - cpu) / len(docs)
                    t = w + r
                    _, _, rc = per_plan(store, [plan_document(2 * 10**6 + i, rng) for i in range(len(docs) // 2)],
                                        cold)
                    added[name] = float(np.median(t)) - base_p50
                    report.row(case=f"per plan: {name}", p50_ms=float(np.median(t)) * 1e3,
                               p99_ms=float(np.percentile(t, 99)) * 1e3, added_p50_ms=added[name] * 1e3,
                               cpu_ms=cpu * 1e3, write_p50_ms=float(np.median(w)) * 1e3,
                               read_p50_ms=float(np.median(r)) * 1e3,
                               cold_read_p50_ms=float(np.median(rc)) * 1e3)
                    prog.advance(task)
                    thr = log_throughput(store, n_rows)
                    report.row(case=f"log throughput: {name}", **thr)
                    prog.advance(task)
                    ex = _execution(store)
                    rows = [_row(i) for i in range(int(duration * RATE_HZ) * 2)]
                    wakes = sender(duration, lambda i, ex=ex, rows=rows, store=store: store.log(ex, rows[i]))
                    store.flush_log(60.0)
                    jit = jitter(wakes)
                    report.row(case=f"500 Hz sender: {name} log writer", **jit)
                    prog.advance(task)
                    if name == "sqlite":
                        report.target("SQLite added per plan p50", f"<= {TARGET_ADDED_P50_MS} ms",
                                      added[name] * 1e3, added[name] * 1e3 <= TARGET_ADDED_P50_MS,
                                      baseline=base_p50 * 1e3)
                    report.target(f"{name} log rows/s", f">= {TARGET_ROWS_PER_S}", thr["rows_per_s"],
                                  thr["rows_per_s"] >= TARGET_ROWS_PER_S)
                    report.target(f"{name}: 500 Hz sender jitter p99", f"<= {TARGET_JITTER_P99_MS} ms",
                                  jit["jitter_p99_ms"], jit["jitter_p99_ms"] <= TARGET_JITTER_P99_MS,
                                  baseline=base_jitter["jitter_p99_ms"])
                finally:
                    store.close()
                    cold.close()
        finally:
            if pg is not None:
                pg.stop()
    report.emit(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
