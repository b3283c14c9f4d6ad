"""Fixtures of the analysis tests: one small analysis on the paper's map, shared."""

from __future__ import annotations

import pytest

from lyapunav import Scenario, analyze
from lyapunav.policies import SteerToTarget


@pytest.fixture(scope="session")
def paper_coarse():
    """SteerToTarget on the paper map, 1 m grid, n = 50 (shared by several tests)."""
    return analyze(SteerToTarget(), Scenario.paper(), grid_step=1.0, horizon=50)
