"""The learning test: the default preset learns to navigate the paper's map, from every seed.

Two seeds train together, as ``lyapunav train --seeds 2`` does, with the default preset
(``td3``) on the paper's scenario, for 100,000 environment steps each (a third of the
preset's budget). Each seed's ``last`` agent is then judged as ``benchmarks/preset_outcomes.py``
judges presets, on a 0.5 m grid at n = 200 (strict conventions, the outcome of how each rollout
ended, SPEC.md): it must end at the goal from at least 80% of the feasible starts. An untrained
agent ends there from almost none. Measured: 85.9% and 89.4% on one machine, 84.5% and 88.0%
on another (CPUs differ in the last bits of XLA's arithmetic, and a training's trajectory with
them, so the margin covers a fresh draw of both seeds); 76.3% and 79.4% after 60,000 steps, 84.8%
and 77.1% after 80,000. With the whole budget (300,000 steps) the preset's ``best-stable`` agents
reach the goal from 94.4-98.0% of the 0.1 m grid's feasible starts, 8 seeds of 8 (README).
"""

from __future__ import annotations

import jax
import pytest

import lyapunav
from lyapunav.guided import runs
from lyapunav.guided.tracking import TrackingSpec
from lyapunav.training.presets import DEFAULT_PRESET, Preset

SEEDS = 2
STEPS = 100_000
THRESHOLD = 0.80


def goal_share(agent, scenario) -> float:
    """The share of the feasible starts of a 0.5 m grid whose rollout ends at the goal."""
    result = lyapunav.analyze(agent, scenario, grid_step=0.5, horizon=200, progress=False)
    counts = result.statistics["outcomes_all_feasible"]
    return counts["goal"] / sum(counts.values())


@pytest.mark.slow
def test_the_default_preset_navigates_the_papers_map_from_every_seed(tmp_path):
    assert Preset.resolve(None).name == DEFAULT_PRESET == "td3"
    scenario = lyapunav.Scenario.paper()
    result = runs.train(
        None,  # the default preset
        scenario,
        out=tmp_path / "run",
        seeds=SEEDS,
        overrides={"training.max_total_steps": STEPS},
        chunk_steps=5000,
        checkpoint_every=0,
        tracking=TrackingSpec(every=0),
        tensorboard=False,
    )
    assert [agent.total_steps for agent in result.agents] == [STEPS] * SEEDS
    networks = result.load(0).networks
    actor, critic = networks.init(jax.random.key(0))
    untrained = lyapunav.Agent(actor, critic, scenario, networks=networks)
    assert goal_share(untrained, scenario) < 0.2
    shares = {seed: goal_share(result.load(seed, "last"), scenario) for seed in range(SEEDS)}
    assert min(shares.values()) >= THRESHOLD, shares
