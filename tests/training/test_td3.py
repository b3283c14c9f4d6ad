"""TD3's three changes to DDPG as preset options (lyapunav.training.update): twin critics with
the smaller target, target policy smoothing, and the delayed actor and target updates; and
several gradient steps per environment step."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lyapunav import Scenario
from lyapunav.training.ddpg import DDPG
from lyapunav.training.population import member
from lyapunav.training.presets import Preset
from lyapunav.training.replay import (
    ACTION,
    NEXT_OBSERVATION,
    OBSERVATION,
    REWARD,
    TERMINAL,
    buffer_sample,
)

SMALL = {
    "agent.experience_buffer_length": 2000,
    "agent.mini_batch_size": 16,
    "training.max_steps_per_episode": 60,
}


def trainer(**options) -> DDPG:
    return DDPG(Preset.shipped("tuned").with_overrides({**SMALL, **options}), Scenario.paper())


def one_agent(tree):
    return jax.tree_util.tree_map(lambda leaf: leaf[0], tree)


def leaves_equal(a, b) -> bool:
    return all(jax.tree_util.tree_leaves(jax.tree_util.tree_map(np.array_equal, a, b)))


def batch_of(key: int) -> jnp.ndarray:
    batch = jax.random.uniform(jax.random.key(key), (16, 11), minval=0.5, maxval=10.0)
    return batch.at[:, TERMINAL].set(0.0)


@pytest.fixture(scope="module")
def twin():
    ddpg = trainer(**{"agent.twin_critics": True})
    return ddpg, one_agent(ddpg.init_population([0, 1]).learner)


def test_ddpg_has_no_twin_critic():
    ddpg = trainer()
    learner = one_agent(ddpg.init_population([0, 1]).learner)
    assert learner.twin_critic == () and learner.twin_critic_optimizer == ()


def test_the_twin_critic_starts_elsewhere(twin):
    _, learner = twin
    assert not leaves_equal(learner.critic, learner.twin_critic)
    assert leaves_equal(learner.twin_critic, learner.target_twin_critic)


def test_twin_critics_learn_from_the_smaller_target_critic(twin):
    ddpg, learner = twin
    batch = batch_of(0)
    new, losses = jax.jit(ddpg.update)(learner, batch)
    apply = ddpg.networks.critic_apply
    next_observation = batch[:, NEXT_OBSERVATION]
    next_action = ddpg.networks.actor_apply(learner.target_actor, next_observation)
    smaller = jnp.minimum(
        apply(learner.target_critic, next_observation, next_action),
        apply(learner.target_twin_critic, next_observation, next_action),
    )
    gamma = ddpg.preset.agent.discount_factor
    target = batch[:, REWARD] + gamma * smaller
    prediction = apply(learner.critic, batch[:, OBSERVATION], batch[:, ACTION])
    expected = 0.5 * float(jnp.mean((prediction - target) ** 2))
    assert float(losses[0]) == pytest.approx(expected, rel=1e-5)
    # the two target critics differ, so the smaller one is not the first one's everywhere
    first = apply(learner.target_critic, next_observation, next_action)
    assert bool(jnp.any(smaller < first))
    # both critics learn, and both targets move by the soft update
    assert not leaves_equal(new.twin_critic, learner.twin_critic)
    assert not leaves_equal(new.target_twin_critic, learner.target_twin_critic)
    tau = ddpg.preset.agent.target_smooth_factor
    expected_target = jax.tree_util.tree_map(
        lambda t, o: tau * o + (1 - tau) * t, learner.target_twin_critic, new.twin_critic
    )
    for a, b in zip(
        jax.tree_util.tree_leaves(new.target_twin_critic),
        jax.tree_util.tree_leaves(expected_target),
        strict=True,
    ):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9)


def test_target_policy_smoothing_perturbs_the_target_action_within_the_clip():
    plain = trainer()
    learner = one_agent(plain.init_population([0, 1]).learner)
    batch = batch_of(1)
    _, reference = jax.jit(plain.update)(learner, batch)
    key = jax.random.key(7)
    # a clip of 0 leaves the target action as it is: the same losses as DDPG
    unclipped = trainer(**{"agent.target_policy_noise": 1.0, "agent.target_noise_clip": 0.0})
    _, same = jax.jit(unclipped.update)(learner, batch, None, key)
    np.testing.assert_array_equal(np.asarray(same), np.asarray(reference))
    smooth = trainer(**{"agent.target_policy_noise": 1.0, "agent.target_noise_clip": 0.3})
    update = jax.jit(smooth.update)
    _, smoothed = update(learner, batch, None, key)
    _, again = update(learner, batch, None, key)
    _, other = update(learner, batch, None, jax.random.key(8))
    assert float(smoothed[0]) != float(reference[0])  # the critic's target moved
    np.testing.assert_array_equal(np.asarray(smoothed), np.asarray(again))  # from the key
    assert float(other[0]) != float(smoothed[0])


def test_a_delayed_step_updates_the_critic_only():
    delayed = trainer(**{"agent.policy_delay": 2})
    learner = one_agent(delayed.init_population([0, 1]).learner)
    new, _ = jax.jit(delayed.update)(learner, batch_of(2), None, None, jnp.asarray(False))
    assert not leaves_equal(new.critic, learner.critic)
    for name in ("actor", "actor_optimizer", "target_actor", "target_critic"):
        assert leaves_equal(getattr(new, name), getattr(learner, name)), name
    moved, _ = jax.jit(delayed.update)(learner, batch_of(2), None, None, jnp.asarray(True))
    assert not leaves_equal(moved.actor, learner.actor)
    assert not leaves_equal(moved.target_critic, learner.target_critic)


def test_training_with_every_td3_option():
    """A population of the direction encoding trains with all three: the actor takes every
    second gradient step; the actions taken are directions in [-pi, pi)."""
    td3 = trainer(
        **{
            "agent.twin_critics": True,
            "agent.target_policy_noise": 0.2,
            "agent.policy_delay": 2,
            "inputs.action_encoding": "direction",
        }
    )
    state, log = td3.run(td3.init_population([0, 1]), 300)
    steps = np.asarray(state.record.gradient_steps)
    assert np.all(steps > 100) and bool(np.all(np.asarray(log.learned)[-1]))
    np.testing.assert_array_equal(steps, np.asarray(log.learned).sum(axis=0))
    assert np.all(np.isfinite(np.asarray(log.critic_loss)[np.asarray(log.learned)]))
    adam = lambda optimizer_state: np.asarray(optimizer_state[1].count)  # noqa: E731
    np.testing.assert_array_equal(adam(state.learner.critic_optimizer), steps)
    np.testing.assert_array_equal(adam(state.learner.twin_critic_optimizer), steps)
    np.testing.assert_array_equal(adam(state.learner.actor_optimizer), (steps + 1) // 2)
    assert not leaves_equal(state.learner.critic, state.learner.twin_critic)
    assert td3.networks.action_encoding == "direction"
    taken = np.asarray(state.buffer.data)[:, : int(state.buffer.size[0]), ACTION]
    assert np.all(taken >= -math.pi) and np.all(taken < math.pi)


def test_several_gradient_steps_per_environment_step(twin):
    """``agent.gradient_steps = 2``: two gradient steps, each on its own mini-batch (the first
    drawn with the step's key itself, as with one), where the agent learns; none elsewhere."""
    ddpg, _ = twin
    one = member(ddpg.init_population([0]), 0)
    rows = one.buffer.data.shape[0]
    data = jax.random.uniform(jax.random.key(3), one.buffer.data.shape, minval=0.5, maxval=10.0)
    buffer = one.buffer._replace(
        data=data.at[:, TERMINAL].set(0.0), size=jnp.asarray(rows, jnp.int32)
    )
    double = trainer(**{"agent.twin_critics": True, "agent.gradient_steps": 2})
    key = jax.random.key(5)
    fit = jax.jit(double.fit)
    learner, losses = fit(one.learner, buffer, one, key, jnp.asarray(True))
    expected = one.learner
    update = jax.jit(ddpg.update)
    for batch_key in (key, jax.random.fold_in(key, 2)):
        expected, expected_losses = update(expected, buffer_sample(buffer, batch_key, 16))
    close = jax.tree_util.tree_map(
        lambda a, b: np.allclose(a, b, rtol=1e-5, atol=1e-7), learner, expected
    )
    assert all(jax.tree_util.tree_leaves(close))
    np.testing.assert_allclose(np.asarray(losses), np.asarray(expected_losses), rtol=1e-5)
    assert int(learner.critic_optimizer[1].count) == int(one.learner.critic_optimizer[1].count) + 2
    kept, _ = fit(one.learner, buffer, one, key, jnp.asarray(False))
    assert leaves_equal(kept, one.learner)
