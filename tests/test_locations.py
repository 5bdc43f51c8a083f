"""Where robots, scenes and data are found (trunkplan.locations): never the working directory on its own."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from trunkplan import locations
from trunkplan.formats import InputError

TRUNKPLAN = Path(sys.executable).with_name("trunkplan")
ENV_VARS = (locations.SCENES_ENV, locations.ROBOTS_ENV, locations.DATA_ENV, "XDG_DATA_HOME")


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch):
    for name in ENV_VARS:
        monkeypatch.delenv(name, raising=False)


@pytest.fixture
def elsewhere(tmp_path, monkeypatch):
    """An empty working directory that is not the clone."""
    d = tmp_path / "elsewhere"
    d.mkdir()
    monkeypatch.chdir(d)
    return d


def _own_scenes(tmp_path: Path) -> Path:
    """A scenes folder of one scene named like a shipped one but holding a different robot name."""
    d = tmp_path / "mine"
    (d / "robots").mkdir(parents=True)
    shipped = locations.shipped_scenes_dir()
    robot = yaml.safe_load((shipped / "robots" / "octarm-vi.yaml").read_text())
    robot["name"] = "my-trunk"
    (d / "robots" / "my-trunk.yaml").write_text(yaml.safe_dump(robot))
    scene = yaml.safe_load((shipped / "fig1-hold-tip.yaml").read_text())
    scene["robot"] = "my-trunk"
    (d / "fig1-hold-tip.yaml").write_text(yaml.safe_dump(scene))
    return d


def test_shipped_data_is_package_data_and_independent_of_the_working_directory(elsewhere):
    shipped = locations.shipped_scenes_dir()
    import trunkplan.scenes

    assert shipped == Path(trunkplan.scenes.__file__).parent
    assert (shipped / "fig1-hold-tip.yaml").is_file()
    assert (shipped / "robots" / "octarm-vi.yaml").is_file()
    assert any((shipped / "meshes").iterdir())
    assert locations.scenes_dir() == shipped
    assert locations.robots_dir() == shipped / "robots"
    # a scenes/ folder in the working directory is not looked at
    (elsewhere / "scenes" / "robots").mkdir(parents=True)
    assert locations.scenes_dir() == shipped


def test_environment_overrides_a_relative_one_from_the_working_directory(elsewhere, monkeypatch, tmp_path):
    monkeypatch.setenv(locations.SCENES_ENV, "my-scenes")
    assert locations.scenes_dir() == elsewhere / "my-scenes"
    assert locations.robots_dir() == elsewhere / "my-scenes" / "robots"
    monkeypatch.setenv(locations.ROBOTS_ENV, str(tmp_path / "bots"))
    assert locations.robots_dir() == tmp_path / "bots"
    assert locations.robots_dir(tmp_path / "other") == tmp_path / "bots"  # the variable wins over a folder's robots/
    monkeypatch.setenv(locations.DATA_ENV, "~/tp-data")
    assert locations.data_dir() == Path.home() / "tp-data"
    monkeypatch.setenv(locations.SCENES_ENV, "   ")  # blank: not set
    assert locations.scenes_dir() == locations.shipped_scenes_dir()


@pytest.mark.skipif(sys.platform in ("darwin", "win32"), reason="the XDG rule is Linux's")
def test_data_dir_follows_xdg(monkeypatch, tmp_path):
    assert locations.data_dir() == Path.home() / ".local" / "share" / "trunkplan"
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    assert locations.data_dir() == tmp_path / "trunkplan"


def test_scene_file_lookup_order(elsewhere, monkeypatch, tmp_path):
    shipped = locations.shipped_scenes_dir()
    # 2. a bare name, with or without .yaml: the shipped scene
    assert locations.scene_file("fig1-hold-tip") == shipped / "fig1-hold-tip.yaml"
    assert locations.scene_file("fig1-hold-tip.yaml") == shipped / "fig1-hold-tip.yaml"
    # 1. a file the user has wins, as typed (relative: from the working directory)
    (elsewhere / "fig1-hold-tip.yaml").write_text("format: trunkplan-scene/1\n")
    assert locations.scene_file("fig1-hold-tip.yaml") == Path("fig1-hold-tip.yaml")
    assert locations.scene_file("fig1-hold-tip.yaml").resolve() == elsewhere / "fig1-hold-tip.yaml"
    assert locations.scene_file("fig1-hold-tip") == shipped / "fig1-hold-tip.yaml"  # no file of that exact name
    # 3. a path with a folder part is never taken for a name; unknown names stay as typed
    assert locations.scene_file("sub/duo-reach") == Path("sub/duo-reach")
    assert locations.scene_file("no-such-scene") == Path("no-such-scene")
    assert locations.scene_file("robots") == Path("robots")  # a folder of the scenes is not a scene
    # a clone's example path typed where there is no clone: it says to give the name alone
    with pytest.raises(InputError) as err:
        locations.scene_file("scenes/fig1-hold-tip.yaml")
    said = str(err.value)
    assert said.startswith("scenes/fig1-hold-tip.yaml: file not found") and "`fig1-hold-tip`" in said
    assert str(shipped) not in said
    # the scenes folder in effect is TRUNKPLAN_SCENES_DIR when set
    mine = _own_scenes(tmp_path)
    monkeypatch.setenv(locations.SCENES_ENV, str(mine))
    assert locations.scene_file("fig1-hold-tip") == mine / "fig1-hold-tip.yaml"
    assert locations.scene_file("duo-reach") == Path("duo-reach")  # not in that folder


def _cli(*args, cwd, env=None, timeout=120):
    import os

    full = {k: v for k, v in os.environ.items() if k not in ENV_VARS} | (env or {})
    return subprocess.run([str(TRUNKPLAN), *args], capture_output=True, text=True, cwd=cwd, env=full,
                          timeout=timeout)


def test_commands_take_a_shipped_scene_by_name_from_any_directory(tmp_path):
    p = _cli("plan", "fig1-hold-tip", "--query", "hold-tip-bend-section-2", "--seed", "4", "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["status"] == "SUCCESS" and doc["robot"]["name"] == "octarm-vi"
    (tmp_path / "plan.json").write_text(p.stdout)
    c = _cli("check", "fig1-hold-tip", "--sections-file", "plan.json", "--json", cwd=tmp_path)
    assert c.returncode == 0, c.stderr
    assert len(json.loads(c.stdout)) == len(doc["trajectory"])
    r = _cli("render", "fig1-hold-tip", "--plan", "plan.json", "--out", "fig.png", "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "fig.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    e = _cli("scenes", "export", "duo-reach", cwd=tmp_path)
    assert e.returncode == 0, e.stderr
    assert e.stdout.splitlines()[:2] == ["duo-reach", "* ball"]  # MoveIt's layout: scene name, first object
    assert sorted(x.name for x in tmp_path.iterdir()) == ["fig.png", "plan.json"]  # nothing else written here


def test_a_name_means_the_scenes_folder_in_effect_and_unknown_names_fail_cleanly(tmp_path):
    mine = _own_scenes(tmp_path)
    p = _cli("plan", "fig1-hold-tip", "--query", "hold-tip-bend-section-2", "--seed", "4", "--json", cwd=tmp_path,
             env={locations.SCENES_ENV: str(mine)})
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["robot"]["name"] == "my-trunk"
    missing = _cli("plan", "fig1-hold-tp", cwd=tmp_path)
    assert missing.returncode == 2
    assert "fig1-hold-tp" in missing.stderr and "not found" in missing.stderr
    assert "Traceback" not in missing.stderr
    assert str(locations.shipped_scenes_dir()) not in missing.stderr


def test_a_scene_file_beside_the_user_wins_over_a_shipped_name(tmp_path):
    mine = _own_scenes(tmp_path)
    shutil.copytree(mine, tmp_path / "work")
    p = _cli("plan", "fig1-hold-tip.yaml", "--query", "hold-tip-bend-section-2", "--seed", "4", "--json",
             cwd=tmp_path / "work")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["robot"]["name"] == "my-trunk"  # its own robots/ folder, not the shipped robot


def test_service_catalog_uses_the_robots_override(monkeypatch, tmp_path):
    from trunkplan.service.catalog import Catalog

    mine = _own_scenes(tmp_path)
    bots = tmp_path / "bots"
    shutil.move(mine / "robots", bots)
    monkeypatch.setenv(locations.ROBOTS_ENV, str(bots))
    catalog = Catalog(mine)
    assert catalog.robot_names() == ["my-trunk"]
    assert catalog.scene("fig1-hold-tip").robot.name == "my-trunk"


def test_an_inline_scene_without_a_folder_takes_meshes_from_the_scenes_folder_not_the_working_directory(elsewhere):
    from trunkplan.formats import InputError
    from trunkplan.planner.scene import scene_from_mapping

    doc = {"format": "trunkplan-scene/1", "name": "inline", "robot": "octarm-vi",
           "obstacles": [{"name": "rock", "shape": "mesh", "file": "meshes/rock.obj", "position": [0.3, 0, 0.4]}]}
    scene = scene_from_mapping(doc)
    assert scene.obstacles[0].name == "rock"
    (elsewhere / "meshes").mkdir()
    (elsewhere / "meshes" / "mine.obj").write_text((locations.shipped_scenes_dir() / "meshes" / "rock.obj").read_text())
    doc["obstacles"][0]["file"] = "meshes/mine.obj"  # only in the working directory: not looked at
    with pytest.raises(InputError, match="mine.obj"):
        scene_from_mapping(doc)
