"""Shared fixtures: small scenarios built from data, like a user's TOML file."""

from __future__ import annotations

import copy

import pytest

from lyapunav import Scenario


def paper_data() -> dict:
    """The paper scenario as plain data (what a TOML file holds), for building variants."""
    return copy.deepcopy(Scenario.paper().to_dict())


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
