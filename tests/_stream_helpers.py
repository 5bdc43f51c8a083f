"""A trunkplan command streaming to a simulated controller of the test's own: what the signal and
pause tests do to it comes once setpoints arrive, however long the command takes to start on a
loaded machine (a fixed wait could come before streaming)."""

from __future__ import annotations

import contextlib
import subprocess
import sys
import time


@contextlib.contextmanager
def streaming(argv: list[str], sim, setpoints: int = 20, timeout: float = 60.0):
    """``trunkplan ARGV`` (pointed at ``sim``'s URL by the caller) in a process of its own, given
    once ``sim`` has received ``setpoints`` setpoints from it; killed on the way out if still running."""
    proc = subprocess.Popen([sys.executable, "-m", "trunkplan.cli", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + timeout
        while sim.core.stats.setpoints_received < setpoints and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None and sim.core.stats.setpoints_received >= setpoints, proc.communicate()
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
