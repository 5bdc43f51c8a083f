"""Where trunkplan finds its robots and scenes and keeps its data: the one place that decides.

=====================  ==================================  ==============================
what                   default                             override (environment)
=====================  ==================================  ==============================
shipped scenes         package data ``trunkplan.scenes``   ``TRUNKPLAN_SCENES_DIR``
robot files            ``<scenes>/robots``                 ``TRUNKPLAN_ROBOTS_DIR``
stored state (data)    the per-user data directory         ``TRUNKPLAN_DATA_DIR``
=====================  ==================================  ==============================

The per-user data directory is ``$XDG_DATA_HOME/trunkplan`` (``~/.local/share/trunkplan``) on
Linux, ``~/Library/Application Support/trunkplan`` on macOS and ``%LOCALAPPDATA%\\trunkplan``
on Windows. A relative path is resolved against the working directory only when a user
typed it (a command-line argument or one of the variables above); nothing here looks at
the working directory on its own.

A scene given on the command line (``trunkplan plan SCENE`` and the other commands that take
one) is found by :func:`scene_file`: a file of that path if there is one, else a scene of that
name in the scenes folder in effect (``fig1-hold-tip`` or ``fig1-hold-tip.yaml``).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

SCENES_ENV = "TRUNKPLAN_SCENES_DIR"
ROBOTS_ENV = "TRUNKPLAN_ROBOTS_DIR"
DATA_ENV = "TRUNKPLAN_DATA_DIR"


def shipped_scenes_dir() -> Path:
    """The scenes shipped inside the package (robots/, meshes/ and the scene files): the folder of the
    package ``trunkplan.scenes`` (package data on the file system, as every install of trunkplan has
    it). Found without importing it or importlib.resources (which brings tempfile, shutil and zipfile
    into a one-shot plan)."""
    import importlib.util

    spec = importlib.util.find_spec("trunkplan.scenes")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("trunkplan's shipped scenes (package trunkplan.scenes) are not installed")
    return Path(next(iter(spec.submodule_search_locations)))


def _from_env(name: str) -> Path | None:
    value = os.environ.get(name, "").strip()
    return Path(value).expanduser().resolve() if value else None


def scenes_dir() -> Path:
    """The scenes folder in effect: ``TRUNKPLAN_SCENES_DIR`` if set, else the shipped one."""
    return _from_env(SCENES_ENV) or shipped_scenes_dir()


def robots_dir(scenes: Path | None = None) -> Path:
    """The robots folder in effect.

    ``TRUNKPLAN_ROBOTS_DIR`` if set; else ``robots/`` of ``scenes`` (when given) or of
    :func:`scenes_dir`.
    """
    env = _from_env(ROBOTS_ENV)
    if env is not None:
        return env
    return (scenes if scenes is not None else scenes_dir()) / "robots"


def default_data_dir() -> Path:
    """The per-user data directory (created by whoever writes there, not here)."""
    home = Path.home()
    if sys.platform == "darwin":
        return home / "Library" / "Application Support" / "trunkplan"
    if os.name == "nt":
        return Path(os.environ.get("LOCALAPPDATA") or home / "AppData" / "Local") / "trunkplan"
    xdg = os.environ.get("XDG_DATA_HOME", "").strip()
    return (Path(xdg) if xdg else home / ".local" / "share") / "trunkplan"


def user_cache_dir() -> Path | None:
    """This user's cache folder for trunkplan (``$XDG_CACHE_HOME/trunkplan``, else
    ``~/.cache/trunkplan``; not created here), or None when the user has no home directory."""
    xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
    try:
        return (Path(xdg) if xdg else Path.home() / ".cache") / "trunkplan"
    except RuntimeError:  # no home directory at all
        return None


def data_dir() -> Path:
    """Where stored state lives: ``TRUNKPLAN_DATA_DIR`` if set, else :func:`default_data_dir`."""
    return _from_env(DATA_ENV) or default_data_dir()


def user_path(text: str | os.PathLike[str]) -> Path:
    """A path a user typed: ``~`` expanded, a relative one taken from the working directory."""
    return Path(text).expanduser().resolve()


def typed_path(text: str | os.PathLike[str]) -> Path:
    """A path a user typed, for a file this process reads now: ``~`` expanded, a relative one left
    relative (the same file), so that a message about it shows the path as the user wrote it,
    not a resolved absolute one."""
    return Path(text).expanduser()


def scene_file(text: str | os.PathLike[str]) -> Path:
    """The scene file a user means by ``text`` (a command-line argument).

    In this order:

    1. ``text`` is the path of an existing file (a relative one from the working directory): that
       path, as typed;
    2. ``text`` is a bare name (no folder part) and :func:`scenes_dir` holds ``NAME.yaml`` (the
       name given with or without ``.yaml``): that shipped (or ``TRUNKPLAN_SCENES_DIR``) scene;
    3. otherwise the path as typed, so reading it fails naming what the user wrote; a path that is
       not there but whose file name is a scene of :func:`scenes_dir` (``scenes/NAME.yaml`` outside
       a clone) is an :class:`~trunkplan.formats.InputError` that says to give ``NAME`` alone.
    """
    raw = os.fspath(text)
    typed = Path(raw).expanduser()  # relative: opened from the working directory, as typed
    if typed.is_file():
        return typed
    if raw and Path(raw).name == raw and raw not in (".", ".."):
        d = scenes_dir()
        for candidate in (d / raw, d / f"{raw}.yaml"):
            if candidate.suffix in (".yaml", ".yml") and candidate.is_file():
                return candidate
    elif typed.suffix in (".yaml", ".yml") and (scenes_dir() / typed.name).is_file():
        # ``scenes/fig1-hold-tip.yaml`` of a clone's examples, typed where there is no clone
        from trunkplan.formats.errors import InputError

        raise InputError(raw, None, f"file not found (the scenes folder in effect has {typed.name}: name it "
                         f"alone, `{typed.stem}`)")
    return typed
