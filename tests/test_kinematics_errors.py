"""Kinematics errors carry the argument they are about as ``field`` (issue 11: details name the field),
across processes too; the service's problem documents read that attribute, not the message."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from fastapi.testclient import TestClient
from trunkplan import kinematics as K
from trunkplan.formats import load_robot
from trunkplan.kinematics.direction import DirectionUnreachable, solve_direction
from trunkplan.service.app import create_app
from trunkplan.service.settings import Settings

LINKS = [0.36, 0.31, 0.27]


def _raised(fn) -> K.KinematicsError:
    with pytest.raises(K.KinematicsError) as exc:
        fn()
    return exc.value


@pytest.mark.parametrize(("call", "kind", "field"), [
    (lambda: K.r1_bounds([0.0, 0.0, 5.0], LINKS), K.UnreachableError, "tip"),
    (lambda: K.solve([0.1, 0.05, 0.8], LINKS, 5.0, 0.0, 0.0), K.RedundancyOutOfBounds, "r1"),
    (lambda: K.solve([0.0, 0.0, 0.0], LINKS, 0.6, 0.0, 0.0, check=False), K.UnreachableError, "tip"),
    (lambda: K.sections_from_endpoints([[0, 0, 0.3], [0, 0, -0.1], [0, 0, 0.9]]), K.UnreachableError,
     "endpoints[1]"),
    (lambda: K.section_from_point([0.0, 0.0, -1.0]), K.UnreachableError, "point"),
])
def test_each_error_names_its_argument_and_its_message_agrees(call, kind, field):
    err = _raised(call)
    assert type(err) is kind and err.field == field
    if field != "point":  # the section solver's messages are sentences about "the point"
        assert str(err).startswith(field + ":")
    back = pickle.loads(pickle.dumps(err))  # planning workers and parallel attempts send errors back
    assert type(back) is kind and back.field == field and str(back) == str(err)


def test_direction_errors_keep_field_and_closest_angle_through_pickling():
    robot = load_robot("octarm-vi")
    with pytest.raises(DirectionUnreachable) as exc:
        solve_direction(robot, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]), 0.01, count=4,
                        rng=np.random.default_rng(0))
    err = exc.value
    assert err.field in ("tip", "direction") and str(err).startswith(err.field + ":")
    back = pickle.loads(pickle.dumps(err))
    assert back.field == err.field and (back.closest_angle == err.closest_angle
                                        or (math.isnan(back.closest_angle) and math.isnan(err.closest_angle)))


def test_the_service_names_the_field_from_the_attribute():
    with TestClient(create_app(Settings(warm_up=False, pool_size=1))) as c:
        goal = {"tip": [0.1, 0.05, 0.8], "links": LINKS, "r1": 5.0, "theta1": 0.0, "theta2": 0.0}
        r = c.post("/v1/kinematics/endpoints", json=goal)
        assert r.status_code == 422 and r.json()["field"] == "r1" and r.json()["code"] == "INVALID_GOAL"
        r = c.post("/v1/kinematics/endpoints", json={**goal, "tip": [0.0, 0.0, 5.0]})
        assert r.status_code == 422 and r.json()["field"] == "tip" and r.json()["code"] == "NO_IK_SOLUTION"
        r = c.post("/v1/kinematics/inverse", json={"endpoints": [[0, 0, 0.3], [0, 0, -0.1], [0, 0, 0.9]]})
        assert r.status_code == 422 and r.json()["field"] == "endpoints[1]", r.text
