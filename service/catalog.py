"""Robots and scenes on disk as the service sees them: names checked, files cached by mtime.

The service process builds scene *outlines* (:func:`trunkplan.planner.scene.scene_outline`: the
schema, the robot, the queries, mesh paths checked but never opened) to admit plans and list
scenes; meshes and point clouds are parsed in the planning workers (:mod:`.jobs`).
"""

from __future__ import annotations

import os
import re
import tempfile
import threading
from pathlib import Path
from typing import Any

import yaml
from trunkplan import locations
from trunkplan.formats import InputError, load_robot, read_yaml, robot_names
from trunkplan.planner.scene import Scene, SceneOutline, load_scene, scene_from_mapping, scene_outline

from .errors import Problem, input_problem, quoted

NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*(\.[A-Za-z0-9_-]+)*$")


def check_name(name: str, field: str = "name") -> str:
    """A robot or scene name: letters, digits, ``_ - .``; never a path."""
    if not NAME.match(name) or len(name) > 128 or ".." in name:
        raise Problem(422, "INVALID_NAME", f"{field}: {quoted(name)} is not a valid name (letters, digits, '_', "
                      "'-', '.'; no path separators)", field=field)
    return name


def _file_suffix(name: str) -> tuple[str, str]:
    """``("shelf", ".yaml")`` of a name that ends like a scene file (.yaml, .yml, .json), else ``(name, "")``."""
    for suffix in (".yaml", ".yml", ".json"):
        if name.lower().endswith(suffix) and len(name) > len(suffix):
            return name[:-len(suffix)], name[-len(suffix):]
    return name, ""


def scene_problem(exc: InputError, field_prefix: str = "") -> Problem:
    """A bad scene (or a part of one) as a 422 ``INVALID_SCENE`` problem, from the error's attributes."""
    p = input_problem(exc, field_prefix, "INVALID_SCENE")
    if p.field is None and field_prefix:
        p.field = field_prefix
    return p


