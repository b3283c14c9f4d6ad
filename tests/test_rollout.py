"""Closed-loop rollouts (Eq. 18): freezing at termination, outcomes, and agreement with the env."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import paper_data
from lyapunav import Scenario, dynamics, simulate
from lyapunav.collision_checks import block_length
from lyapunav.env.navigation import NavigationFunctional
from lyapunav.policies import MLPPolicy, SteerToTarget
from lyapunav.rollout import (
    COLLISION,
    EXIT,
    GOAL,
    NONE,
    closed_loop,
    outcome_codes,
    start_terminations,
)


class Constant:
    """Always the same steering direction (a compiled policy with one parameter)."""

    def __init__(self, angle: float):
        self.actor_params = {"angle": jnp.float32(angle)}

    @staticmethod
    def actor_apply(params, observation):
        return jnp.full(observation.shape[:-1], params["angle"])


def test_straight_line_in_an_open_field(open_field):
    result = simulate(SteerToTarget(open_field), [2.0, 12.0, 0.0], 50, open_field)
    assert result.states.shape == (1, 51, 3)
    np.testing.assert_allclose(result.states[0, :, 0], 2.0 + 0.1 * np.arange(51), atol=1e-4)
    np.testing.assert_allclose(result.states[0, :, 1], 12.0, atol=1e-5)
    assert result.outcome.tolist() == ["none"] and result.end_step.tolist() == [50]


def test_reaches_the_goal_and_stays_there(open_field):
    result = simulate(SteerToTarget(open_field), [[2.0, 12.0, 0.0], [1.0, 1.0, 1.0]], 200)
    assert result.outcome.tolist() == ["goal", "goal"]
    final = result.final_states[:, :2]
    assert np.all(np.linalg.norm(final - [12.0, 12.0], axis=1) <= 0.1 + 1e-5)


def test_collision_freezes_the_rollout_where_it_ended(paper):
    # From (3, 3) the bearing to (12, 12) runs into the block at (4.5..5.5)^2: the first state
    # within 0.5 m of the corner point (4.5, 4.5) is after k = 17 steps of 0.1 m along the diagonal.
    result = simulate(SteerToTarget(paper), [3.0, 3.0, 0.0], 60, paper)
    assert result.outcome.tolist() == ["collision"] and result.end_step.tolist() == [17]
    expected = 3.0 + 1.7 / math.sqrt(2.0)
    np.testing.assert_allclose(result.final_states[0, :2], [expected, expected], atol=1e-4)
    frozen = result.states[0, 17:]
    np.testing.assert_array_equal(frozen, np.broadcast_to(frozen[0], frozen.shape))
    distances = np.asarray(dynamics.obstacle_distance(paper, result.states[0, 16:18, :2]))
    assert distances[0] >= 0.5 > distances[1]


def test_exit_and_infeasible_starts(open_field, paper):
    leaving = simulate(Constant(0.0), [[13.05, 12.0, 0.0]], 30, open_field)
    assert leaving.outcome.tolist() == ["exit"]
    assert leaving.end_step[0] == 10 and leaving.final_states[0, 0] > 14.0
    starts = [[0.0, 0.0, 0.0], [-1.0, 5.0, 0.0], [5.0, 5.0, 0.0]]
    stuck = simulate(Constant(0.0), starts, 10, paper)
    assert stuck.outcome.tolist() == ["collision", "exit", "collision"]
    assert stuck.end_step.tolist() == [0, 0, 0]
    np.testing.assert_array_equal(stuck.final_states, np.asarray(starts, np.float32))


def _edge_target_field() -> Scenario:
    data = paper_data()
    data["obstacles"] = {"points": [], "segment": [], "rectangle": []}
    data["target"] = {"x": 14.0, "y": 7.0, "theta": 0.0}
    return Scenario.from_dict(data, source="edge-target")


def test_goal_counts_only_states_before_the_rollout_ended():
    field = _edge_target_field()
    # One step of 0.1 m towards -45 degrees from (13.95, 7.55) lands inside the goal radius
    # (0.48 m from the target) but outside the area: the exit, not a goal.
    through = simulate(Constant(-math.pi / 4), [13.95, 7.55, 0.0], 5, field)
    assert through.outcome.tolist() == ["exit"] and through.end_step.tolist() == [1]
    assert float(dynamics.target_distance(field, through.final_states[0])) < field.goal_radius
    # A state inside the radius while still running is a pass (reached_goal); the outcome is how
    # the rollout ended, the exit (SPEC.md).
    inside = simulate(Constant(0.0), [13.3, 7.0, 0.0], 20, field)
    assert inside.outcome.tolist() == ["exit"] and inside.termination.tolist() == [EXIT]
    assert inside.reached_goal.tolist() == [True] and 0 <= inside.goal_step[0] < inside.end_step[0]


def _post_behind_the_target() -> Scenario:
    """An open field with one obstacle point 1.2 m beyond the target (12, 12), along y = 12."""
    data = paper_data()
    data["obstacles"] = {"points": [[13.2, 12.0]], "segment": [], "rectangle": []}
    return Scenario.from_dict(data, source="post")


def test_a_start_that_passes_the_goal_and_then_collides_is_a_collision():
    field = _post_behind_the_target()
    # heading 0 from (11, 12): within the goal radius from x = 11.5 (step 5), into the post's
    # collision distance after x = 12.7 (step 18 at the latest)
    through = simulate(Constant(0.0), [11.0, 12.0, 0.0], 40, field)
    assert through.outcome.tolist() == ["collision"]
    assert through.termination.tolist() == [COLLISION] and through.reached_goal.tolist() == [True]
    assert through.goal_step[0] in (5, 6) and through.end_step[0] in (17, 18)
    distance = np.asarray(dynamics.target_distance(field, through.states[0, :, :2]))
    assert distance[through.goal_step[0]] <= field.goal_radius
    # the same without freezing: the outcome is still the first collision
    running_on = simulate(Constant(0.0), [11.0, 12.0, 0.0], 40, field, freeze=False)
    assert running_on.outcome.tolist() == ["collision"]
    assert running_on.end_step.tolist() == through.end_step.tolist()
    assert running_on.reached_goal.tolist() == [True]


def test_the_outcome_rule():
    termination = np.array([NONE, NONE, EXIT, EXIT, COLLISION, COLLISION])
    reached = np.array([False, True, False, True, False, True])
    codes = outcome_codes(termination, reached)
    assert codes.tolist() == [NONE, GOAL, EXIT, EXIT, COLLISION, COLLISION]


def test_without_freezing_the_closed_loop_runs_all_n_steps(open_field, paper):
    leaving = simulate(Constant(0.0), [[13.05, 12.0, 0.0]], 30, open_field, freeze=False)
    assert leaving.outcome.tolist() == ["exit"] and leaving.end_step.tolist() == [10]
    np.testing.assert_allclose(leaving.states[0, :, 0], 13.05 + 0.1 * np.arange(31), atol=1e-4)
    # an infeasible start ends at step 0 (its outcome) and still moves all n steps
    stuck = simulate(Constant(0.0), [[0.0, 0.0, 0.0]], 10, paper, freeze=False)
    assert stuck.outcome.tolist() == ["collision"] and stuck.end_step.tolist() == [0]
    np.testing.assert_allclose(stuck.final_states[0, :2], [1.0, 0.0], atol=1e-5)
    frozen = simulate(Constant(0.0), [[0.0, 0.0, 0.0]], 10, paper)
    np.testing.assert_array_equal(frozen.final_states[0, :2], [0.0, 0.0])


def test_a_start_exactly_at_the_collision_distance_runs(paper):
    """(8.1, 6.2) is 0.5 m from the block corner (8.5, 6.5): feasible (SPEC.md), though float32
    reads it 0.49999982 m away. It runs from step 0, and steering at the target takes it into
    the block at its first step: its outcome is a collision at step 1."""
    start = np.array([[8.1, 6.2, 0.0]])
    assert start_terminations(paper, start).tolist() == [NONE]
    result = simulate(SteerToTarget(paper), start, 20, paper)
    assert result.outcome.tolist() == ["collision"] and result.end_step.tolist() == [1]
    assert float(dynamics.obstacle_distance(paper, result.final_states[0])) < 0.5
    # without the exact classification, float32 would end it at step 0
    policy = SteerToTarget(paper)
    summary = closed_loop(paper, policy.actor_apply, policy.actor_params, start, 20)
    assert np.asarray(summary.end_step).tolist() == [0]


def _reference(scenario, policy, starts, steps):
    """Step by step with the functional environment (its own termination and physics)."""
    functional = NavigationFunctional(scenario)
    state, _ = functional.reset_to(starts)
    vehicle = np.asarray(state.vehicle)
    collision = np.asarray(dynamics.collided(scenario, vehicle))
    outside = np.asarray(dynamics.outside(scenario, vehicle))
    termination = np.where(collision, COLLISION, np.where(outside, EXIT, NONE))
    running = termination == NONE
    end_step = np.where(running, steps, 0)
    step = jax.jit(functional.step)
    for index in range(1, steps + 1):
        observation = dynamics.observe(scenario, vehicle)
        action = jnp.clip(policy.actor_apply(policy.actor_params, observation), -math.pi, math.pi)
        out = step(state._replace(vehicle=jnp.asarray(vehicle)), action)
        stop = running & np.asarray(out.terminated)
        termination = np.where(stop, np.where(out.info.collision, COLLISION, EXIT), termination)
        end_step = np.where(stop, index, end_step)
        vehicle = np.where(running[:, None], np.asarray(out.state.vehicle), vehicle)
        running &= ~stop
    return vehicle, termination, end_step


@pytest.mark.parametrize("seed", [0, 5])
def test_same_terminations_as_the_environment_everywhere(paper, seed):
    """The skipped collision checks (clearance bounds) change nothing: every termination and
    final state equals the functional environment's, step by step, over a grid of starts."""
    policy = MLPPolicy.random(seed)
    axis = np.linspace(0.2, 13.8, 36)
    grid_x, grid_y = np.meshgrid(axis, axis)
    starts = np.stack([grid_x.ravel(), grid_y.ravel(), np.zeros(grid_x.size)], -1)
    starts = starts.astype(np.float32)
    summary = jax.jit(lambda params, s: closed_loop(paper, policy.actor_apply, params, s, 60))(
        policy.actor_params, starts
    )
    vehicle, termination, end_step = _reference(paper, policy, starts, 60)
    np.testing.assert_array_equal(np.asarray(summary.termination), termination)
    np.testing.assert_array_equal(np.asarray(summary.end_step), end_step)
    np.testing.assert_allclose(np.asarray(summary.final_state), vehicle, atol=1e-3)
    assert len(set(termination.tolist())) > 1


