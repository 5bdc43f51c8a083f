"""The cache of built scenes (planner/scene_cache.py): a hit is the scene a fresh validation builds,
and anything the scene was built from changing (its text, its robot's file, which robot file the
name finds, trunkplan's code) is a miss; bad scenes are never stored."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from trunkplan import locations
from trunkplan.formats import InputError, robot_to_mapping
from trunkplan.planner import scene_cache
from trunkplan.planner.scene import load_scene


@pytest.fixture
def cache(tmp_path, monkeypatch):
    folder = tmp_path / "cache"
    monkeypatch.setenv(scene_cache.ENV, str(folder))
    return folder


def _fresh(path, monkeypatch, **kw):
    with monkeypatch.context() as m:
        m.setenv(scene_cache.ENV, "off")
        return load_scene(path, **kw)


def _entries(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.pickle")) if folder.is_dir() else []


def _same_scene(a, b) -> None:
    assert (a.name, a.description, a.hash, a.revision, a.path, dict(a.extra)) == \
        (b.name, b.description, b.hash, b.revision, b.path, dict(b.extra))
    assert robot_to_mapping(a.robot) == robot_to_mapping(b.robot) and a.robot.extra == b.robot.extra
    assert len(a.obstacles) == len(b.obstacles)
    for x, y in zip(a.obstacles, b.obstacles, strict=True):
        assert (x.name, x.shape, x.dims, x.file) == (y.name, y.shape, y.dims, y.file)
        assert np.array_equal(x.position, y.position) and np.array_equal(x.orientation, y.orientation)
    assert a.queries == b.queries  # frozen dataclasses: goals, starts (Sections), limits, expectations


def _hit(path, **kw) -> bool:
    p = Path(path)
    return scene_cache.lookup(p.read_text(encoding="utf-8"), p, kw.get("robots_dir"),
                              kw.get("max_faces", 200_000)).scene is not None


SHIPPED = sorted(locations.shipped_scenes_dir().glob("*.yaml"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_a_hit_is_the_scene_a_fresh_validation_builds(path, cache, monkeypatch):
    fresh = _fresh(path, monkeypatch)
    first = load_scene(path)  # a miss: validated and built, then stored
    if not scene_cache.cacheable(fresh):  # meshes and point clouds: never stored
        assert not _entries(cache) and not _hit(path)
        return
    assert len(_entries(cache)) == 1 and _hit(path)
    second = load_scene(path)
    assert second is not first  # unpickled, not the same object
    _same_scene(second, fresh)
    _same_scene(first, fresh)


def _scene_with_robot(tmp_path: Path) -> tuple[Path, Path]:
    folder = tmp_path / "scenes"
    (folder / "robots").mkdir(parents=True)
    shutil.copy(locations.shipped_scenes_dir() / "quad-curl.yaml", folder / "quad-curl.yaml")
    shutil.copy(locations.shipped_scenes_dir() / "robots" / "quad-trunk.yaml", folder / "robots" / "quad-trunk.yaml")
    return folder / "quad-curl.yaml", folder / "robots" / "quad-trunk.yaml"


def test_a_changed_robot_file_or_scene_text_is_a_miss(tmp_path, cache):
    scene_path, robot_path = _scene_with_robot(tmp_path)
    s = load_scene(scene_path)
    assert _hit(scene_path)
    assert s.robot.sections[0].s_max == 0.34
    robot_path.write_text(robot_path.read_text().replace("length: [0.22, 0.34]", "length: [0.22, 0.33]", 1))
    assert not _hit(scene_path)
    assert load_scene(scene_path).robot.sections[0].s_max == 0.33
    assert _hit(scene_path)
    text = scene_path.read_text()
    scene_path.write_text(text.replace("name: quad-curl", "name: quad-curl-2", 1))
    assert not _hit(scene_path)
    assert load_scene(scene_path).name == "quad-curl-2"


def test_a_robot_file_that_appears_next_to_the_scene_is_a_miss(tmp_path, cache, monkeypatch):
    scene_path, robot_path = _scene_with_robot(tmp_path)
    robots = tmp_path / "robots-elsewhere"
    robots.mkdir()
    shutil.move(robot_path, robots / robot_path.name)
    monkeypatch.setenv(locations.ROBOTS_ENV, str(robots))
    s = load_scene(scene_path)
    assert s.robot.extra["source"] == str(robots / robot_path.name)
    text = (robots / robot_path.name).read_text()
    robot_path.write_text(text)  # the scene's own robots/ folder is searched first
    assert not _hit(scene_path)
    assert load_scene(scene_path).robot.extra["source"] == str(robot_path)
    monkeypatch.setenv(locations.ROBOTS_ENV, str(tmp_path))  # another robots folder: another key
    assert not _hit(scene_path)


def test_bad_scenes_are_reported_every_time_and_never_stored(tmp_path, cache, monkeypatch):
    bad = tmp_path / "bad.yaml"
    bad.write_text((locations.shipped_scenes_dir() / "quad-curl.yaml").read_text().replace("radius:", "radiuss:", 1))
    messages = []
    for _ in range(2):
        with pytest.raises(InputError) as err:
            load_scene(bad)
        messages.append(str(err.value))
    with pytest.raises(InputError) as err:
        _fresh(bad, monkeypatch)
    assert messages == [str(err.value)] * 2 and "radiuss" in messages[0]
    assert not _entries(cache)


def test_a_corrupt_or_foreign_writable_entry_is_a_miss(tmp_path, cache, monkeypatch):
    scene_path, _ = _scene_with_robot(tmp_path)
    load_scene(scene_path)
    (entry,) = _entries(cache)
    entry.write_bytes(entry.read_bytes()[:100])  # truncated
    assert not _hit(scene_path)
    _same_scene(load_scene(scene_path), _fresh(scene_path, monkeypatch))  # rebuilt and stored again
    assert _hit(scene_path)
    entry.chmod(0o666)  # writable by others: not unpickled
    assert not _hit(scene_path)
    entry.chmod(0o600)
    cache.chmod(0o777)
    assert not _hit(scene_path)
    cache.chmod(0o700)
    assert _hit(scene_path)


def test_off_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv(scene_cache.ENV, "off")
    assert scene_cache.cache_dir() is None
    scene_path, _ = _scene_with_robot(tmp_path)
    load_scene(scene_path)
    assert not list(tmp_path.rglob("*.pickle"))


RUN_PLAN = """
import contextlib, io, json, sys
from trunkplan.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    code = main(["plan", sys.argv[1], "--json", "--seed", "3", "--time-limit", "30"])
doc = json.loads(out.getvalue())
print(json.dumps({"code": code, "trajectory": doc["trajectory"], "links": doc["links"], "scene": doc["scene"],
                  "robot_hash": doc["robot_hash"], "pydantic": "pydantic" in sys.modules,
                  "yaml": "yaml" in sys.modules}))
