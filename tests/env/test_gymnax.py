"""The functional environment as a gymnax ``Environment``: its steps are the Gymnasium env's (the
same starts, rewards, terminations, truncations at the step limit and auto-resets), it compiles
and batches over keys, and JAX trainers written against gymnax run on it unchanged (the README's
example, a PureJaxRL-style training loop, rejax's TD3 where rejax is installed)."""

from __future__ import annotations

import math

import flax.linen as nn
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import lyapunav

environment = pytest.importorskip("gymnax.environments.environment")
gymnax_env = pytest.importorskip("lyapunav.env.gymnax_env")
NavigationGymnax = gymnax_env.NavigationGymnax

FIVE_VALUES = pytest.mark.skipif(
    not gymnax_env.LEGACY_STEP,
    reason="written against gymnax 0.0.x's five-value step, the one the gymnax extra installs",
)

# -- the README's example ------------------------------------------------------------------------
env = NavigationGymnax()  # gymnax's Environment: reset(key, params), step(key, state, ...)
params = env.default_params.replace(max_steps_in_episode=100)  # truncate after 100 steps
NUM_ENVS, STEPS = 16, 150


def policy(observation):  # steer at the target (12, 12); an actor's apply goes here
    return jnp.arctan2(12.0 - observation[..., 1], 12.0 - observation[..., 0])[..., None]


@jax.jit
def rollout(key):
    """STEPS steps of NUM_ENVS environments in one program; gymnax restarts an ended episode in
    the step that ends it (``info["final_observation"]`` is what the step reached)."""
    reset = jax.vmap(env.reset, in_axes=(0, None))
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def one_step(carry, key):
        observation, state = carry
        keys = jax.random.split(key, NUM_ENVS)
        observation, state, reward, *_, info = step(keys, state, policy(observation), params)
        return (observation, state), (observation, reward, info)

    reset_key, key = jax.random.split(key)
    start, state = reset(jax.random.split(reset_key, NUM_ENVS), params)
    _, (observations, rewards, infos) = jax.lax.scan(
        one_step, (start, state), jax.random.split(key, STEPS)
    )
    return start, observations, rewards, infos  # (NUM_ENVS, 4), (STEPS, NUM_ENVS, ...), ...


# ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rolled_out():
    return jax.tree.map(np.asarray, rollout(jax.random.key(0)))


def test_the_interface_is_gymnaxs():
    assert isinstance(env, environment.Environment)
    gymnasium_env = gym.make(lyapunav.ENV_ID)
    action_space, observation_space = env.action_space(params), env.observation_space(params)
    assert action_space.shape == (1,) and env.num_actions == 1
    assert (action_space.low, action_space.high) == (-math.pi, math.pi)
    np.testing.assert_array_equal(observation_space.low, gymnasium_env.observation_space.low)
    np.testing.assert_array_equal(observation_space.high, gymnasium_env.observation_space.high)
    assert env.name == lyapunav.ENV_ID
    assert env.default_params.max_steps_in_episode == 1000  # Table 4
    normalized = NavigationGymnax(normalized_actions=True)
    assert (normalized.action_space().low, normalized.action_space().high) == (-1.0, 1.0)
    observation, state = env.reset(jax.random.key(1), params)
    assert bool(observation_space.contains(observation))
    assert int(state.time) == 0 and bool(
        env.state_space(params).spaces["vehicle"].contains(state.vehicle)
    )
    assert not bool(env.is_terminal(state, params))