def test_the_block_length_divides_the_horizon_and_changes_nothing(paper, monkeypatch):
    """Blocks of 6 steps for n = 60 (one compiled block, no shorter last one); the same
    summary, bit for bit, as blocks of 8 and a last block of 4."""
    assert [block_length(n) for n in (200, 60, 100, 50, 7, 13, 3)] == [8, 6, 5, 5, 7, 8, 8]
    policy = MLPPolicy.random(2)
    axis = np.linspace(0.2, 13.8, 24)
    grid_x, grid_y = np.meshgrid(axis, axis)
    starts = np.stack([grid_x.ravel(), grid_y.ravel(), np.zeros(grid_x.size)], -1)
    starts = starts.astype(np.float32)

    def summary():
        return jax.jit(lambda params, s: closed_loop(paper, policy.actor_apply, params, s, 60))(
            policy.actor_params, starts
        )

    blocks_of_six = summary()
    monkeypatch.setattr("lyapunav.rollout.block_length", lambda steps: 8)  # as rollout sees it
    blocks_of_eight = summary()
    for name in ("final_state", "end_step", "termination", "reached_goal", "goal_step"):
        ours, theirs = getattr(blocks_of_six, name), getattr(blocks_of_eight, name)
        np.testing.assert_array_equal(np.asarray(ours), np.asarray(theirs), err_msg=name)
    assert len(set(np.asarray(blocks_of_six.termination).tolist())) > 1
