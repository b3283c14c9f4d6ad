"""The scenario file's models: strict fields, and obstacle shapes expanded into points."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from lyapunav.errors import ScenarioError
from lyapunav.scenario_spec import MAX_OBSTACLE_POINTS, ObstaclesSpec, PoseSpec, expand_obstacles


def test_shapes_expand_to_points_listed_first_without_duplicates():
    spec = ObstaclesSpec(
        points=[[9.0, 9.0], [0.0, 0.0]],
        segment=[{"start": [0.0, 0.0], "end": [1.0, 0.0], "spacing": 0.5}],
        rectangle=[{"min": [3.0, 3.0], "max": [4.0, 4.0], "spacing": 1.0}],
    )
    points = expand_obstacles(spec)
    np.testing.assert_allclose(points[:2], [[9.0, 9.0], [0.0, 0.0]])
    np.testing.assert_allclose(points[2:4], [[0.5, 0.0], [1.0, 0.0]])  # (0, 0) listed once
    assert {tuple(point) for point in points[4:]} == {(3, 3), (3, 4), (4, 3), (4, 4)}


def test_a_huge_map_is_refused_before_it_is_expanded():
    spec = ObstaclesSpec(segment=[{"start": [0.0, 0.0], "end": [1e9, 0.0], "spacing": 1e-3}])
    with pytest.raises(ScenarioError) as error:
        expand_obstacles(spec, "huge.toml")
    message = str(error.value)
    assert message.startswith("huge.toml: key 'obstacles': expands to 1e+12 obstacle points")
    assert f"more than {MAX_OBSTACLE_POINTS:,}" in message and "obstacles.segment[0]" in message


def test_models_are_strict():
    with pytest.raises(ValidationError):
        PoseSpec(x=1.0, y=2.0, heading=0.0)
    with pytest.raises(ValidationError):
        PoseSpec(x="1", y=2.0)
    with pytest.raises(ValidationError):
        PoseSpec(x=float("inf"), y=2.0)
