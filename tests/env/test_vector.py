"""The vector env (``gymnasium.make_vec``) gives the same transitions as single envs stepped one
by one, in each of Gymnasium's autoreset modes."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import lyapunav
from lyapunav.env.vector import NavigationVectorEnv

NUM_ENVS = 6
MAX_STEPS = 25  # small, so that episodes are truncated within the test


def singles(mode: AutoresetMode, **kwargs) -> gym.vector.SyncVectorEnv:
    """NUM_ENVS NavigationEnv made by gymnasium.make (with its TimeLimit), stepped one by one."""
    return gym.vector.SyncVectorEnv(
        [lambda: gym.make(lyapunav.ENV_ID, max_episode_steps=MAX_STEPS, **kwargs)] * NUM_ENVS,
        autoreset_mode=mode,
    )


def vector(mode: AutoresetMode, **kwargs) -> NavigationVectorEnv:
    env = gym.make_vec(
        lyapunav.ENV_ID,
        num_envs=NUM_ENVS,
        vectorization_mode="vector_entry_point",
        max_episode_steps=MAX_STEPS,
        autoreset_mode=mode,
        **kwargs,
    )
    assert isinstance(env, NavigationVectorEnv)
    return env


def assert_same_infos(ours: dict, theirs: dict) -> None:
    assert set(ours) == set(theirs)
    for key, expected in theirs.items():
        if isinstance(expected, dict):
            assert_same_infos(ours[key], expected)
        elif key == "final_obs":
            for mine, single in zip(ours[key], expected, strict=True):
                assert (mine is None) == (single is None)
                if single is not None:
                    np.testing.assert_allclose(mine, single, rtol=1e-6)
        elif expected.dtype == object or expected.dtype == bool:
            np.testing.assert_array_equal(ours[key], expected, err_msg=key)
        else:
            np.testing.assert_allclose(ours[key], expected, rtol=1e-6, err_msg=key)


@pytest.mark.parametrize(
    ("mode", "normalized"),
    [(AutoresetMode.NEXT_STEP, False), (AutoresetMode.SAME_STEP, True)],
)
def test_the_same_transitions_as_single_envs(mode, normalized):
    ours, theirs = (
        vector(mode, normalized_actions=normalized),
        singles(mode, normalized_actions=normalized),
    )
    assert ours.single_action_space == theirs.single_action_space
    assert ours.observation_space == theirs.observation_space
    observations, info = ours.reset(seed=7)
    expected, expected_info = theirs.reset(seed=7)
    np.testing.assert_array_equal(observations, expected)
    assert_same_infos(info, expected_info)
    bound = 1.0 if normalized else math.pi
    rng = np.random.default_rng(0)
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(120):
        actions = rng.uniform(-1.2 * bound, 1.2 * bound, (NUM_ENVS, 1)).astype(np.float32)
        mine, single = ours.step(actions), theirs.step(actions)
        np.testing.assert_allclose(mine[0], single[0], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(mine[1], single[1], rtol=1e-6)
        np.testing.assert_array_equal(mine[2], single[2])
        np.testing.assert_array_equal(mine[3], single[3])
        assert_same_infos(mine[4], single[4])
        ends["terminated"] += int(single[2].sum())
        ends["truncated"] += int(single[3].sum())
    assert ends["terminated"] > 3 and ends["truncated"] > 3  # both kinds of end were compared


def test_given_states_a_reset_mask_and_disabled_autoreset():
    env = vector(AutoresetMode.DISABLED)
    observations, _ = env.reset(seed=0, options={"state": (6.45, 5.0, 0.0)})
    np.testing.assert_array_equal(observations[:, :3], np.tile(np.float32([6.45, 5, 0]), (6, 1)))
    steering = np.zeros((NUM_ENVS, 1), np.float32)
    steering[0] = math.pi  # env 0 heads for the (5, 5) block: 0.45 m from it after 5 steps
    for _ in range(5):
        _, _, terminated, _, info = env.step(steering)
    assert terminated.tolist() == [True] + [False] * 5 and info["outcome"][0] == "collision"
    with pytest.raises(RuntimeError, match=r"environments \[0\] have ended"):
        env.step(steering)
    mask = np.zeros(NUM_ENVS, bool)
    mask[0] = True
    observations, info = env.reset(options={"state": (2.0, 3.0, 0.5), "reset_mask": mask})
    np.testing.assert_array_equal(observations[0, :3], np.float32([2, 3, 0.5]))
    np.testing.assert_allclose(observations[1:, 0], 6.95, rtol=1e-6)  # the others went on
    assert info["_target_distance"].tolist() == mask.tolist()
    env.step(steering)  # all running again
    with pytest.raises(ValueError, match="outside|within"):
        env.reset(options={"state": (30.0, 1.0, 0.0)})


def test_seeded_resets_draw_the_single_envs_starts():
    ours = vector(AutoresetMode.NEXT_STEP)
    theirs = singles(AutoresetMode.NEXT_STEP)
    for seed in (0, [5, 4, 3, 2, 1, 0]):
        np.testing.assert_array_equal(ours.reset(seed=seed)[0], theirs.reset(seed=seed)[0])
    np.testing.assert_array_equal(ours.reset()[0], theirs.reset()[0])  # the generators go on
