"""The physics (Eqs. 4-13): hand-computed values, properties, termination, batching and jit."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lyapunav import Scenario, dynamics

PAPER = Scenario.paper()
coordinate = st.floats(0.0, 14.0, allow_nan=False)
angle = st.floats(-10.0, 10.0, allow_nan=False)


def test_step_by_hand():
    # From (6, 6, 0.4) steering 0.3 rad: Eqs. 4-10 written out with math.
    state, action = np.array([6.0, 6.0, 0.4]), 0.3
    rel_pos = math.hypot(12 - 6, 12 - 6)
    fd = 1 / (1 + math.exp(-0.1 * rel_pos))
    expected = [6 + 10 * math.cos(0.3) * 0.01, 6 + 10 * math.sin(0.3) * 0.01, fd * 0.3]
    np.testing.assert_allclose(dynamics.step(PAPER, state, action), expected, rtol=1e-6)


def test_step_uses_atan2_quadrant():
    # Steering 3 rad (second quadrant): atan(Vy/Vx) would give 3 - pi; atan2 keeps 3.
    out = np.asarray(dynamics.step(PAPER, np.array([7.0, 7.0, 0.0]), 3.0))
    fd = 1 / (1 + math.exp(-0.1 * math.hypot(5, 5)))
    assert out[2] == pytest.approx(fd * 3.0, rel=1e-6)


def test_reward_by_hand():
    # (12, 11): dist_target 1, nearest obstacle (14, 10) at sqrt(5): 5/1 + 0.15 * 5.
    assert float(dynamics.reward(PAPER, np.array([12.0, 11.0]))) == pytest.approx(5.75, 1e-6)
    # (7, 7): dist_target sqrt(50), nearest obstacle (8.5, 7) at 1.5: 5/50 + 0.15 * 2.25.
    assert float(dynamics.reward(PAPER, np.array([7.0, 7.0]))) == pytest.approx(0.4375, 1e-6)
    target_term, obstacle_term = dynamics.reward_terms(PAPER, np.array([7.0, 7.0]))
    assert float(target_term) == pytest.approx(0.1, 1e-6)
    assert float(obstacle_term) == pytest.approx(0.3375, 1e-6)


def test_distances_by_hand():
    xy = np.array([[12.0, 11.0], [7.0, 7.0], [0.0, 0.0]])
    np.testing.assert_allclose(
        dynamics.target_distance(PAPER, xy), [1.0, math.sqrt(50), math.sqrt(288)], rtol=1e-6
    )
    np.testing.assert_allclose(
        dynamics.obstacle_distance(PAPER, xy), [math.sqrt(5), 1.5, 0.0], atol=1e-6
    )


def test_reward_is_finite_at_the_target():
    value = float(dynamics.reward(PAPER, np.array([12.0, 12.0])))
    assert math.isfinite(value) and value == pytest.approx(5 / 1e-12, rel=1e-5)


def test_observation_is_state_and_relpos():
    obs = dynamics.observe(PAPER, np.array([[9.0, 8.0, 0.5]]))
    np.testing.assert_allclose(obs, [[9.0, 8.0, 0.5, 5.0]], rtol=1e-6)


def test_termination_cases():
    xy = np.array(
        [
            [5.2, 5.3],  # inside a block: collision
            [0.3, 7.0],  # 0.3 m from the left boundary: collision
            [13.0, 14.05],  # beyond the top edge through the exit: outside, no collision
            [14.2, 12.0],  # beyond the right edge through the exit
            [7.0, 7.0],  # neither
            [0.0, 0.0],  # on a boundary obstacle point: collision, not outside
        ]
    )
    np.testing.assert_array_equal(
        dynamics.collided(PAPER, xy), [True, True, False, False, False, True]
    )
    np.testing.assert_array_equal(
        dynamics.outside(PAPER, xy), [False, False, True, True, False, False]
    )


def test_goal_radius():
    xy = np.array([[12.3, 12.4], [12.3, 12.41]])
    np.testing.assert_array_equal(dynamics.reached_goal(PAPER, xy), [True, False])


@settings(max_examples=60, deadline=None)
@given(coordinate, coordinate, angle, angle)
def test_every_step_moves_exactly_v_dt(x, y, theta, action):
    out = np.asarray(dynamics.step(PAPER, np.array([x, y, theta]), action), dtype=float)
    assert math.hypot(out[0] - x, out[1] - y) == pytest.approx(0.1, abs=2e-6)


@settings(max_examples=60, deadline=None)
@given(coordinate, coordinate, angle, angle)
def test_theta_is_the_eq8_blend(x, y, theta, action):
    out = np.asarray(dynamics.step(PAPER, np.array([x, y, theta]), action), dtype=float)
    fd = 1 / (1 + math.exp(-0.1 * math.hypot(12 - x, 12 - y)))
    wrapped = math.atan2(math.sin(action), math.cos(action))  # U3 wrapped into (-pi, pi]
    if abs(abs(wrapped) - math.pi) < 1e-4:  # at the branch cut float32 may land on either side
        return
    assert out[2] == pytest.approx(fd * wrapped + (1 - fd) * 0.0, abs=1e-5)


def test_batched_over_any_leading_shape_and_jit():
    rng = np.random.default_rng(0)
    states = rng.uniform(1, 13, size=(4, 5, 3)).astype(np.float32)
    actions = rng.uniform(-math.pi, math.pi, size=(4, 5)).astype(np.float32)
    batched = np.asarray(dynamics.step(PAPER, states, actions))
    jitted = np.asarray(jax.jit(lambda s, a: dynamics.step(PAPER, s, a))(states, actions))
    single = np.array(
        [
            [np.asarray(dynamics.step(PAPER, states[i, j], actions[i, j])) for j in range(5)]
            for i in range(4)
        ]
    )
    assert batched.shape == (4, 5, 3)
    np.testing.assert_allclose(batched, single, rtol=1e-6)
    np.testing.assert_allclose(jitted, batched, rtol=1e-6, atol=1e-6)
    rewards = dynamics.reward(PAPER, batched[..., :2])
    assert rewards.shape == (4, 5)


def test_no_obstacles_means_no_obstacle_term(open_field):
    target_term, obstacle_term = dynamics.reward_terms(open_field, np.array([[1.0, 1.0]]))
    assert float(obstacle_term[0]) == 0.0
    assert float(target_term[0]) == pytest.approx(5 / 242, rel=1e-6)
    assert not bool(dynamics.collided(open_field, np.array([0.0, 0.0])))
