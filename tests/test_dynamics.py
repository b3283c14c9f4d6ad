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


# -- the action wrapped before Eq. 8 (SPEC.md, Decision) --------------------------------------

PI32 = np.float32(np.pi)


def test_a_saturated_actor_at_plus_and_minus_pi_gives_one_heading():
    # the actor's pi * tanh(.) saturates at float32(pi), slightly above pi: its sine is -8.7e-8,
    # and float32 atan2 alone would put the direction at -pi
    saturated = np.float32(PI32 * np.tanh(np.float32(30.0)))
    assert saturated == PI32 and float(saturated) > math.pi
    state = np.array([6.0, 6.0, 0.4], np.float32)
    plus = np.asarray(dynamics.step(PAPER, state, saturated))
    minus = np.asarray(dynamics.step(PAPER, state, -saturated))
    np.testing.assert_array_equal(plus, minus)
    fd = 1 / (1 + math.exp(-0.1 * math.hypot(6, 6)))
    assert plus[2] == pytest.approx(fd * math.pi, rel=1e-6)  # +pi, not -pi
    # the heading observed next does not flip sign between nearly equal saturated actions
    below = np.asarray(dynamics.step(PAPER, state, np.nextafter(PI32, np.float32(0))))
    assert below[2] > 0 and plus[2] > 0 and plus[2] >= below[2]
    observed = np.asarray(dynamics.observe(PAPER, np.stack([plus, minus, below])))[:, 2]
    assert (observed > 0).all()


def test_the_wrapped_action_keeps_every_action_inside_bit_for_bit():
    inside = np.random.default_rng(3).uniform(-math.pi, math.pi, 1000).astype(np.float32)
    inside = inside[(inside > -PI32) & (inside < PI32)]
    np.testing.assert_array_equal(np.asarray(dynamics.wrapped_action(inside)), inside)
    ends = np.asarray(dynamics.wrapped_action(np.array([PI32, -PI32], np.float32)))
    np.testing.assert_array_equal(ends, [PI32, PI32])
    # outside [-pi, pi]: the same direction, within (-pi, pi]
    outside = np.array([4.0, -4.0, 10.0, 3 * math.pi], np.float32)
    wrapped = np.asarray(dynamics.wrapped_action(outside), np.float64)
    assert ((wrapped > -math.pi) & (wrapped <= math.pi + 1e-6)).all()
    np.testing.assert_allclose(np.cos(wrapped), np.cos(outside.astype(np.float64)), atol=1e-5)
    np.testing.assert_allclose(np.sin(wrapped), np.sin(outside.astype(np.float64)), atol=1e-5)


# -- the exact classification of starts (SPEC.md) ---------------------------------------------

#: The 3-4-5 starts around the block centred at (9, 7) (points 8.5..9.5 x 6.5..7.5): 0.5 m
#: exactly from a corner point, (0.3, 0.4) or (0.4, 0.3) away from it, outwards.
CORNER_STARTS = [
    (corner_x + sx * dx, corner_y + sy * dy)
    for corner_x, sx in ((8.5, -1), (9.5, 1))
    for corner_y, sy in ((6.5, -1), (7.5, 1))
    for dx, dy in ((0.3, 0.4), (0.4, 0.3))
]


def test_starts_exactly_at_the_collision_distance_are_not_in_collision():
    starts = np.round(np.array(CORNER_STARTS), 10)
    assert (8.1, 6.2) in [tuple(start) for start in starts.tolist()]
    assert not PAPER.start_collided(starts).any()
    np.testing.assert_allclose(PAPER.start_obstacle_distance(starts), 0.5, atol=1e-12)
    # float32 reads (8.1, 6.2) a hair inside (0.49999982 m): why the start classes are exact
    assert bool(dynamics.collided(PAPER, np.array([8.1, 6.2])))
    # a start 0.1 m closer is in collision; one at 0.5 m + 1e-6 is not
    closer = np.array([[8.1, 6.3], [8.2, 6.2], [8.5 - 0.4, 6.5 - 0.3 + 1e-6]])
    assert PAPER.start_collided(closer).tolist() == [True, True, True]
    assert not PAPER.start_collided(np.array([[8.5 - 0.4 - 1e-6, 6.2]])).any()


def test_starts_exactly_on_the_area_edge_are_inside():
    # 0.1 * 3 * 140 / 3 and 0.1 added 140 times: float64 lands a hair off the edge 14
    beyond_edge, short_of_edge = 0.1 * 3 * 140 / 3, sum([0.1] * 140)
    assert beyond_edge > 14.0 > short_of_edge
    edge = np.array([[14.0, 12.0], [beyond_edge, 12.0], [12.0, 14.0], [13.0, 0.0], [0.0, 7.0]])
    assert not PAPER.start_outside(edge).any()
    beyond = np.array([[14.0 + 1e-6, 12.0], [12.0, -1e-6], [-0.05, 7.0], [13.0, 14.1]])
    assert PAPER.start_outside(beyond).all()
    # on the edge but on an obstacle point: in collision, so infeasible
    assert dynamics.start_infeasible(PAPER, np.array([[0.0, 0.0], [14.0, 12.0]])).tolist() == [
        True,
        False,
    ]


def test_the_exact_reward_of_starts():
    # (0, 0): an obstacle point, 288 m^2 from the target: 5 / 288 exactly (L = 100 - 5/288)
    xy = np.array([[0.0, 0.0], [12.0, 11.0], [7.0, 7.0]])
    np.testing.assert_allclose(
        dynamics.start_reward(PAPER, xy), [5 / 288, 5.75, 0.4375], rtol=1e-14, atol=0
    )
    np.testing.assert_allclose(
        dynamics.start_reward(PAPER, xy), np.asarray(dynamics.reward(PAPER, xy)), rtol=1e-6
    )
