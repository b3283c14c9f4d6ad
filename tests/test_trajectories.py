"""Closed-loop trajectories (:func:`lyapunav.simulate`): the recorded states, the values along
them, the starts for figures, and the requests refused up front."""

from __future__ import annotations

import math

import numpy as np
import pytest

from helpers import SMALL, BrokenInBand
from lyapunav import analyze, simulate
from lyapunav.errors import AnalysisError
from lyapunav.policies import MLPPolicy, NonFiniteActionError, SteerToTarget
from lyapunav.trajectories import trajectory_starts


class ActOnly:
    """The same policy as ``inner`` through ``act`` only: the host-callback path."""

    def __init__(self, inner):
        self.inner = inner

    def act(self, observation):
        return self.inner.act(observation)


def test_host_callback_policy_gives_the_same_trajectories(paper):
    policy = MLPPolicy.random(1)
    starts = trajectory_starts(paper)
    compiled_run = simulate(policy, starts, 40, paper)
    host_run = simulate(ActOnly(policy), starts, 40, paper)
    np.testing.assert_allclose(host_run.states, compiled_run.states, atol=1e-4)
    np.testing.assert_array_equal(host_run.outcome, compiled_run.outcome)


def test_rewards_and_lyapunov_along_trajectories(open_field):
    result = simulate(SteerToTarget(open_field), [2.0, 12.0, 0.0], 50, open_field)
    rewards = result.rewards()
    assert rewards[0, 0] == pytest.approx(5.0 / 100.0, rel=1e-5)
    assert rewards[0, -1] == pytest.approx(5.0 / 25.0, rel=1e-4)
    np.testing.assert_allclose(result.lyapunov(), 100.0 - rewards)
    assert result.lyapunov_increment()[0] == pytest.approx(0.05 - 0.2, rel=1e-3)


@pytest.mark.parametrize(
    ("starts", "steps", "match"),
    [
        ([1.0, 2.0], 10, "shape"),
        ([[1.0, np.nan, 0.0]], 10, "finite"),
        (np.zeros((0, 3)), 10, "shape"),
        ([1.0, 2.0, 0.0], 0, "positive"),
        ([1.0, 2.0, 0.0], 2.5, "positive"),
    ],
)
def test_bad_simulation_requests(starts, steps, match):
    with pytest.raises(AnalysisError, match=match):
        simulate(SteerToTarget(), starts, steps)


def test_trajectory_starts_are_free(paper):
    starts = trajectory_starts(paper, theta0=0.5)
    assert starts.shape[1] == 3 and len(starts) >= 10
    assert paper.is_free(starts[:, :2]).all() and np.all(starts[:, 2] == np.float32(0.5))


def _expected_breaks(scenario, starts, steps):
    """(starts, first step) at which the broken policy acts in the band, from the finite twin's
    recorded states: step k acts on s_{k-1}, while the rollout still runs."""
    twin = simulate(SteerToTarget(scenario), starts, steps, scenario)
    x = twin.states[:, :-1, 0]
    running = np.arange(steps)[None] < twin.end_step[:, None]
    broken = running & (x > 6.0) & (x < 8.0)
    hit = broken.any(axis=1)
    return int(hit.sum()), int(np.argmax(broken[hit], axis=1).min()) + 1


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_simulate_refuses_non_finite_actions(paper, bad):
    starts = np.array([[1.0, 11.0, 0.0], [1.0, 12.0, 0.0], [11.0, 2.0, 0.0]], np.float32)
    count, step = _expected_breaks(paper, starts, 60)
    assert count == 2  # the third start never crosses the band
    with pytest.raises(NonFiniteActionError) as info:
        simulate(BrokenInBand(paper, bad), starts, 60, paper)
    message = str(info.value)
    assert "\n" not in message
    assert f"from {count:,} of 3 starts, first at step {step}," in message


def test_simulate_through_act_refuses_nan_actions(paper):
    class HostBroken:
        def act(self, observation):
            bearing = SteerToTarget(paper).act(observation)
            return np.where((observation[:, 0] > 6) & (observation[:, 0] < 8), np.nan, bearing)

    with pytest.raises(NonFiniteActionError, match="non-finite action"):
        simulate(HostBroken(), [1.0, 11.0, 0.0], 60, paper)


@pytest.mark.parametrize(
    ("steps", "starts", "problem"),
    [
        (10_000_000, [[1.0, 1.0, 0.0]], "at most 100,000 steps"),
        (100_000, np.ones((600, 3)), r"6e\+07 states to record, more than 5e\+07"),
        ("200", [[1.0, 1.0, 0.0]], "positive whole number"),
        (None, [[1.0, 1.0, 0.0]], "positive whole number"),
        (10, [[1.0, 1e39, 0.0]], r"finite numbers \(in float32\)"),
    ],
)
def test_simulate_refuses_what_it_cannot_hold_up_front(paper, steps, starts, problem):
    with pytest.raises(AnalysisError, match=problem):
        simulate(SteerToTarget(paper), starts, steps, paper)


def test_simulate_reports_the_outcomes_of_the_analysis():
    """From the grid's own starts, simulate gives each start the outcome, end step and pass
    within the goal radius that the analysis gives it: the same exact start classes (the 3-4-5
    starts 0.5 m from the point (3, 3) run) and the same rule (how the rollout ended)."""
    policy = SteerToTarget(SMALL)
    result = analyze(policy, SMALL, grid_step=0.1, horizon=80)
    grid_x, grid_y = np.meshgrid(result.x, result.y)
    starts = np.stack([grid_x, grid_y, np.zeros_like(grid_x)], axis=-1).reshape(-1, 3)
    paths = simulate(policy, starts, 80, SMALL)
    np.testing.assert_array_equal(paths.outcome, result.outcome_names.ravel())
    np.testing.assert_array_equal(paths.end_step, result.end_step.ravel())
    np.testing.assert_array_equal(paths.reached_goal, result.reached_goal.ravel())
    assert not result.infeasible[int(round(2.6 / 0.1)), int(round(2.7 / 0.1))]  # (2.7, 2.6)
    assert {"goal", "collision"} <= set(paths.outcome.tolist())