"""


def test_one_shot_plans_of_a_miss_and_a_hit_are_identical_and_the_hit_imports_no_pydantic(tmp_path, cache):
    scene_path, _ = _scene_with_robot(tmp_path)
    env = {**os.environ, scene_cache.ENV: str(cache)}
    runs = [json.loads(subprocess.run([sys.executable, "-c", RUN_PLAN, str(scene_path)], env=env, check=True,
                                      capture_output=True, text=True, timeout=300).stdout.splitlines()[-1])
            for _ in range(2)]
    miss, hit = runs
    assert miss["pydantic"] and miss["yaml"]  # validated
    assert not hit["pydantic"] and not hit["yaml"]
    assert miss["code"] == hit["code"] == 0
    for k in ("trajectory", "links", "scene", "robot_hash"):
        assert miss[k] == hit[k], k


def test_without_readable_sources_there_is_no_cache(tmp_path, cache, monkeypatch):
    scene_path, _ = _scene_with_robot(tmp_path)
    monkeypatch.setattr(scene_cache, "_fingerprint", None)
    monkeypatch.setattr(scene_cache, "_CODE_FILES", ("planner/no-such-file.py",))
    _same_scene(load_scene(scene_path), _fresh(scene_path, monkeypatch))
    assert not _entries(cache)


def test_the_oldest_entries_beyond_the_limit_are_removed(tmp_path, cache, monkeypatch):
    monkeypatch.setattr(scene_cache, "MAX_ENTRIES", 2)
    scene_path, _ = _scene_with_robot(tmp_path)
    text = scene_path.read_text()
    paths = []
    for k in range(3):
        p = scene_path.with_name(f"copy{k}.yaml")
        p.write_text(text)
        load_scene(p)
        for e in _entries(cache):  # distinct ages, oldest first, whatever the file system's clock resolution
            if e.stat().st_mtime_ns > 10**12:
                os.utime(e, ns=(k * 10**9, k * 10**9))
        paths.append(p)
    assert len(_entries(cache)) == 2
    assert _hit(paths[2]) and _hit(paths[1]) and not _hit(paths[0])  # the oldest went


def test_another_pydantic_version_is_a_miss(tmp_path, cache, monkeypatch):
    scene_path, _ = _scene_with_robot(tmp_path)
    version = tmp_path / "version.py"
    version.write_text("VERSION = '2.14.4'\n")
    monkeypatch.setattr(scene_cache, "_validator_files", lambda: [version])
    monkeypatch.setattr(scene_cache, "_fingerprint", None)
    load_scene(scene_path)
    assert _hit(scene_path)
    version.write_text("VERSION = '2.15.0'\n")
    monkeypatch.setattr(scene_cache, "_fingerprint", None)  # (computed once a process)
    assert not _hit(scene_path)
