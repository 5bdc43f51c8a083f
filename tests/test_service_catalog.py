"""The catalog's upload checks (:meth:`Catalog.check_upload`, :meth:`Catalog.validate_scene`,
:meth:`Catalog.put_scene`): the document as stored, its ``name`` the URL's, and what it builds;
a bad upload is a 422 naming the field and writes nothing."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from tests.test_service_basic import ROOT, SCENE
from trunkplan.formats import read_yaml
from trunkplan.service.catalog import Catalog
from trunkplan.service.errors import Problem

UNNAMED = {k: v for k, v in SCENE.items() if k != "name"}  # the URL names it


@pytest.fixture
def catalog(tmp_path):
    d = tmp_path / "scenes"
    shutil.copytree(ROOT / "scenes" / "robots", d / "robots")
    return Catalog(d)


def test_an_upload_is_outlined_built_and_written_as_the_url_names_it(catalog):
    data, outline = catalog.check_upload("ball", UNNAMED)
    assert data == {**UNNAMED, "name": "ball"} and outline.name == "ball" and outline.obstacle_count == 1
    assert outline.robot.name == "octarm-vi"
    again, scene = catalog.validate_scene("ball", SCENE)
    assert again == data and scene.hash == outline.hash  # the outline hashes what the scene will be
    (ball,) = scene.obstacles
    assert ball.shape == "sphere" and np.allclose(ball.position, [0.3, 0.0, 0.6])
    assert not list(catalog.scenes_dir.glob("*.yaml"))  # checking writes nothing
    written, created = catalog.put_scene("ball", UNNAMED)
    assert created and written.hash == scene.hash
    assert read_yaml(catalog.scene_path("ball")) == data
    assert catalog.scene("ball").hash == scene.hash
    assert catalog.put_scene("ball", data)[1] is False  # a second upload replaces the file


@pytest.mark.parametrize("method", ["check_upload", "validate_scene", "put_scene"])
def test_a_bad_upload_is_a_422_naming_the_field_and_writes_nothing(catalog, method):
    upload = getattr(catalog, method)
    cases = [("other", SCENE, "INVALID_SCENE", "name", "the body names scene 'ball' but the URL names 'other'"),
             ("a/b", UNNAMED, "INVALID_NAME", "name", "not a valid name"),
             ("ball", {**SCENE, "obstacles": [{**SCENE["obstacles"][0], "radius": -1}]}, "INVALID_SCENE", None,
              "radius")]
    for name, doc, code, field, words in cases:
        with pytest.raises(Problem) as err:
            upload(name, doc)
        p = err.value
        assert (p.status, p.code) == (422, code) and words in p.detail
        if field is not None:
            assert p.field == field
        assert str(catalog.scenes_dir.parent) not in p.detail
    assert not list(catalog.scenes_dir.glob("*.yaml"))


def test_scenes_are_cached_while_their_file_or_revision_is_unchanged(catalog, tmp_path):
    import os

    from trunkplan.store import open_store

    catalog.put_scene("ball", UNNAMED)
    first = catalog.scene("ball")
    assert catalog.scene("ball") is first
    bigger = {**UNNAMED, "obstacles": [{**UNNAMED["obstacles"][0], "radius": 0.08}]}
    catalog.put_scene("ball", bigger)
    path = catalog.scene_path("ball")
    os.utime(path, ns=(path.stat().st_mtime_ns + 10**9,) * 2)  # a new mtime even on a coarse clock
    second = catalog.scene("ball")
    assert second is not first and second.obstacles[0].dims == (0.08,) and second.hash != first.hash
    path.write_text("format: trunkplan-scene/1\nname: ball\nrobot: nobody\n", encoding="utf-8")
    os.utime(path, ns=(path.stat().st_mtime_ns + 2 * 10**9,) * 2)
    with pytest.raises(Problem) as err:
        catalog.scene("ball")
    assert (err.value.status, err.value.code) == (422, "INVALID_SCENE") and "nobody" in err.value.detail
    store = open_store(data_dir=tmp_path / "data")
    r1 = store.put_scene("ball", {**UNNAMED, "name": "ball"})
    store.put_scene("ball", {**bigger, "name": "ball"})
    outline, rev = catalog.stored_outline(store, "ball", 1)
    assert rev.revision == 1 and rev.hash == r1.hash
    assert catalog.stored_outline(store, "ball", 1)[0] is outline  # cached by revision and hash
    scene, _ = catalog.stored_scene(store, "ball", 1)
    assert scene.revision == 1 and scene.hash == outline.hash and catalog.stored_scene(store, "ball", 1)[0] is scene
    latest, rev2 = catalog.stored_scene(store, "ball")
    assert rev2.revision == 2 and latest.obstacles[0].dims == (0.08,)
    with pytest.raises(Problem) as err:
        catalog.stored_outline(store, "ball", 3)
    assert (err.value.status, err.value.code, err.value.field) == (404, "NOT_FOUND", "revision")


def test_a_broken_robot_file_leaves_the_listing_of_the_others(tmp_path):
    from fastapi.testclient import TestClient
    from trunkplan.service.app import create_app
    from trunkplan.service.settings import Settings

    d = tmp_path / "scenes"
    shutil.copytree(ROOT / "scenes" / "robots", d / "robots")
    (d / "robots" / "broken.yaml").write_text("format: trunkplan-robot/1\nname: broken\nsections: [\n")
    with TestClient(create_app(Settings(scenes_dir=d, data_dir=tmp_path / "data", pool_size=1))) as c:
        r = c.get("/v1/robots")
        assert r.status_code == 200, r.text
        names = {x["name"] for x in r.json()}
        assert "octarm-vi" in names and "broken" not in names
        r = c.get("/v1/robots/broken")  # the robot itself says what is wrong with its file
        assert r.status_code == 422 and "malformed YAML" in r.json()["detail"], r.text


def test_a_clients_value_is_quoted_cut_in_messages(tmp_path):
    # a 1000-character name, query or planner was echoed whole, up to the detail's 500 characters
    from fastapi.testclient import TestClient
    from trunkplan.service.app import create_app
    from trunkplan.service.settings import Settings

    with TestClient(create_app(Settings(scenes_dir=ROOT / "scenes", data_dir=tmp_path / "data", pool_size=1))) as c:
        long = "q" * 1000
        for r in (c.post("/v1/plans", json={"scene": "fig1-hold-tip", "query": long}),
                  c.post("/v1/plans", json={"scene": "fig1-hold-tip", "query": "hold-tip-bend-section-2",
                                            "planner": long}),
                  c.get(f"/v1/plans/{long}"), c.get(f"/v1/robots/{long[:100]}"), c.get(f"/v1/scenes/{long[:100]}"),
                  c.put(f"/v1/scenes/{'x' * 500}", json={})):
            body = r.json()
            assert r.status_code in (404, 422) and "q" * 41 not in body["detail"] and "x" * 41 not in body["detail"], \
                (r.status_code, body["detail"])
            assert "…" in body["detail"], body["detail"]