def test_the_steps_are_the_gymnasium_envs(rolled_out):
    """Each env's whole rollout, episode after episode, stepped by the Gymnasium env (made with
    the same step limit, restarted where gymnax restarted: the observation begins with the
    vehicle): the same observations, rewards, terminations, truncations and infos."""
    start, observations, rewards, infos = rolled_out
    terminated, truncated = infos["terminated"], infos["truncated"]
    assert terminated.any() and truncated.any()  # steer-to-target collides behind the blocks
    single = gym.make(lyapunav.ENV_ID, max_episode_steps=params.max_steps_in_episode)
    checked = {"terminated": 0, "truncated": 0}
    for index in range(6):
        observation, _ = single.reset(options={"state": start[index, :3]})
        np.testing.assert_allclose(observation, start[index], rtol=1e-6)
        for step in range(STEPS):
            observation, reward, ended, cut, info = single.step(policy(observation))
            assert reward == pytest.approx(float(rewards[step, index]), rel=1e-5, abs=1e-6)
            assert (ended, cut) == (terminated[step, index], truncated[step, index])
            reached = infos["final_observation"][step, index]
            np.testing.assert_allclose(observation, reached, rtol=1e-5, atol=1e-5)
            assert info["outcome"] == (
                "collision"
                if infos["collision"][step, index]
                else "exit"
                if infos["exit"][step, index]
                else None
            )
            assert info["goal"] == infos["goal"][step, index]
            assert info["target_distance"] == pytest.approx(
                float(infos["target_distance"][step, index]), rel=1e-5, abs=1e-6
            )
            if ended or cut:  # gymnax restarted it: the new episode's start is in its observation
                checked["terminated" if ended else "truncated"] += 1
                observation, _ = single.reset(options={"state": observations[step, index, :3]})
                np.testing.assert_allclose(observation, observations[step, index], rtol=1e-6)
            else:
                np.testing.assert_array_equal(observations[step, index], reached)
    assert min(checked.values()) > 0, checked


def test_an_ended_episode_restarts_in_the_same_step():
    """gymnax's auto-reset: the state and the observation after an ending step are those of
    ``reset_env`` with the step's reset key; the reached observation is in the info."""
    observation, state = env.reset_to(jnp.float32([2.0, 0.58, 0.0]))  # 0.58 m above (2, 0)
    key = jax.random.key(7)
    out = env.step(key, state, jnp.float32([-math.pi / 2]), params)  # down, into the border
    info = out[-1]
    assert bool(info["terminated"]) and bool(info["collision"]) and not bool(info["truncated"])
    fresh_observation, fresh_state = env.reset(jax.random.split(key)[1], params)  # reset_env
    np.testing.assert_array_equal(out[0], fresh_observation)
    np.testing.assert_array_equal(out[1].vehicle, fresh_state.vehicle)
    assert int(out[1].time) == 0
    np.testing.assert_allclose(info["final_observation"][:2], [2.0, 0.48], atol=1e-6)
    if gymnax_env.LEGACY_STEP:  # (obs, state, reward, done, info)
        assert bool(out[3])
    else:  # (obs, state, reward, terminated, truncated, info)
        assert bool(out[3]) and not bool(out[4])


def test_it_truncates_at_the_step_limit_and_restarts():
    short = params.replace(max_steps_in_episode=3)
    observation, state = env.reset_to(jnp.float32([6.0, 6.0, 0.0]))
    for step in range(1, 4):
        observation, state, *_, info = env.step(
            jax.random.key(step), state, policy(observation), short
        )
        assert bool(info["truncated"]) == (step == 3) and not bool(info["terminated"])
    assert int(state.time) == 0  # a new episode
    assert bool(env.is_truncated(state.replace(time=jnp.int32(3)), short))


def test_it_compiles_and_batches_over_keys(rolled_out):
    """The README's rollout (jit, vmap over the environments' keys, scan over steps) starts and
    steps each environment as one unbatched call does with that environment's keys."""
    start, observations, rewards, infos = rolled_out
    assert len({tuple(row) for row in start}) > NUM_ENVS // 2  # different starts
    observation_space = env.observation_space(params)
    assert all(bool(observation_space.contains(row)) for row in observations[:, 3])
    reset_key, key = jax.random.split(jax.random.key(0))
    index = 5
    observation, state = env.reset(jax.random.split(reset_key, NUM_ENVS)[index], params)
    np.testing.assert_array_equal(start[index], observation)
    step_key = jax.random.split(jax.random.split(key, STEPS)[0], NUM_ENVS)[index]
    out = env.step(step_key, state, policy(observation), params)
    np.testing.assert_allclose(observations[0, index], out[0], rtol=1e-6)
    assert float(rewards[0, index]) == pytest.approx(float(out[2]), rel=1e-6)


# -- a PureJaxRL-style trainer, as it would be written for any gymnax environment -----------------


class Actor(nn.Module):
    @nn.compact
    def __call__(self, obs):
        return math.pi * jnp.tanh(nn.Dense(1)(nn.relu(nn.Dense(16)(obs))))


