"""The agent shipped in agents/stable-every-heading: stable at every heading, and the
counterexample search finds nothing; what the README says of it holds.

It was made by ``benchmarks/guided_training.py --seeds 1`` (README, Stability-guided training):
150,000 steps of ``td3`` (which ignores the heading: ``inputs.heading``), then ``improve`` on its
own schedule. This test reruns the paper's analysis on it (0.1 m grid, n = 200, the reward as the
value, exact start classes) at 8 start headings under the strict conventions and at theta0 = 0
under the paper's, and the search of ``lyapunav falsify --budget 20000`` over (x, y, theta). Any
change to the dynamics, the reward, the analysis, the search or the agent files that changes
these verdicts fails here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lyapunav import analyze, load_agent
from lyapunav.analysis.options import AnalysisOptions, search_heading
from lyapunav.networks import reads_heading

AGENT = Path(__file__).resolve().parents[1] / "agents" / "stable-every-heading"


@pytest.fixture(scope="module")
def agent():
    return load_agent(AGENT)


def test_it_ignores_the_heading(agent):
    assert agent.metadata["preset"]["inputs"]["heading"] == "ignored"
    assert agent.networks.action_encoding == "direction"
    assert not reads_heading(agent.actor_params, agent.critic_params)


def test_stable_at_8_headings_under_the_strict_conventions(agent):
    result = analyze(agent, grid_step=0.1, horizon=200, headings=8, progress=False)
    assert result.conventions == "strict" and result.headings.count == 8
    assert result.statistics["counted"] == 16434 and result.statistics["violating"] == 0
    assert result.stable
    sweep = result.headings
    assert not sweep.violating.any()
    # every feasible (position, heading) start ends at the goal: 8 x 16,455
    assert sweep.outcomes() == {"none": 0, "goal": 8 * 16455, "exit": 0, "collision": 0}
    # each heading judged alike (the agent does not read it), and well below 0
    assert np.all(sweep.value_end == sweep.value_end[0])
    increments = sweep.lyapunov_increment[sweep.counted]
    assert increments.max() < -100.0


def test_stable_under_the_papers_conventions(agent):
    result = analyze(agent, grid_step=0.1, horizon=200, conventions="paper", progress=False)
    assert result.stable and result.statistics["counted"] == 19860


def test_the_counterexample_search_finds_none(agent):
    """``lyapunav falsify AGENT --budget 20000``: seeded from the 0.5 m grid, over (x, y,
    theta)."""
    options = AnalysisOptions(grid_step=0.5, counterexamples=20000, **search_heading(None))
    result = analyze(agent, options=options)
    search = result.counterexamples
    assert search.parameters["theta"] is None  # the heading searched too
    assert search.evaluated == 20000 and not search.found
    assert search.best_increment < 0
