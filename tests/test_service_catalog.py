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
