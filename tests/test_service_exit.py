"""A process that started the service's app and exits without shutting it down must still exit.

multiprocessing's own exit hook joins every child process; the planning pool's workers only
leave when the pool is shut down, so without the pool's own exit hook the process hangs for
good (it did: a test module's app kept pytest from exiting after its summary).
"""

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import sys, tempfile, time
    if __name__ == "__main__":
        from fastapi.testclient import TestClient
        from trunkplan.service.app import create_app
        from trunkplan.service.settings import Settings
        app = create_app(Settings(pool_size=1, warm_up=False, data_dir=tempfile.mkdtemp()))
        client = TestClient(app)
        client.__enter__()          # lifespan started: workers, controller link, lease
        deadline = time.monotonic() + 60
        while not app.state.pool.pids() and time.monotonic() < deadline:
            time.sleep(0.1)
        print("workers", app.state.pool.pids(), flush=True)
    """)                            # ... and no __exit__: the interpreter just ends


def test_process_exits_although_the_app_was_never_shut_down(tmp_path):
    script = tmp_path / "leave.py"
    script.write_text(SCRIPT)
    proc = subprocess.run([sys.executable, "-W", "ignore", str(script)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.startswith("workers [") and proc.stdout.strip() != "workers []"
