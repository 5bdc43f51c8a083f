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

Cache folder: ``NUMBA_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/trunkplan``
(``~/.cache/trunkplan``) if it can be made, else ``__pycache__`` next to this file if writable,
else a folder of this user's own in the temporary folder (``/tmp/trunkplan-<uid>``, mode 0700,
refused when another user owns it or others can write in it). An installed package is thus not
written into (``pip uninstall`` leaves nothing of it behind) where the user has a home, and a
service user with neither a home nor a writable package (``nobody``, systemd's ``DynamicUser``)
still gets one. numba's JIT, when it serves, caches in the same folder.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import sys
import sysconfig
from pathlib import Path

from trunkplan.locations import user_cache_dir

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


def _usable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (OSError, RuntimeError):  # (RuntimeError: a home that cannot be resolved)
        return False
    return os.access(folder, os.W_OK | os.X_OK)


def _private_tmp() -> Path:
    """``/tmp/trunkplan-<uid>``: this user's own (another user could plant a module in a folder
    of a known name that is theirs or that others can write in: such a folder is refused)."""
    import stat
    import tempfile

    folder = Path(tempfile.gettempdir()) / f"trunkplan-{os.getuid()}"
    with contextlib.suppress(FileExistsError):
        folder.mkdir(mode=0o700)
    st = os.lstat(folder)
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o022:
        raise OSError(f"{folder} is not a folder of this user's own (mode {stat.filemode(st.st_mode)}, "
                      f"owner uid {st.st_uid})")
    return folder


def cache_dir() -> Path:
    """Where the compiled module is kept (see the module docstring); OSError when nowhere."""
    env = os.environ.get("NUMBA_CACHE_DIR", "").strip()
    if env:
        return Path(env)
    home = user_cache_dir()
    if home is not None and _usable(home):
        return home
    here = _SOURCE.parent / "__pycache__"
    if _usable(here):
        return here
    return _private_tmp()


def _numba_caches_in(folder: Path | None) -> None:
    """numba's JIT (``cache=True``) raises at import when it finds no folder to cache in (a read-only
    package and no home): it caches where the compiled module would have been, or, when that is
    not writable either, in a new private temporary folder."""
    if os.environ.get("NUMBA_CACHE_DIR", "").strip() and folder is not None and _usable(folder):
        return
    if folder is None or not _usable(folder):
        import atexit
        import shutil
        import tempfile

        folder = Path(tempfile.mkdtemp(prefix="trunkplan-numba-"))
        atexit.register(shutil.rmtree, folder, True)
    os.environ["NUMBA_CACHE_DIR"] = str(folder)  # (children inherit it: they share the folder)
    numba = sys.modules.get("numba")
    if numba is not None:  # imported already (a notebook): it read the variable then, so again now
        numba.core.config.reload_config()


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
    """The compiled module: loaded, or built under a file lock, or ``None`` (numba is used, caching
    in the same folder)."""
    try:
        folder = cache_dir()
    except OSError as exc:
        log.warning("no folder to keep the compiled kernels in (%s); numba compiles them in every process", exc)
        _numba_caches_in(None)
        return None
    module = _aot(folder)
    if module is None:
        _numba_caches_in(folder)
    return module


def _built_elsewhere(name: str) -> Path | None:
    """The module built already in another folder of the search order (the package's
    ``__pycache__``, where an administrator may have built it at install time, or the user's
    cache): used as it is, not built again."""
    for folder in (user_cache_dir(), _SOURCE.parent / "__pycache__"):
        path = None if folder is None else folder / (name + _suffix())
        if path is not None and path.is_file():
            return path
    return None


def _aot(folder: Path):
    if os.environ.get(MODE_ENV, "aot").strip().lower() == "jit":
        return None
    try:
        name = module_name()
        path = folder / (name + _suffix())
        if not path.exists() and not os.environ.get("NUMBA_CACHE_DIR", "").strip():
            path = _built_elsewhere(name) or path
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
                    _numba_caches_in(folder)  # (the build imports the numba functions)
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
