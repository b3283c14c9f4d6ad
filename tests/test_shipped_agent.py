"""The stable agent shipped in agents/stable-direction: what the README says of it holds.

It was trained with the ``direction`` preset and ``improve`` (README, Stability-guided training).
This test reruns the paper's analysis on it (0.1 m grid, n = 200, theta0 = 0, the reward as the
value): stable, and it meets the navigation objectives without a single collision. Any change to
the dynamics, the reward, the analysis or the agent files that changes that verdict fails here.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from lyapunav import load_agent
from lyapunav.analysis.analyze import analyze
from lyapunav.analysis.compare import NAVIGATION_THRESHOLD

AGENT = Path(__file__).resolve().parents[1] / "agents" / "stable-direction"


@pytest.fixture(scope="module")
def analysis():
    agent = load_agent(AGENT)
    return agent, analyze(agent, grid_step=0.1, horizon=200, progress=False)


def test_the_shipped_agent_is_stable_on_the_papers_grid(analysis):
    agent, result = analysis
    assert agent.networks.action_encoding == "direction"
    statistics = result.statistics
    assert statistics["counted"] == 16422
    assert result.stable and statistics["violating"] == 0
    assert statistics["lyapunov_increment"]["max"]["value"] < -1.0  # every Delta L well below 0


def test_the_shipped_agent_navigates_without_collisions(analysis):
    agent, result = analysis
    outcomes = result.statistics["outcomes_all_feasible"]
    feasible = sum(outcomes.values())
    assert outcomes["collision"] == 0
    assert (outcomes["goal"] + outcomes["exit"]) / feasible >= NAVIGATION_THRESHOLD
    assert agent.metadata["judging"]["verdict"] == "stable"


def test_the_shipped_agent_can_be_trained_further():
    """Its preset is a valid preset of this version (train --from and improve continue it)."""
    from lyapunav.training.presets import Preset

    preset = Preset.from_dict(load_agent(AGENT).metadata["preset"])
    assert preset.inputs.action_encoding == "direction"
    assert preset.critic.hidden_units == 64
