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

#: One set of XLA flags for the whole session, in every worker and subprocess. The commands set
#: the fast CPU flags when XLA_FLAGS is unset (lyapunav.training.xla), which change results in
#: the last bits; without this, whether a worker's JAX started with them depended on which test
#: ran first there, and a training killed in a subprocess and resumed in the worker (a test of
#: bit-identical weights) could compute with different flags than its reference.
os.environ.setdefault("XLA_FLAGS", "")


#: Seconds (on a 2-core machine) that a test marked ``slow`` takes, for the placement below.
SLOW_TEST_COST = 100.0


def pytest_collection_modifyitems(config, items) -> None:
    """Order the tests so that no expensive module fixture is built twice, and the long tests
    start first.

    pytest-xdist's work stealing hands each worker a contiguous share of this order at the start
    (the first of N workers the first ``len // N`` tests, the next ``rest // (N - 1)``, and so on)
    and later steals from the ends of the shares. The ``slow`` tests and the modules marked
    ``shared_setup(cost, group)`` (a module fixture of about ``cost`` seconds; the modules of
    one ``group`` share a fixture of the session) therefore go to the
    beginnings of the shares, spread over the workers by their cost, each group whole, so that
    a module's fixture is built on one worker only and the long ones run while the other workers
    run the rest. Without xdist the order is the same with one share.
    """
    workers = max(int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")), 1)
    groups: dict[str, list] = {}
    costs: dict[str, float] = {}
    counted: set[tuple[str, str]] = set()
    rest = []
    for item in items:
        slow, shared = item.get_closest_marker("slow"), item.get_closest_marker("shared_setup")
        if slow is None and shared is None:
            rest.append(item)
            continue
        group = item.nodeid if slow else shared.kwargs.get("group", str(item.path))
        groups.setdefault(group, []).append(item)
        if slow or (group, str(item.path)) not in counted:  # a module's cost once
            counted.add((group, str(item.path)))
            cost = SLOW_TEST_COST if slow else float(shared.kwargs.get("cost", 0.0))
            costs[group] = costs.get(group, 0.0) + cost
    heads: list[list] = [[] for _ in range(workers)]
    loads = [0.0] * workers
    for group in sorted(groups, key=lambda name: -costs[name]):
        lightest = loads.index(min(loads))
        heads[lightest].extend(groups[group])
        loads[lightest] += costs[group]
    items[:] = _shares(heads, rest, len(items))


def _shares(heads: list[list], rest: list, total: int) -> list:
    """The order whose xdist shares begin with ``heads`` and are filled up with ``rest``."""
    order: list = []
    for index, head in enumerate(heads):
        size = (total - len(order)) // (len(heads) - index)
        fill = max(size - len(head), 0) if index < len(heads) - 1 else len(rest)
        order.extend(head)
        order.extend(rest[:fill])
        del rest[:fill]
    return order + rest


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
