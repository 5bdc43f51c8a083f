"""The ``[view]`` extra: viser and matplotlib are installed only with ``pip install 'trunkplan[view]'``.

A headless server does not install viser; ``trunkplan view`` then says so in one line (exit 2)
instead of a traceback, and so would ``render`` without matplotlib (toppra, a dependency of the
planner, installs it today). Nothing outside :mod:`trunkplan.viewer` and these two
commands imports them (tests/test_view_extra.py checks).
"""

from __future__ import annotations

import importlib
import sys

#: What each command needs from the extra.
NEEDS = {"view": ("viser",), "render": ("matplotlib",)}
INSTALL = "pip install 'trunkplan[view]'"


def require_view_extra(command: str) -> int:
    """0 when the extra's packages for ``command`` import; else print one line and return 2."""
    missing = []
    for name in NEEDS[command]:
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
    if not missing:
        return 0
    print(f"trunkplan {command}: needs {' and '.join(missing)}, which this installation lacks: {INSTALL}",
          file=sys.stderr)
    return 2
