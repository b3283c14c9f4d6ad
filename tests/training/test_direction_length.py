"""The actor's direction length term (``agent.direction_length_weight``,
lyapunav.training.update): the term as defined, the action unchanged, the lengths pulled to 1 by
gradient steps, and the preset rule that it needs the direction
encoding."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lyapunav import Scenario
from lyapunav.errors import PresetError
from lyapunav.training.ddpg import DDPG
from lyapunav.training.presets import Preset
from lyapunav.training.replay import OBSERVATION, TERMINAL

SMALL = {
    "agent.experience_buffer_length": 2000,
    "agent.mini_batch_size": 64,
    "training.max_steps_per_episode": 60,
}


def trainer(weight: float) -> DDPG:
    overrides = {**SMALL, "agent.direction_length_weight": weight}
    return DDPG(Preset.shipped("td3").with_overrides(overrides), Scenario.paper())


def fresh_learner(ddpg: DDPG):
    """Glorot networks and their optimizer states (without a population's compile)."""
    actor, critic = ddpg.networks.init(jax.random.key(0), heading=False)
    twin = ddpg.networks.init(jax.random.key(1), heading=False)[1]
    return ddpg.gradient_step.learner(actor, critic, twin)


def batch_of(key: int) -> jnp.ndarray:
    batch = jax.random.uniform(jax.random.key(key), (64, 11), minval=0.5, maxval=13.5)
    return batch.at[:, TERMINAL].set(0.0)


def lengths(ddpg: DDPG, actor, observation) -> np.ndarray:
    """|(u, v)| of ActorFC3's outputs, from the layer's own weights (independently of the
    networks' functions): relu layers, then the 2-output dense layer."""
    scaling = ddpg.networks.scaling
    hidden = (np.asarray(observation) - np.asarray(scaling.observation_offset)) / np.asarray(
        scaling.observation_scale
    )
    for layer in ("ActorFC1", "ActorFC2"):
        weights = actor[layer]
        hidden = np.maximum(hidden @ np.asarray(weights["kernel"]) + weights["bias"], 0.0)
    vector = hidden @ np.asarray(actor["ActorFC3"]["kernel"]) + actor["ActorFC3"]["bias"]
    return np.hypot(vector[:, 0], vector[:, 1])


def test_the_term_is_the_mean_squared_length_error_and_the_action_is_unchanged():
    ddpg = trainer(3.0)
    actor = fresh_learner(ddpg).actor
    observation = batch_of(0)[:, OBSERVATION]
    action, term = ddpg.gradient_step.action_and_length(actor, observation)
    expected = 3.0 * np.mean((lengths(ddpg, actor, observation) - 1.0) ** 2)
    np.testing.assert_allclose(float(term), expected, rtol=1e-5)
    assert expected > 0.1  # Glorot outputs are far from unit length
    reference = ddpg.networks.actor_apply(actor, observation)
    np.testing.assert_allclose(np.asarray(action), np.asarray(reference), atol=1e-6)


def test_gradient_steps_pull_the_lengths_to_one():
    ddpg = trainer(3.0)  # the same program as the test above
    learner = fresh_learner(ddpg)
    observation = batch_of(99)[:, OBSERVATION]
    before = np.mean(np.abs(lengths(ddpg, learner.actor, observation) - 1.0))
    update = jax.jit(ddpg.update)
    for key in range(200):
        learner, _ = update(learner, batch_of(key), None, jax.random.key(key), jnp.asarray(True))
    after = np.mean(np.abs(lengths(ddpg, learner.actor, observation) - 1.0))
    assert after < 0.5 * before


def test_the_term_needs_the_direction_encoding():
    with pytest.raises(PresetError, match="direction_length_weight.*action_encoding"):
        Preset.shipped("tuned").with_overrides({"agent.direction_length_weight": 1.0})
