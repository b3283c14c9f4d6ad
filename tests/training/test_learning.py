"""The learning test: ``tuned`` learns to reach the goal on an obstacle-free map.

Starts: the 121 integer positions x, y in 0..10 with theta0 = 0, 200 steps
(:func:`lyapunav.simulate`). An untrained agent reaches the goal (passes within the goal radius:
``reached_goal``) from few of them; after ``tuned``'s budget (150,000 steps), a trained agent must
reach it from at least 80%. Most of ``tuned``'s agents then drive on and leave the area, so their
outcome (how the rollout ended, SPEC.md) is ``exit``: reaching the goal is what ``tuned`` learns;
staying at it is what the ``wide`` preset adds (README).

DDPG with the paper's 10-unit critic varies from seed to seed (measured with
benchmarks/preset_outcomes.py: about three seeds in four give a ``best`` agent above 80%), so
two seeds train together, as ``lyapunav train --seeds 2`` does, and the better one counts.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

import lyapunav
from lyapunav.guided import runs

SEEDS = 2
THRESHOLD = 0.8


def integer_starts() -> np.ndarray:
    xs = np.arange(0.0, 11.0)
    grid = np.stack(np.meshgrid(xs, xs, indexing="ij"), axis=-1).reshape(-1, 2)
    return np.concatenate([grid, np.zeros((len(grid), 1))], axis=1).astype(np.float32)


def goal_fraction(agent, scenario) -> float:
    """The share of the integer starts from which the agent passes within the goal radius."""
    return float(np.mean(lyapunav.simulate(agent, integer_starts(), 200, scenario).reached_goal))


@pytest.mark.slow
def test_tuned_learns_to_reach_the_goal_on_an_open_field(open_field, tmp_path):
    result = runs.train(
        "tuned",
        open_field,
        out=tmp_path / "run",
        seeds=SEEDS,
        overrides={"agent.experience_buffer_length": 150_000},  # the whole budget
        chunk_steps=5000,
        checkpoint_every=0,
        tensorboard=False,
    )
    networks = result.load(0).networks
    actor, critic = networks.init(jax.random.key(0))
    untrained = lyapunav.Agent(actor, critic, open_field, networks=networks)
    assert goal_fraction(untrained, open_field) < THRESHOLD
    assert [agent.total_steps for agent in result.agents] == [150_000] * SEEDS
    fractions = {
        (seed, kind): goal_fraction(result.load(seed, kind), open_field)
        for seed in range(SEEDS)
        for kind in ("last", "best")
    }
    assert max(fractions.values()) >= THRESHOLD, fractions
