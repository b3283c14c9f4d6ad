"""The stable agent shipped in agents/stable-direction: what the README says of it holds.

It was trained with the ``direction`` preset and ``improve`` (README, Stability-guided training).
This test reruns the paper's analysis on it (0.1 m grid, n = 200, theta0 = 0, the reward as the
value) under both conventions (SPEC.md). Under ``paper`` (Figure 4 literally) it is stable. Under
``strict``, with the exact start classes, it breaks Eq. 19 at one start, (8.1, 6.2), exactly
0.5 m from the block corner (8.5, 6.5): float32 had called that start infeasible, and from it
the agent collides on its first step. It meets the navigation objectives. Any change to the
dynamics, the reward, the analysis or the agent files that changes these verdicts fails here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lyapunav import load_agent
from lyapunav.analysis.analyze import analyze
from lyapunav.analysis.compare import NAVIGATION_THRESHOLD
from lyapunav.rollout import OUTCOMES

AGENT = Path(__file__).resolve().parents[1] / "agents" / "stable-direction"


@pytest.fixture(scope="module")
def analysis():
    agent = load_agent(AGENT)
    return agent, analyze(agent, grid_step=0.1, horizon=200, progress=False)


def test_one_start_breaks_eq_19_under_the_strict_conventions(analysis):
    agent, result = analysis
    assert agent.networks.action_encoding == "direction"
    statistics = result.statistics
    assert result.conventions == "strict"
    assert statistics["counted"] == 16434
    assert statistics["starts"] - statistics["infeasible"] == 16455
    assert not result.stable and statistics["violating"] == 1
    violating = np.argwhere(result.violating)
    assert violating.shape == (1, 2)
    row, column = violating[0]
    assert (result.x[column], result.y[row]) == pytest.approx((8.1, 6.2))
    assert result.outcome[row, column] == OUTCOMES.index("collision")
    # every other counted start decreases well below 0
    others = result.lyapunov_increment[result.counted & ~result.violating]
    assert others.max() < -1.0


def test_stable_under_the_papers_conventions():
    result = analyze(load_agent(AGENT), grid_step=0.1, horizon=200, conventions="paper")
    assert result.conventions == "paper"
    assert result.stable and result.statistics["violating"] == 0


def test_the_shipped_agent_navigates_with_one_collision(analysis):
    agent, result = analysis
    outcomes = result.statistics["outcomes_all_feasible"]
    feasible = sum(outcomes.values())
    assert feasible == 16455
    assert outcomes["collision"] == 1
    assert (outcomes["goal"] + outcomes["exit"]) / feasible >= NAVIGATION_THRESHOLD
    # what improve judged when it saved the agent, under the earlier float32 start classes
    assert agent.metadata["judging"]["verdict"] == "stable"


def test_the_shipped_agent_can_be_trained_further():
    """Its preset is a valid preset of this version (train --from and improve continue it)."""
    from lyapunav.training.presets import Preset

    preset = Preset.from_dict(load_agent(AGENT).metadata["preset"])
    assert preset.inputs.action_encoding == "direction"
    assert preset.critic.hidden_units == 64
