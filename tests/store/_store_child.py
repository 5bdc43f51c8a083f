"""A process that uses the store, for tests/store/test_store_processes.py (not a test).

    log URL            create a plan and an execution, then log a setpoint and a feedback row
                       every 2 ms until killed; after each pair print "queued N T" (N rows queued
                       so far, T the wall time of the last) every ~10 ms
    plans URL TAG N    put N plans and N revisions of scene "shared"; print "done"
    lease URL ADDR TTL keep the lease on controller "arm" (LeaseKeeper); print "owned" or
                       "not-owned" on every change; runs until killed
"""

import sys
import time

from trunkplan.store import LeaseKeeper, LogRow, open_store


def log_mode(url: str) -> None:
    store = open_store(url)
    plan = store.put_plan(request={"mode": "posture"}, result={"status": "SUCCESS"}, robot_hash="sha256:r")
    ex = store.create_execution(plan_id=plan.id, controller="arm", robot_hash="sha256:r", rate_hz=500)
    print("ready", ex.id, flush=True)
    n = 0
    next_t = time.monotonic()
    last_print = 0.0
    while True:
        now = time.time()
        store.log(ex.id, LogRow("setpoint", now, lengths=[0.3, 0.31, 0.32], pressures=[10.0, 20.0, 30.0], seq=n))
        store.log(ex.id, LogRow("feedback", now, sections=[[0.3, 1.0, 0.1]], lengths=[0.3, 0.31, 0.32],
                                pressures=[10.0, 20.0, 30.0], tracking_error=1e-4, seq=n + 1))
        n += 2
        if now - last_print >= 0.01:
            print(f"queued {n} {now!r}", flush=True)  # one string: unbuffered, print writes each argument
            last_print = now
        next_t += 0.002
        time.sleep(max(0.0, next_t - time.monotonic()))


def plans_mode(url: str, tag: str, n: int) -> None:
    store = open_store(url)
    for i in range(n):
        store.put_plan(request={"i": i}, result={"id": f"{tag}-{i}", "status": "SUCCESS"}, robot_hash="sha256:r",
                       scene_name="shared", client=tag)
        store.put_scene("shared", {"writer": tag, "i": i})
    store.close()
    print("done", flush=True)


def lease_mode(url: str, address: str, ttl: float) -> None:
    store = open_store(url)
    keeper = LeaseKeeper(store, "arm", address, ttl_s=ttl,
                         on_change=lambda owned: print("owned" if owned else "not-owned", flush=True))
    keeper.start()
    if not keeper.owned:
        print("not-owned", flush=True)
    while True:
        time.sleep(1)


if __name__ == "__main__":
    mode, url, *rest = sys.argv[1:]
    if mode == "log":
        log_mode(url)
    elif mode == "plans":
        plans_mode(url, rest[0], int(rest[1]))
    else:
        lease_mode(url, rest[0], float(rest[1]))
