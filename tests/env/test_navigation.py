"""The Gymnasium environment and the functional environment."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import gymnasium as gym
import jax
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lyapunav
from helpers import paper_data
from lyapunav import Scenario, dynamics
from lyapunav.env.navigation import NavigationEnv, NavigationFunctional, sample_start


def make(**kwargs):
    return gym.make(lyapunav.ENV_ID, **kwargs)


def test_registered_with_time_limit():
    spec = gym.spec(lyapunav.ENV_ID)
    assert spec.max_episode_steps == 1000
    env = make()
    assert isinstance(env.unwrapped, NavigationEnv)
    assert env.action_space == gym.spaces.Box(-math.pi, math.pi, (1,), np.float32)
    assert env.observation_space.shape == (4,)


def test_gymnasium_check_env():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the advice to normalise the action space to [-1, 1]
        check_env(make().unwrapped, skip_render_check=False)


def test_stable_baselines3_check_env():
    sb3_env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sb3_env_checker.check_env(make().unwrapped, warn=True)


def test_the_normalized_action_space_passes_both_checkers_without_a_warning():
    sb3_env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = make(normalized_actions=True)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
        sb3_env_checker.check_env(env.unwrapped, warn=True)


def test_a_normalized_action_steers_by_pi_times_it():
    plain, normalized = make(), make(normalized_actions=True)
    for action in (0.5, -1.0, 3.0):  # 3.0 is clipped to 1, i.e. pi
        plain.reset(options={"state": (6.0, 6.0, 0.0)})
        normalized.reset(options={"state": (6.0, 6.0, 0.0)})
        expected = plain.step([math.pi * min(action, 1.0)])[0]
        np.testing.assert_array_equal(normalized.step([action])[0], expected)


def test_reset_with_given_state_is_exact():
    env = make()
    obs, info = env.reset(seed=3, options={"state": (2.5, 3.0, 0.75)})
    np.testing.assert_array_equal(obs[:3], np.float32([2.5, 3.0, 0.75]))
    assert obs[3] == pytest.approx(math.hypot(9.5, 9.0), rel=1e-6)
    assert info["obstacle_distance"] == pytest.approx(2.5, rel=1e-6)


def test_reset_rejects_a_state_outside_the_bounds():
    env = make()
    with pytest.raises(ValueError, match="outside the observation bounds"):
        env.reset(options={"state": (30.0, 1.0, 0.0)})
    with pytest.raises(ValueError, match="three finite numbers"):
        env.reset(options={"state": (1.0, 1.0)})


def test_step_follows_the_dynamics():
    env = make()
    env.reset(options={"state": (6.0, 6.0, 0.0)})
    obs, reward, terminated, truncated, info = env.step(np.array([0.3], np.float32))
    expected_state = np.asarray(dynamics.step(env.unwrapped.scenario, np.array([6, 6, 0.0]), 0.3))
    np.testing.assert_allclose(obs[:3], expected_state, rtol=1e-6)
    assert reward == pytest.approx(float(dynamics.reward(env.unwrapped.scenario, obs[:2])), 1e-6)
    assert reward == pytest.approx(info["reward_target"] + info["reward_obstacle"], 1e-6)
    assert info["target_distance"] == pytest.approx(obs[3], 1e-6)
    assert (terminated, truncated, info["outcome"]) == (False, False, None)


def test_collision_terminates():
    env = make()
    env.reset(options={"state": (4.0, 5.0, 0.0)})  # 0.5 m left of the (5, 5) block
    _, _, terminated, truncated, info = env.step([0.0])  # one step towards it: 0.4 m
    assert terminated and not truncated and info["outcome"] == "collision"


def test_leaving_through_the_exit_terminates():
    env = make()
    env.reset(options={"state": (13.0, 13.95, 0.0)})
    _, _, terminated, _, info = env.step([math.pi / 2])
    assert terminated and info["outcome"] == "exit"


def test_truncated_after_1000_steps():
    env = make()
    env.reset(options={"state": (7.0, 7.0, 0.0)})
    steps = 0
    truncated = terminated = False
    while not (truncated or terminated):
        # circle in place: alternate directions so the vehicle never leaves the free spot
        _, _, terminated, truncated, _ = env.step([0.0 if steps % 2 == 0 else math.pi])
        steps += 1
    assert truncated and not terminated and steps == 1000


def test_observation_space_contains_reachable_observations():
    env = make()
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for _ in range(300):
        obs, _, terminated, truncated, _ = env.step(rng.uniform(-math.pi, math.pi, 1))
        assert env.observation_space.contains(obs)
        if terminated or truncated:
            obs, _ = env.reset()
            assert env.observation_space.contains(obs)


def test_seeded_resets_are_reproducible_and_draw_free_integer_starts():
    env = make()
    starts = [env.reset(seed=11)[0] for _ in range(2)]
    np.testing.assert_array_equal(starts[0], starts[1])
    free = {tuple(c) for c in Scenario.paper().free_start_cells()}
    env.reset(seed=5)
    for _ in range(50):
        obs, _ = env.reset()
        assert (float(obs[0]), float(obs[1])) in free
        assert 0.0 <= obs[2] < 2 * math.pi


def test_functional_form_matches_the_gymnasium_env():
    functional = NavigationFunctional(Scenario.paper(), max_episode_steps=3)
    state, obs = functional.reset_to(np.array([3.0, 2.0, 0.0]))
    env = make()
    env_obs, _ = env.reset(options={"state": (3.0, 2.0, 0.0)})
    np.testing.assert_allclose(obs, env_obs)
    step = jax.jit(functional.step)
    for t, action in enumerate([0.2, 0.5, -0.1]):
        result = step(state, action)
        env_obs, env_reward, env_terminated, _, info = env.step([action])
        np.testing.assert_allclose(result.observation, env_obs, rtol=1e-6)
        assert float(result.reward) == pytest.approx(env_reward, rel=1e-6)
        assert bool(result.terminated) == env_terminated
        assert bool(result.truncated) == (t == 2)
        state = result.state
    assert int(state.steps) == 3


def test_functional_form_vmaps_over_keys():
    functional = NavigationFunctional()
    keys = jax.random.split(jax.random.key(0), 64)
    states, observations = jax.vmap(functional.reset)(keys)
    assert states.vehicle.shape == (64, 3) and observations.shape == (64, 4)
    results = jax.vmap(functional.step)(states, np.zeros(64, np.float32))
    assert results.reward.shape == (64,)


def test_uniform_start_distribution_is_free_and_inside():
    data = paper_data()
    data["start"] = {"kind": "uniform", "x": [3.5, 6.5], "y": [3.5, 6.5], "theta": [0.0, 1.0]}
    scenario = Scenario.from_dict(data)
    keys = jax.random.split(jax.random.key(1), 500)
    starts = np.asarray(jax.vmap(lambda k: sample_start(scenario, k))(keys))
    assert scenario.is_free(starts[:, :2]).all()
    assert (starts[:, :2] >= 3.5).all() and (starts[:, :2] <= 6.5).all()
    assert (starts[:, 2] >= 0).all() and (starts[:, 2] < 1).all()
    assert len(np.unique(starts[:, 0])) > 400  # continuous, not a lattice


def test_the_float32_rejection_of_uniform_starts_is_exact_beyond_a_hair_of_the_circle():
    """Uniform training starts are rejected in float32 on the device (dynamics.collided); that
    decision equals the exact one (Scenario.start_collided, float64) for every point more than
    5e-8 m from a collision circle (measured: they differ within 1.7e-8 m only)."""
    scenario = Scenario.paper()
    rng = np.random.default_rng(3)
    points = np.asarray(scenario.obstacles, float)
    count = 400_000
    centre = points[rng.integers(0, len(points), count)]
    angle = rng.uniform(0, 2 * math.pi, count)
    radius = scenario.collision_distance + rng.uniform(-2e-6, 2e-6, count)
    xy = (centre + np.stack([np.cos(angle), np.sin(angle)], -1) * radius[:, None]).astype(
        np.float32
    )
    device = np.asarray(jax.jit(lambda p: dynamics.collided(scenario, p))(xy))
    exact = scenario.start_collided(xy.astype(np.float64))
    distance = scenario.start_obstacle_distance(xy.astype(np.float64))
    differ = device != exact
    assert differ.any()  # the band exists: float32 is not exact at the circle itself
    assert (np.abs(distance[differ] - scenario.collision_distance) < 5e-8).all()


def test_scenario_keyword_accepts_a_path(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(
        (Path(lyapunav.__path__[0]) / "scenarios" / "paper.toml")
        .read_text()
        .replace('name = "paper"', 'name = "copy"')
    )
    env = make(scenario=str(path))
    assert env.unwrapped.scenario.source == str(path)
    assert env.unwrapped.scenario.name == "copy"


def test_render_rgb_array_draws_the_path():
    env = make(render_mode="rgb_array")
    env.reset(options={"state": (2.0, 2.0, 0.0)})
    first = env.render()
    for _ in range(20):
        env.step([0.8])
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape == first.shape
    assert (frame != first).any()
    env.close()
