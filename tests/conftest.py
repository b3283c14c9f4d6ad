"""Shared fixtures: small scenarios built from data, like a user's TOML file; and one JAX
compilation cache for the whole test session."""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest

from helpers import paper_data
from lyapunav import Scenario


def _session_compilation_cache() -> str | None:
    """Share compiled XLA programs between the tests, the xdist workers and the subprocesses of
    one session (most of the suite's time is compilation, and many tests compile the same
    programs). A fresh folder per session, so that every run compiles as a fresh machine does;
    set ``JAX_COMPILATION_CACHE_DIR`` to choose one. Returns the folder this process created."""
    if "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return None
    folder = tempfile.mkdtemp(prefix="lyapunav-tests-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
    return folder


#: Set before JAX is imported by any test, and inherited by the xdist workers.
_CREATED_CACHE = _session_compilation_cache()


def pytest_collection_modifyitems(config, items) -> None:
    """The long learning tests first, so that the other cores run the rest meanwhile rather
    than wait for them at the end."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


def pytest_unconfigure(config) -> None:
    if _CREATED_CACHE is not None:
        shutil.rmtree(_CREATED_CACHE, ignore_errors=True)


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
