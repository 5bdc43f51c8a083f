"""A per-user cache of built scenes, so that a one-shot command (``trunkplan plan SCENE``) of a scene
it has seen before neither imports pydantic nor validates the document again.

:func:`trunkplan.planner.scene.load_scene` asks :func:`lookup` first. An entry is found by the
SHA-256 of: the scene file's text, the path as given, the robots folder in effect (argument and
``TRUNKPLAN_ROBOTS_DIR``), ``max_faces``, and trunkplan's own code that reads scenes (the text of
``formats/``, ``kinematics/``, ``planner/scene.py`` and this module, with the Python, numpy,
pydantic and PyYAML versions). An entry also names the robot files the scene's robot was looked up in, with the
SHA-256 of each one's bytes (or that it was absent); a change to any of them is a miss. Only
scenes that validated are stored (a bad scene is validated, and reported, every time), and only
scenes without mesh or point-cloud obstacles (those read further files; their parsing dominates).

Where: ``TRUNKPLAN_SCENE_CACHE`` (a folder; ``0`` or ``off`` turns the cache off), else
``$XDG_CACHE_HOME/trunkplan/scenes`` (``~/.cache/trunkplan/scenes``). Entries are pickles, read
only from a folder and files that the user owns and nobody else can write (as the interpreter's
own ``__pycache__``); anything unreadable or stale is a miss and is written again.
"""

from __future__ import annotations

import hashlib
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .scene import Scene

ENV = "TRUNKPLAN_SCENE_CACHE"
FORMAT = b"trunkplan-scene-cache/1"
MAX_ENTRIES = 256  #: entries kept; the oldest beyond it are removed when one is written
_PACKAGE = Path(__file__).resolve().parent.parent
_CODE = ("formats", "kinematics")
_CODE_FILES = ("planner/scene.py", "planner/scene_cache.py")
_fingerprint: bytes | None = None


def cache_dir() -> Path | None:
    """The cache folder in effect, or None when the cache is off (see the module docstring)."""
    env = os.environ.get(ENV, "").strip()
    if env.lower() in ("0", "off", "no", "false"):
        return None
    if env:
        return Path(env).expanduser()
    from trunkplan.locations import user_cache_dir

    root = user_cache_dir()
    return None if root is None else root / "scenes"  # (no home: the cache is off)


def code_fingerprint() -> bytes:
    """SHA-256 of the code that turns a scene file into a :class:`Scene` (and of the versions that pickle it)."""
    global _fingerprint
    if _fingerprint is None:
        import numpy

        h = hashlib.sha256(FORMAT)
        h.update(f"{sys.version}|{numpy.__version__}".encode())
        files = sorted(p for d in _CODE for p in (_PACKAGE / d).glob("*.py"))
        for p in [*files, *(_PACKAGE / f for f in _CODE_FILES), *_validator_files()]:
            h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
        _fingerprint = h.digest()
    return _fingerprint


def _validator_files() -> list[Path]:
    """The files that carry pydantic's and PyYAML's versions (pydantic pins pydantic-core's), found
    without importing either: an upgrade that changes what validates is a miss."""
    import importlib.util

    out = []
    for package, name in (("pydantic", "version.py"), ("yaml", "__init__.py")):
        spec = importlib.util.find_spec(package)
        if spec is None or not spec.submodule_search_locations:
            raise OSError(f"{package} is not a package on the file system")
        out.append(Path(next(iter(spec.submodule_search_locations))) / name)
    return out


def _file_sha256(path: Path) -> str | None:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None


def _private(path: Path) -> bool:
    """Owned by this user and writable by nobody else (what an entry must be to be unpickled)."""
    try:
        st = path.stat()
    except OSError:
        return False
    return (not hasattr(os, "getuid") or st.st_uid == os.getuid()) and not st.st_mode & 0o022


@dataclass
class Lookup:
    """The outcome of :func:`lookup`: ``scene`` on a hit; on a miss, what :meth:`store` needs."""

    scene: Scene | None
    folder: Path | None = None
    key: str = ""
    deps: list[tuple[str, str | None]] = field(default_factory=list)

    def depend_on(self, files: list[Path]) -> None:
        """The files the scene's robot is looked up in, hashed before the scene is built from them."""
        if self.folder is not None:
            self.deps = [(str(p), _file_sha256(p)) for p in files]

    def store(self, scene: Scene) -> None:
        """Keep ``scene``, built from the looked-up text (and the files of :meth:`depend_on`)."""
        if self.folder is None or not cacheable(scene):
            return
        import pickle
        import tempfile

        deps = self.deps
        try:
            self.folder.mkdir(parents=True, exist_ok=True, mode=0o700)
            if not _private(self.folder):
                return
            fd, tmp = tempfile.mkstemp(dir=self.folder, prefix=".tmp-")  # mode 0600
            with os.fdopen(fd, "wb") as f:
                pickle.dump({"format": FORMAT, "key": self.key, "deps": deps, "scene": scene}, f, protocol=5)
            os.replace(tmp, self.folder / f"{self.key}.pickle")
            _prune(self.folder)
        except OSError:
            return  # a read-only or full disk: the cache is an optimization, never an error


def cacheable(scene: Scene) -> bool:
    """Scenes of primitive obstacles only (a mesh or a cloud reads further files)."""
    return not scene.clouds and all(o.shape in ("box", "sphere", "cylinder", "capsule") for o in scene.obstacles)


def _key(text: str, path: Path, robots_dir: Any, max_faces: int) -> str:
    from trunkplan import locations

    h = hashlib.sha256(code_fingerprint())
    for part in (str(path), str(robots_dir), str(locations.robots_dir()), str(max_faces)):
        h.update(part.encode("utf-8", "surrogateescape") + b"\0")
    h.update(text.encode("utf-8", "surrogateescape"))
    return h.hexdigest()


def lookup(text: str, path: Path, robots_dir: Any, max_faces: int) -> Lookup:
    """The cached scene of this text at this path (and robots folder), or a miss to :meth:`Lookup.store` into."""
    folder = cache_dir()
    if folder is None:
        return Lookup(None)
    try:
        key = _key(text, path, robots_dir, max_faces)
    except OSError:  # trunkplan's sources are not files (a zip, bytecode only): no fingerprint, no cache
        return Lookup(None)
    entry = folder / f"{key}.pickle"
    if not (_private(folder) and _private(entry)):
        return Lookup(None, folder, key)
    import pickle

    try:
        with open(entry, "rb") as f:
            doc = pickle.load(f)
        if doc["format"] != FORMAT or doc["key"] != key:
            return Lookup(None, folder, key)
        if any(_file_sha256(Path(p)) != digest for p, digest in doc["deps"]):
            return Lookup(None, folder, key)
        scene = doc["scene"]
    except Exception:  # noqa: BLE001  (a truncated or foreign entry, a class that moved: a miss)
        return Lookup(None, folder, key)
    from .scene import Scene

    return Lookup(scene if isinstance(scene, Scene) else None, folder, key)


def _prune(folder: Path) -> None:
    entries = sorted(folder.glob("*.pickle"), key=lambda p: p.stat().st_mtime)
    for p in entries[:max(0, len(entries) - MAX_ENTRIES)]:
        p.unlink(missing_ok=True)
