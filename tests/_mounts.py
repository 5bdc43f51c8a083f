"""Read-only bind mounts in a private mount namespace (``unshare -m``), for tests of read-only media."""

from __future__ import annotations

import os
import shutil
import subprocess

import pytest


def read_only_mount_problem() -> str | None:
    """Why a read-only bind mount cannot be made here (it needs root and ``unshare``), else None."""
    if os.geteuid() != 0 or shutil.which("unshare") is None or shutil.which("mount") is None:
        return "needs root and unshare (CI runs as root)"
    p = subprocess.run(["unshare", "-m", "true"], capture_output=True, text=True, timeout=30)
    return None if p.returncode == 0 else f"unshare -m failed: {p.stderr.strip()[:200]}"


def need_read_only_mounts(what: str) -> None:
    """Skip (fail in CI, which runs as root) when read-only bind mounts cannot be made."""
    why = read_only_mount_problem()
    if why:
        if os.environ.get("CI", "").strip().lower() == "true":
            pytest.fail(f"the {what} test must run in CI but cannot: {why}")
        pytest.skip(f"{what.upper()} TEST SKIPPED: {why}")
