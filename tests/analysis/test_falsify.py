"""Counterexample search: a violating pocket between the grid points is caught."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from helpers import BrokenInBand
from lyapunav import LyapunavError
from lyapunav.analysis.analyze import analyze
from lyapunav.analysis.falsify import falsify
from lyapunav.policies import SteerToTarget


class Pocket:
    """Steers at the target, except from a start heading of exactly 0 in a strip 0.52 < y < 0.58
    between the grid rows 0.5 and 0.6, where it steers into the wall: a violating pocket that no
    grid start and no grid trajectory (its heading is never 0) reaches."""

    actor_params = {"target": jnp.asarray([7.0, 10.0])}

    @staticmethod
    def actor_apply(params, observation):
        target = params["target"]
        bearing = jnp.arctan2(target[1] - observation[..., 1], target[0] - observation[..., 0])
        pocket = (jnp.abs(observation[..., 1] - 0.55) < 0.03) & (
            jnp.abs(observation[..., 2]) < 1e-3
        )
        return jnp.where(pocket, -jnp.pi / 2, bearing)


def test_the_grid_calls_the_pocket_policy_stable(wall):
    assert analyze(Pocket(), wall, grid_step=0.1, horizon=100).stable


def test_the_search_catches_the_pocket(wall):
    grid = analyze(Pocket(), wall, grid_step=0.5, horizon=100)
    result = falsify(Pocket(), wall, horizon=100, budget=3000, theta=0.0, analysis=grid, seed=1)
    assert result.found
    assert 3000 - 16 < result.evaluated <= 3000
    for counterexample in result.counterexamples:
        x, y, theta = counterexample.start
        assert 0.52 < y < 0.58 and theta == 0.0
        assert counterexample.lyapunov_increment >= 0 and counterexample.lyapunov > 0
        assert counterexample.outcome == "collision"
    worst = result.counterexamples[0]
    # the reported increment is that of a fresh rollout from the reported start
    again = analyze_start(wall, worst.start)
    assert worst.lyapunov_increment == pytest.approx(again, rel=1e-4)
    assert result.trajectories.states.shape[0] == len(result.counterexamples)
    assert "counterexample" in result.statement()


def analyze_start(scenario, start) -> float:
    from lyapunav import dynamics
    from lyapunav.trajectories import simulate

    trajectories = simulate(Pocket(), np.array([start]), 100, scenario)
    rewards = np.asarray(dynamics.reward(scenario, trajectories.states[0, [0, -1], :2]))
    return float(rewards[0] - rewards[1])


def test_a_heading_sweep_seeds_the_search_within_its_bounds(wall):
    """Seeded from a heading sweep (headings up to 2 pi), the search over [-pi, pi] runs (it
    failed on the seeds' headings above pi) and its seeds are the same headings, wrapped."""
    from lyapunav.analysis.search import _seeds_from_grid

    grid = analyze(SteerToTarget(wall), wall, grid_step=1.0, horizon=60, headings=[0.0, 4.0, 6.0])
    seeds = _seeds_from_grid(grid, 50)
    assert np.all(np.abs(seeds[:, 2]) <= np.pi)
    wrapped = np.angle(np.exp(1j * np.array([0.0, 4.0, 6.0])))
    assert set(np.round(seeds[:, 2], 5)) <= set(np.round(wrapped, 5))
    result = falsify(SteerToTarget(wall), wall, horizon=60, budget=500, analysis=grid)
    assert 0 < result.evaluated <= 500
    assert all(abs(c.start[2]) <= np.pi for c in result.counterexamples)


def test_no_counterexample_for_a_stable_policy(wall):
    result = falsify(SteerToTarget(wall), wall, horizon=100, budget=1000)
    assert not result.found
    assert result.best_increment < 0
    assert "No counterexample" in result.statement()


def test_bad_budget(wall):
    with pytest.raises(LyapunavError, match="budget"):
        falsify(SteerToTarget(wall), wall, budget=10)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"max_reward": 0.0}, r"max_reward \(--max-reward\) must be > 0"),
        ({"max_reward": -1.0}, r"max_reward \(--max-reward\) must be > 0"),
        ({"max_reward": 1e39}, "float32"),
        ({"horizon": 10**7}, r"horizon \(--horizon\) must be at most 100,000"),
        ({"budget": 10**9}, "a budget of 1,000,000,000 rollouts, more than 16,000,000"),
    ],
)
def test_bad_search_requests_are_refused_up_front(paper, options, match):
    with pytest.raises(LyapunavError, match=match) as error:
        falsify(SteerToTarget(paper), paper, **options)
    assert "\n" not in str(error.value)


def test_the_search_refuses_a_policy_that_returns_nan(paper):
    from lyapunav.policies import NonFiniteActionError

    with pytest.raises(NonFiniteActionError, match="first at step 1,"):
        falsify(BrokenInBand(paper, float("nan")), paper, horizon=1, budget=64)


@pytest.mark.parametrize("grid_step", ["nan", "inf", "-1"])
def test_cli_falsify_refuses_a_grid_step_that_is_not_a_length(grid_step, capsys):
    from lyapunav.cli import main

    assert main(["falsify", "steer-to-target", "--grid-step", grid_step]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lyapunav: error: --grid-step")
