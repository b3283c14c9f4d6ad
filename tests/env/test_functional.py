"""The functional environment as Gymnasium's FuncEnv: Gymnasium's own wrappers run it, and a
PureJaxRL-style ``lax.scan`` rollout over it (the README's example) is the Gymnasium env's."""

from __future__ import annotations

import math

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.envs.functional_jax_env import FunctionalJaxEnv, FunctionalJaxVectorEnv
from gymnasium.experimental.functional import FuncEnv

import lyapunav
from lyapunav import dynamics
from lyapunav.env import NavigationFunctional

# -- the README's example ------------------------------------------------------------------------
env = NavigationFunctional()  # Gymnasium's FuncEnv: initial, transition, observation, reward, ...
NUM_ENVS, STEPS = 64, 120


def policy(observation):  # steer at the target (12, 12); an actor's apply goes here
    return jnp.arctan2(12.0 - observation[..., 1], 12.0 - observation[..., 0])[..., None]


@jax.jit
def rollout(key):
    """STEPS steps of NUM_ENVS environments in one program, each reset when its episode ends."""

    def one_step(carry, key):
        state, elapsed = carry
        action = policy(env.observation(state))
        next_state = env.transition(state, action)
        reward = env.reward(state, action, next_state)
        done = env.terminal(next_state) | (elapsed + 1 >= env.max_episode_steps)
        fresh = jax.vmap(env.initial)(jax.random.split(key, NUM_ENVS))
        state = jnp.where(done[:, None], fresh, next_state)
        return (state, jnp.where(done, 0, elapsed + 1)), (reward, done)

    start_key, key = jax.random.split(key)
    start = jax.vmap(env.initial)(jax.random.split(start_key, NUM_ENVS))
    carry = (start, jnp.zeros(NUM_ENVS, jnp.int32))
    _, (rewards, dones) = jax.lax.scan(one_step, carry, jax.random.split(key, STEPS))
    return start, rewards, dones  # (NUM_ENVS, 3), (STEPS, NUM_ENVS), (STEPS, NUM_ENVS)


# ------------------------------------------------------------------------------------------------


def test_the_scan_rollout_is_the_gymnasium_envs():
    start, rewards, dones = rollout(jax.random.key(0))
    assert rewards.shape == dones.shape == (STEPS, NUM_ENVS)
    assert bool(dones.any())  # some episodes ended (steer-to-target collides behind blocks)
    single = gym.make(lyapunav.ENV_ID)
    for index in range(3):  # each env's first episode, stepped by the Gymnasium env
        observation, _ = single.reset(options={"state": np.asarray(start[index])})
        for step in range(STEPS):
            observation, reward, terminated, truncated, _ = single.step(policy(observation))
            assert reward == pytest.approx(float(rewards[step, index]), rel=1e-5)
            assert terminated or truncated or not dones[step, index]
            if terminated or truncated:
                assert dones[step, index]
                break


def test_a_func_env_that_gymnasiums_wrapper_runs():
    functional = NavigationFunctional()
    assert isinstance(functional, FuncEnv)
    functional.transform(jax.jit)
    wrapped = FunctionalJaxEnv(functional)
    assert wrapped.action_space == gym.make(lyapunav.ENV_ID).action_space
    observation, info = wrapped.reset(seed=3)
    assert wrapped.observation_space.contains(np.asarray(observation))
    assert info["obstacle_distance"] > functional.scenario.collision_distance
    wrapped.state = jnp.float32([6.0, 6.0, 0.0])
    observation, reward, terminated, truncated, info = wrapped.step(np.float32([0.3]))
    expected = dynamics.step(functional.scenario, jnp.float32([6.0, 6.0, 0.0]), 0.3)
    np.testing.assert_allclose(observation[:3], expected, rtol=1e-6)
    assert reward == pytest.approx(float(dynamics.reward(functional.scenario, expected[:2])))
    assert (terminated, truncated, bool(info["collision"])) == (False, False, False)
    wrapped.state = jnp.float32([4.0, 5.0, 0.0])  # 0.5 m left of the (5, 5) block
    *_, terminated, _, info = wrapped.step(np.float32([4.0]))  # clipped to pi: away from it
    assert not terminated and float(info["obstacle_distance"]) == pytest.approx(0.6)
    *_, terminated, _, info = wrapped.step(np.float32([0.0]))
    *_, terminated, _, info = wrapped.step(np.float32([0.0]))  # 0.4 m: collision
    assert terminated and bool(info["collision"])


def test_gymnasiums_vector_wrapper_runs_it_with_autoreset():
    functional = NavigationFunctional()
    functional.transform(jax.jit)  # as Gymnasium's own JAX envs do; the wrapper adds vmap
    wrapped = FunctionalJaxVectorEnv(functional, num_envs=4, max_episode_steps=2)
    observations, _ = wrapped.reset(seed=0)
    assert observations.shape == (4, 4)
    wrapped.state = jnp.tile(jnp.float32([7.0, 7.0, 0.0]), (4, 1))
    for step in range(3):  # back and forth in the free spot until the time limit
        action = np.full((4, 1), 0.0 if step % 2 == 0 else math.pi, np.float32)
        observations, rewards, terminated, truncated, _ = wrapped.step(action)
        assert observations.shape == (4, 4) and rewards.shape == (4,)
        assert not bool(terminated.any())
        assert bool(truncated.all()) == (step == 1)  # then reset by the wrapper, at step 2


def test_normalized_actions_map_onto_radians():
    normalized = NavigationFunctional(normalized_actions=True)
    assert normalized.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    state = jnp.float32([[6.0, 6.0, 0.0], [7.0, 7.0, 1.0]])
    np.testing.assert_allclose(
        normalized.transition(state, jnp.float32([[0.5], [-2.0]])),
        env.transition(state, jnp.float32([[math.pi / 2], [-math.pi]])),
        rtol=1e-6,
    )
