"""The preset option ``inputs.heading = "ignored"``: networks whose heading weights start at zero
and stay there, so that the agent moves alike from every start heading (Eqs. 4-8: the heading
does not constrain the motion), saved as an ordinary agent file."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import pytest

from lyapunav import Scenario, analyze, load_agent
from lyapunav.agent import Agent
from lyapunav.errors import PresetError
from lyapunav.networks import HEADING_INPUT, reads_heading, without_heading
from lyapunav.training import train_from
from lyapunav.training.ddpg import DDPG
from lyapunav.training.presets import Preset
from lyapunav.training.replay import TERMINAL

SHIPPED = Path(__file__).parents[2] / "agents" / "stable-direction"
SMALL = {
    "agent.experience_buffer_length": 2000,
    "agent.mini_batch_size": 16,
    "training.max_steps_per_episode": 60,
    "training.starts": "area",
}


def heading_rows(learner) -> list[np.ndarray]:
    """The heading input's weights of the first layers of every network and target."""
    networks = (learner.actor, learner.target_actor, learner.critic, learner.target_critic)
    networks += (learner.twin_critic, learner.target_twin_critic)
    rows = [
        network["ActorFC1" if "ActorFC1" in network else "fc1"]["kernel"] for network in networks
    ]
    return [np.asarray(kernel)[..., HEADING_INPUT, :] for kernel in rows]


def one_agent(tree):
    return jax.tree_util.tree_map(lambda leaf: leaf[0], tree)


def test_the_heading_weights_start_at_zero_and_stay_there():
    """td3 (twin critics, the direction encoding), the heading ignored: zero in the actor, both
    critics and their targets at the start and after gradient steps that move every other
    weight; the observed heading (Tables 1-2) starts with Glorot weights as every input."""
    preset = Preset.shipped("td3").with_overrides({**SMALL, "inputs.heading": "ignored"})
    ddpg = DDPG(preset, Scenario.paper())
    first = one_agent(ddpg.init_population([0, 1]).learner)
    update = jax.jit(ddpg.update)
    learner = first
    for key in range(3):
        batch = jax.random.uniform(jax.random.key(key), (16, 11), minval=0.5, maxval=10.0)
        learner, _ = update(learner, batch.at[:, TERMINAL].set(0.0), None, jax.random.key(key))
    for rows in (heading_rows(first), heading_rows(learner)):
        assert all(np.array_equal(row, np.zeros_like(row)) for row in rows)
    for name, layer in (("actor", "ActorFC1"), ("critic", "fc1"), ("twin_critic", "fc1")):
        before = np.asarray(getattr(first, name)[layer]["kernel"])
        after = np.asarray(getattr(learner, name)[layer]["kernel"])
        assert np.delete(after != before, HEADING_INPUT, axis=0).mean() > 0.5, name
    observed = DDPG(
        Preset.shipped("td3").with_overrides({**SMALL, "inputs.heading": "observed"}),
        Scenario.paper(),
    )
    assert reads_heading(one_agent(observed.init_population([0]).learner).actor)


def test_a_heading_blind_agent_is_judged_alike_at_every_heading():
    """The shipped agent with its heading weights zeroed: each heading of the sweep gives the
    analysis at theta0 = 0 exactly (trajectories, outcomes, violating starts)."""
    shipped = load_agent(SHIPPED)
    blind = Agent(
        without_heading(shipped.actor_params),
        without_heading(shipped.critic_params),
        shipped.scenario,
        networks=shipped.networks,
    )
    assert reads_heading(shipped.actor_params) and not reads_heading(blind.actor_params)
    single = analyze(blind, grid_step=0.5, progress=False)
    sweep = analyze(blind, grid_step=0.5, headings=4, progress=False).headings
    # the agent as shipped reads the heading: its sweep differs from heading to heading
    differ = analyze(shipped, grid_step=0.5, headings=4, progress=False).headings.final_state
    assert any(not np.array_equal(differ[k], differ[0]) for k in range(1, 4))
    for k in range(4):
        np.testing.assert_array_equal(sweep.value_end[k], single.value_end)
        np.testing.assert_array_equal(sweep.outcome[k], single.outcome)
        np.testing.assert_array_equal(sweep.final_state[k][..., :2], single.final_state[..., :2])


def test_an_agent_that_reads_the_heading_cannot_be_trained_on_ignoring_it(tmp_path):
    with pytest.raises(
        PresetError,
        match=r"agent\.json: key 'networks': inputs\.heading = ignored, but the agent reads",
    ):
        train_from(SHIPPED, out=tmp_path / "run", overrides={"inputs.heading": "ignored"})
    assert not (tmp_path / "run").exists()