class Critic(nn.Module):
    @nn.compact
    def __call__(self, obs, action):
        x = nn.relu(nn.Dense(16)(jnp.concatenate([obs, action], -1)))
        return nn.Dense(1)(x)[..., 0]


def make_train(env, env_params, num_envs=16, num_updates=8, gamma=0.99, tau=0.01):
    """DDPG without a replay buffer: each update steps the ``num_envs`` environments once and
    learns from those transitions (actor and critic in one gradient step), a ``lax.scan`` over
    updates."""
    actor, critic, optimizer = Actor(), Critic(), optax.adam(1e-3)

    def train(rng):
        rng, actor_key, critic_key, reset_key = jax.random.split(rng, 4)
        reset_keys = jax.random.split(reset_key, num_envs)
        obsv, env_state = jax.vmap(env.reset, in_axes=(0, None))(reset_keys, env_params)
        nets = (
            actor.init(actor_key, obsv),
            critic.init(critic_key, obsv, jnp.zeros((num_envs, 1))),
        )

        def _update_step(runner_state, unused):
            nets, targets, opt_state, env_state, obs, rng = runner_state
            rng, noise_key, step_key = jax.random.split(rng, 3)
            noise = 0.3 * jax.random.normal(noise_key, (num_envs, 1))
            action = actor.apply(nets[0], obs) + noise
            keys = jax.random.split(step_key, num_envs)
            obsv, env_state, reward, done, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                keys, env_state, action, env_params
            )
            next_obs, terminated = info["final_observation"], info["terminated"]

            def loss(nets):
                actor_params, critic_params = nets
                next_q = critic.apply(targets[1], next_obs, actor.apply(targets[0], next_obs))
                target = reward + gamma * (1.0 - terminated) * next_q
                critic_loss = jnp.mean((critic.apply(critic_params, obs, action) - target) ** 2)
                frozen = jax.lax.stop_gradient(critic_params)
                actor_loss = -jnp.mean(critic.apply(frozen, obs, actor.apply(actor_params, obs)))
                return critic_loss + actor_loss, jnp.stack([actor_loss, critic_loss])

            (_, losses), grads = jax.value_and_grad(loss, has_aux=True)(nets)
            updates, opt_state = optimizer.update(grads, opt_state)
            nets = optax.apply_updates(nets, updates)
            targets = optax.incremental_update(nets, targets, tau)
            runner_state = (nets, targets, opt_state, env_state, obsv, rng)
            return runner_state, (losses, reward.mean())

        runner_state = (nets, nets, optimizer.init(nets), env_state, obsv, rng)
        runner_state, metrics = jax.lax.scan(_update_step, runner_state, None, num_updates)
        return {"runner_state": runner_state, "metrics": metrics}

    return train


@FIVE_VALUES
def test_a_purejaxrl_style_trainer_runs_on_it():
    out = jax.jit(make_train(env, env.default_params))(jax.random.key(0))  # vmap it over seeds
    losses, mean_rewards = jax.device_get(out["metrics"])
    assert losses.shape == (8, 2) and mean_rewards.shape == (8,)
    assert np.isfinite(losses).all() and (mean_rewards > 0).all()
    nets, targets = jax.device_get(out["runner_state"][:2])  # targets lag once the nets move
    pairs = zip(jax.tree.leaves(nets), jax.tree.leaves(targets), strict=True)
    moved = [(net != target).any() for net, target in pairs]
    assert all(moved) and len(moved) == 8


@FIVE_VALUES
@pytest.mark.slow
def test_rejax_trains_on_it():
    rejax = pytest.importorskip("rejax")
    algo = rejax.TD3.create(
        env=env,
        env_params=params,
        total_timesteps=256,
        eval_freq=256,
        fill_buffer=64,
        batch_size=32,
        buffer_size=1024,
        skip_initial_evaluation=True,
    )
    algo = algo.replace(eval_callback=lambda algo, train_state, rng: jnp.zeros(()))
    train_state, _ = jax.jit(algo.train)(jax.random.key(0))
    assert int(train_state.global_step) == 256
    assert bool(jnp.isfinite(train_state.replay_buffer.data.reward).all())
