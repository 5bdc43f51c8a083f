"""Helpers of the store process tests."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

CHILD = Path(__file__).with_name("_store_child.py")


def child(*args: str, **kw) -> subprocess.Popen:
    """The helper script of the process tests, as a real process."""
    return subprocess.Popen([sys.executable, str(CHILD), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, bufsize=1, **kw)
