"""The collision checker's compiled loops (:mod:`planner._kernels`), ahead of time.

:mod:`planner._kernels` holds the loops as numba functions and their exact argument types
(``SIGNATURES``). Importing numba and loading its cached machine code costs a fresh process
about 0.25 s and 60 MiB, where the loops themselves are a few microseconds a call, so the
loops are also compiled ahead of time (``numba.pycc``) into a small extension module that needs
only numpy: a one-shot ``trunkplan plan`` and a planning worker never import numba.

The module is built once, by the first process that needs it, into a cache folder (numba is
imported then, for that process only; a build takes 10–30 s), and named by a hash of
``_kernels.py`` (and of the kinematics' tolerances it is compiled with), numpy's and Python's
versions, so an edit of the loops builds a new one.
Concurrent first processes wait for one build (a file lock). Where it cannot be built (no C
compiler) or ``TRUNKPLAN_KERNELS=jit`` is set, the numba functions are used (JIT with
``cache=True``), with the same results; a kernel without an entry in ``SIGNATURES`` is always
taken from numba.

The compiled functions do not check their arguments: they take exactly the types of
``SIGNATURES`` (C-contiguous float64 / int64 / bool arrays). Every caller converts its inputs
first (``np.require(..., np.float64, ("C", "W"))``), as it did for numba's single specialization.

Cache folder: ``NUMBA_CACHE_DIR`` if set, else ``__pycache__`` next to this file if writable,
else ``$XDG_CACHE_HOME/trunkplan`` (``~/.cache/trunkplan``).
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import sys
import sysconfig
from pathlib import Path

log = logging.getLogger("trunkplan.planner")

#: ``TRUNKPLAN_KERNELS``: ``aot`` (default: the ahead-of-time module, built when missing) or ``jit`` (numba).
MODE_ENV = "TRUNKPLAN_KERNELS"
#: Bumped when the way the module is built changes (part of its name).
BUILD_VERSION = "1"
_SOURCE = Path(__file__).with_name("_kernels.py")
_TOLERANCES = Path(__file__).parent.parent / "kinematics" / "tolerances.py"


def module_name() -> str:
    """Name of the compiled module for this source, numpy and Python (a valid identifier)."""
    import numpy

    h = hashlib.sha256()
    for part in (BUILD_VERSION, numpy.__version__, sys.version, sysconfig.get_platform()):
        h.update(part.encode() + b"\0")
    h.update(_SOURCE.read_bytes())
    h.update(_TOLERANCES.read_bytes())  # constants the loops are compiled with
    return "trunkplan_kernels_" + h.hexdigest()[:20]


def cache_dir() -> Path:
    """Where the compiled module is kept (see the module docstring)."""
    env = os.environ.get("NUMBA_CACHE_DIR", "").strip()
    if env:
        return Path(env)
    here = _SOURCE.parent / "__pycache__"
    try:
        here.mkdir(exist_ok=True)
        if os.access(here, os.W_OK):
            return here
    except OSError:
        pass
    xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
    return (Path(xdg) if xdg else Path.home() / ".cache") / "trunkplan"


def _suffix() -> str:
    return importlib.machinery.EXTENSION_SUFFIXES[0]


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def build(folder: Path, name: str) -> Path:
    """Compile :mod:`planner._kernels` with ``numba.pycc`` to ``folder/name<suffix>`` (atomically)."""
    import tempfile
    import warnings

    from numba.core.errors import NumbaPendingDeprecationWarning

    with warnings.catch_warnings():  # pycc is "pending deprecation"; when it is gone, numba's JIT serves
        warnings.simplefilter("ignore", NumbaPendingDeprecationWarning)
        from numba.pycc import CC

    from . import _kernels

    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as tmp:
        cc = CC(name, source_module=_kernels)
        cc.output_dir = tmp
        cc.verbose = False
        for fname, sig in _kernels.SIGNATURES.items():
            cc.export(fname, sig)(getattr(_kernels, fname).py_func)
        cc.compile()
        built = Path(tmp) / (name + _suffix())
        target = folder / built.name
        os.replace(built, target)
    return target


def _compiled():
    """The compiled module: loaded, or built under a file lock, or ``None`` (numba is used)."""
    if os.environ.get(MODE_ENV, "aot").strip().lower() == "jit":
        return None
    try:
        name = module_name()
        folder = cache_dir()
        path = folder / (name + _suffix())
        if path.exists():
            return _load(path, name)
        failed = folder / (name + ".failed")
        if failed.exists():
            return None
        import fcntl

        folder.mkdir(parents=True, exist_ok=True)
        with open(folder / (name + ".lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # another process may be building it: wait for it
            if not path.exists():
                try:
                    build(folder, name)
                except Exception as exc:  # noqa: BLE001 — no compiler, no numba.pycc: numba's JIT instead
                    failed.write_text(f"{type(exc).__name__}: {exc}\n")
                    first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                    log.warning("ahead-of-time kernels not built (%s; see %s); using numba", first, failed)
                    return None
        return _load(path, name)
    except (OSError, ImportError) as exc:
        log.warning("ahead-of-time kernels not loaded (%s); using numba", exc)
        return None


_module = _compiled()
#: ``"aot"`` when the compiled module serves the kernels, else ``"jit"``.
MODE = "aot" if _module is not None else "jit"

if _module is not None:
    for _name in dir(_module):
        if not _name.startswith("_"):
            globals()[_name] = getattr(_module, _name)


def __getattr__(name: str):
    """Kernels not compiled ahead of time (or all, in ``jit`` mode) come from numba."""
    if name.startswith("__"):
        raise AttributeError(name)
    from . import _kernels

    try:
        value = getattr(_kernels, name)
    except AttributeError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    globals()[name] = value
    return value
