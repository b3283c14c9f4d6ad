"""Shared fixtures: small scenarios built from data, like a user's TOML file."""

from __future__ import annotations

import copy

import pytest

from lyapunav import Scenario


def paper_data() -> dict:
    """The paper scenario as plain data (what a TOML file holds), for building variants."""
    return copy.deepcopy(Scenario.paper().to_dict())


def small_data() -> dict:
    """A 6 m x 6 m map: integer starts in 1..4, an obstacle at (3, 3), a wall along y = 0 (the
    small scenario of the end-to-end tests)."""
    data = paper_data()
    data.update(name="small", area={"x": [0.0, 6.0], "y": [0.0, 6.0]})
    data["target"] = {"x": 5.0, "y": 5.0, "theta": 0.0}
    data["obstacles"] = {
        "points": [[3.0, 3.0]],
        "segment": [{"start": [0.0, 0.0], "end": [6.0, 0.0], "spacing": 0.5}],
        "rectangle": [],
    }
    data["start"] = {"kind": "integer", "x": [1.0, 4.0], "y": [1.0, 4.0], "theta": [0.0, 6.28]}
    return data


@pytest.fixture
def paper() -> Scenario:
    return Scenario.paper()


@pytest.fixture
def open_field() -> Scenario:
    """An obstacle-free 14 m x 14 m area with the paper's target and constants."""
    data = paper_data()
    data["name"] = "open-field"
    data["obstacles"] = {"points": [], "segment": [], "rectangle": []}
    return Scenario.from_dict(data, source="open-field")


@pytest.fixture(scope="session")
def wall() -> Scenario:
    """A bottom wall of obstacle points every 0.5 m and the target (7, 10) above it."""
    data = paper_data()
    data["obstacles"] = {
        "points": [],
        "segment": [{"start": [0.0, 0.0], "end": [14.0, 0.0], "spacing": 0.5}],
        "rectangle": [],
    }
    data["target"] = {"x": 7.0, "y": 10.0, "theta": 0.0}
    return Scenario.from_dict(data, source="wall")