class Catalog:
    """The scenes folder (``scenes_dir``) and its robots (``robots/`` in it, or ``TRUNKPLAN_ROBOTS_DIR``)."""

    def __init__(self, scenes_dir: Path):
        self.scenes_dir = Path(scenes_dir)
        self.robots_dir = locations.robots_dir(self.scenes_dir)
        self._cache: dict[Any, tuple[int, Any]] = {}  # key: (stamp, value)
        self._lock = threading.Lock()

    # ---------------------------------------------------------------- robots
    def robot_names(self) -> list[str]:
        return robot_names(self.robots_dir)

    def robot(self, name: str):
        check_name(name)
        if name not in self.robot_names():
            raise Problem(404, "NOT_FOUND", f"name: no robot named {quoted(name)}; known: {self.robot_names()}",
                          field="name")
        try:
            return load_robot(name, self.robots_dir)
        except InputError as exc:
            raise scene_problem(exc) from None

    # ---------------------------------------------------------------- scenes
    def scene_path(self, name: str) -> Path:
        return self.scenes_dir / f"{check_name(name)}.yaml"

    def scene_names(self) -> list[str]:
        return sorted(p.stem for p in self.scenes_dir.glob("*.yaml")) if self.scenes_dir.is_dir() else []

    def scene(self, name: str, field: str = "name") -> Scene:
        path = self.scenes_dir / f"{check_name(name, field)}.yaml"
        try:
            mtime = path.stat().st_mtime_ns
        except FileNotFoundError:
            raise Problem(404, "NOT_FOUND", f"{field}: no scene named {quoted(name)}", field=field) from None
        return self._cached(path, mtime, lambda: load_scene(path, robots_dir=self.robots_dir))

    def _cached(self, key, stamp, build):
        """``build()``, cached under ``key`` while ``stamp`` (a file's mtime, or 0) is unchanged; the
        oldest of more than 128 entries is dropped. A bad scene is a 422 ``INVALID_SCENE``."""
        with self._lock:
            hit = self._cache.get(key)
        if hit is not None and hit[0] == stamp:
            return hit[1]
        try:
            value = build()
        except InputError as exc:
            raise scene_problem(exc) from None
        with self._lock:
            self._cache[key] = (stamp, value)
            if len(self._cache) > 128:
                self._cache.pop(next(iter(self._cache)))
        return value

    def scene_document(self, name: str) -> dict[str, Any]:
        self.scene(name)  # validates
        return read_yaml(self.scene_path(name))

    def inline_outline(self, data: dict, field: str = "scene") -> SceneOutline:
        """An inline scene checked without its geometry (no mesh opened); 422 naming the field."""
        try:
            return scene_outline(data, self.scenes_dir, "<inline scene>", robots_dir=self.robots_dir)
        except InputError as exc:
            raise scene_problem(exc, field) from None

    def _stored(self, store, name: str, revision: int | None, field: str, kind: str, build):
        """``(build(revision), SceneRevision)`` of a stored revision (latest when ``revision`` is None),
        cached by ``kind``, revision and content hash."""
        from trunkplan.store import NotFound

        check_name(name, field)
        try:
            rev = store.get_scene(name, revision)
        except NotFound as exc:
            # the store names its own field ("name"): the request's field here is the one the client sent
            if exc.field != "name":
                raise Problem(404, "NOT_FOUND", str(exc), field=exc.field) from None
            stem, suffix = _file_suffix(name)
            hint = f" (a scene's name has no {suffix}: {quoted(stem)})" if suffix else ""
            raise Problem(404, "NOT_FOUND", f"{field}: no stored {exc.what} {quoted(exc.key)}{hint}",
                          field=field) from None
        return self._cached((kind, rev.name, rev.revision, rev.hash), 0, lambda: build(rev)), rev

    def stored_outline(self, store, name: str, revision: int | None = None, field: str = "name"):
        """``(SceneOutline, SceneRevision)`` of a stored revision (latest when ``revision`` is None),
        cached by revision and content hash; no mesh is opened."""
        return self._stored(store, name, revision, field, "outline", lambda rev: scene_outline(
            rev.content, self.scenes_dir, f"{name}.yaml", robots_dir=self.robots_dir))

    def inline_scene(self, data: dict, field: str = "scene") -> Scene:
        try:
            return scene_from_mapping(data, self.scenes_dir, "<inline scene>", robots_dir=self.robots_dir)
        except InputError as exc:
            raise scene_problem(exc, field) from None

    # ---------------------------------------------------------------- stored scenes (revisions)
    def stored_scene(self, store, name: str, revision: int | None = None, field: str = "name"):
        """``(Scene, SceneRevision)`` of a scene revision in the store (latest when ``revision`` is None);
        the Scene carries the revision, so plans made in it record it."""
        import dataclasses

        def build(rev):
            scene = scene_from_mapping(rev.content, self.scenes_dir, f"{name}.yaml", robots_dir=self.robots_dir)
            return dataclasses.replace(scene, revision=rev.revision)

        return self._stored(store, name, revision, field, "stored", build)

    def _upload(self, name: str, data: dict, build) -> tuple[dict, Any]:
        """The document as it will be stored (its ``name`` the URL's) and ``build`` of it (a scene or
        an outline, from the document, the scenes folder and its source name); 422 when invalid."""
        check_name(name)
        stem, suffix = _file_suffix(name)
        if suffix:  # "PUT /v1/scenes/shelf.yaml" would be a scene other than "shelf"
            raise Problem(422, "INVALID_NAME", f"name: {quoted(name)} ends in {suffix}: a scene's name is its file's "
                          f"name without it ({quoted(stem)})", field="name")
        if data.get("name", name) != name:
            raise Problem(422, "INVALID_SCENE", f"name: the body names scene {quoted(data.get('name'))} but the URL "
                          f"names {quoted(name)}", field="name")
        data = {**data, "name": name}
        try:
            return data, build(data, self.scenes_dir, f"{name}.yaml", robots_dir=self.robots_dir)
        except InputError as exc:
            raise scene_problem(exc) from None

    def validate_scene(self, name: str, data: dict) -> tuple[dict, Scene]:
        """The document as it will be stored (its ``name`` the URL's) and the scene it builds; 422 when invalid."""
        return self._upload(name, data, scene_from_mapping)

    def check_upload(self, name: str, data: dict) -> tuple[dict, SceneOutline]:
        """The document as it will be stored (its ``name`` the URL's) and its outline (no mesh
        opened); 422 naming the field when its structure is invalid."""
        return self._upload(name, data, scene_outline)

    def put_scene(self, name: str, data: dict) -> tuple[Scene, bool]:
        """Validate and store a scene atomically (temporary file + rename). Returns (scene, created)."""
        path = self.scene_path(name)
        data, scene = self.validate_scene(name, data)
        self.scenes_dir.mkdir(parents=True, exist_ok=True)
        created = not path.exists()
        fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=self.scenes_dir)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                yaml.safe_dump(data, fh, sort_keys=False)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return scene, created
