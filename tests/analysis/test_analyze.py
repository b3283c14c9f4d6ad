"""The Lyapunov analysis (Eq. 19) end to end: values by hand, masks, zones, verdict, critic,
chunks and bad requests."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from helpers import BrokenInBand, paper_data
from lyapunav import Scenario, analyze
from lyapunav.errors import AnalysisError
from lyapunav.policies import MLPPolicy, SteerToTarget
from lyapunav.rollout import COLLISION, GOAL, NONE


def _reward(scenario: Scenario, xy) -> float:
    """Eq. 13 by hand (numpy, float64): lambda_1 / dist_target^2 + lambda_2 dist_obs^2."""
    xy = np.asarray(xy, np.float64)
    target = np.linalg.norm(xy - np.asarray(scenario.target[:2]))
    obstacle = np.linalg.norm(scenario.obstacles - xy, axis=1).min()
    return scenario.lambda_1 / target**2 + scenario.lambda_2 * obstacle**2


def _at(result, x, y):
    return int(np.argmin(np.abs(result.y - y))), int(np.argmin(np.abs(result.x - x)))


@pytest.fixture(scope="module")
def one_block() -> Scenario:
    data = paper_data()
    data["obstacles"] = {
        "points": [],
        "segment": [],
        "rectangle": [{"min": [6.0, 6.0], "max": [7.0, 7.0], "spacing": 0.5}],
    }
    return Scenario.from_dict(data, source="one-block")


def test_open_field_is_stable_and_reaches_the_goal_from_everywhere(open_field):
    result = analyze(SteerToTarget(open_field), open_field, grid_step=0.5, horizon=200)
    assert result.lyapunov.shape == (29, 29)
    assert result.stable and result.verdict == "stable"
    assert not result.infeasible.any()
    assert np.all(result.outcome[result.counted] == GOAL)
    assert np.all(result.lyapunov[result.counted] > 0)
    assert np.all(result.lyapunov_increment[result.counted] < 0)
    peak_row, peak_column = _at(result, 12.0, 12.0)
    assert result.peak[peak_row, peak_column] and result.statistics["peak"] == 1
    assert result.zones == [] and result.statistics["violating"] == 0


def test_behind_an_obstacle_it_collides_and_delta_l_is_not_negative(one_block):
    result = analyze(SteerToTarget(one_block), one_block, grid_step=0.5, horizon=200)
    collided = result.counted & (result.outcome == COLLISION)
    assert collided.sum() > 50
    assert np.all(result.lyapunov_increment[collided] >= 0)
    assert np.array_equal(result.violating, collided)
    for x, y in [(1.0, 1.0), (3.0, 3.0), (4.0, 2.0), (5.0, 5.0)]:
        assert collided[_at(result, x, y)]
    assert not result.stable and result.verdict == "unstable"
    zone = result.zones[0]
    assert len(result.zones) == 1 and zone.cells == collided.sum()
    assert zone.area_m2 == pytest.approx(zone.cells * 0.25)
    assert zone.bbox[1] <= 7.0 and zone.bbox[3] <= 7.0  # behind the block, seen from the target
    assert zone.outcomes["collision"] == zone.cells
    assert zone.worst_increment == pytest.approx(result.lyapunov_increment[collided].max())


def test_values_at_chosen_starts_equal_the_equations_by_hand(paper_coarse):
    scenario = Scenario.paper()
    # (2, 12) steers along +x, clear of everything: s_50 = (7, 12).
    row, column = _at(paper_coarse, 2.0, 12.0)
    start, end = _reward(scenario, (2.0, 12.0)), _reward(scenario, (7.0, 12.0))
    assert paper_coarse.lyapunov[row, column] == pytest.approx(100.0 - start, rel=1e-5)
    assert paper_coarse.lyapunov_increment[row, column] == pytest.approx(start - end, rel=1e-3)
    assert paper_coarse.outcome[row, column] == NONE
    # (3, 3) hits the block at (5, 5) after 17 steps and stays there (SPEC.md, Decision).
    row, column = _at(paper_coarse, 3.0, 3.0)
    hit = 3.0 + 1.7 / math.sqrt(2.0)
    start, end = _reward(scenario, (3.0, 3.0)), _reward(scenario, (hit, hit))
    assert paper_coarse.lyapunov_increment[row, column] == pytest.approx(start - end, rel=1e-3)
    assert paper_coarse.end_step[row, column] == 17
    assert paper_coarse.outcome[row, column] == COLLISION


def test_masks_on_the_paper_map(paper_coarse):
    result = paper_coarse
    assert result.infeasible[_at(result, 0.0, 5.0)]  # on the boundary
    assert result.infeasible[_at(result, 5.0, 5.0)]  # inside a block
    assert result.peak[_at(result, 12.0, 12.0)]
    assert np.array_equal(result.counted, ~result.infeasible & ~result.peak)
    statistics = result.statistics
    assert statistics["starts"] == 225
    total = statistics["counted"] + statistics["peak"] + statistics["infeasible"]
    assert total == statistics["starts"]
    counted_l = result.lyapunov[result.counted]
    assert statistics["lyapunov"]["max"]["value"] == pytest.approx(counted_l.max())
    increment = result.lyapunov_increment[result.counted]
    assert statistics["lyapunov_increment"]["min"]["value"] == pytest.approx(increment.min())
    assert statistics["violating_fraction"] == pytest.approx(
        statistics["violating"] / statistics["counted"]
    )


class LinearCritic:
    """A compiled policy with a critic Q(obs, a) = x + 10 y (the action is ignored)."""

    def __init__(self):
        self.actor_params = {"target": jnp.asarray([12.0, 12.0])}
        self.critic_params = {"weights": jnp.asarray([1.0, 10.0, 0.0, 0.0])}
        self.critic_calls = 0

    actor_apply = staticmethod(SteerToTarget.actor_apply)

    def critic_apply(self, params, observation, action):
        self.critic_calls += 1
        return observation @ params["weights"] + 0.0 * action


def test_critic_mode_uses_q_of_the_policy_action(open_field):
    policy = LinearCritic()
    result = analyze(policy, open_field, grid_step=2.0, horizon=20, value="critic")
    assert policy.critic_calls > 0
    grid_x, grid_y = np.meshgrid(result.x, result.y)
    np.testing.assert_allclose(result.lyapunov, 100.0 - (grid_x + 10 * grid_y), atol=1e-4)
    final = result.final_state
    expected = (grid_x + 10 * grid_y) - (final[..., 0] + 10 * final[..., 1])
    np.testing.assert_allclose(result.lyapunov_increment, expected, atol=1e-3)
    assert result.parameters["value"] == "critic"
    with pytest.raises(AnalysisError, match="needs a critic"):
        analyze(SteerToTarget(open_field), open_field, grid_step=2.0, horizon=5, value="critic")


def test_critic_mode_through_host_callbacks(open_field):
    class HostCritic:
        calls = 0

        def act(self, observation):
            return SteerToTarget(open_field).act(observation)

        def q(self, observation, action):
            HostCritic.calls += 1
            return np.asarray(observation)[:, 0] * 2.0

    result = analyze(HostCritic(), open_field, grid_step=2.0, horizon=10, value="critic")
    assert HostCritic.calls > 0
    np.testing.assert_allclose(result.value_start[0], 2.0 * result.x, atol=1e-5)


class ActOnly:
    def __init__(self, inner):
        self.inner = inner

    def act(self, observation):
        return self.inner.act(observation)


def test_host_callback_and_compiled_paths_give_the_same_grids():
    policy = MLPPolicy.random(2)
    compiled_result = analyze(policy, grid_step=1.0, horizon=40)
    host_result = analyze(ActOnly(policy), grid_step=1.0, horizon=40)
    np.testing.assert_array_equal(host_result.lyapunov, compiled_result.lyapunov)
    np.testing.assert_allclose(
        host_result.lyapunov_increment, compiled_result.lyapunov_increment, rtol=1e-4, atol=1e-5
    )
    np.testing.assert_array_equal(host_result.outcome, compiled_result.outcome)
    np.testing.assert_array_equal(host_result.end_step, compiled_result.end_step)
    assert host_result.statistics["violating"] == compiled_result.statistics["violating"]


def test_chunks_give_the_same_result_and_show_progress(paper_coarse, capsys):
    chunked = analyze(SteerToTarget(), grid_step=1.0, horizon=50, chunk_size=40, progress=True)
    np.testing.assert_array_equal(chunked.outcome, paper_coarse.outcome)
    np.testing.assert_array_equal(chunked.end_step, paper_coarse.end_step)
    np.testing.assert_allclose(
        chunked.lyapunov_increment, paper_coarse.lyapunov_increment, rtol=1e-5
    )
    assert "Lyapunov analysis" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"grid_step": 0.0}, r"grid_step \(--grid-step\) must be > 0"),
        ({"grid_step": -0.1}, r"grid_step \(--grid-step\) must be > 0"),
        ({"grid_step": 20.0}, "larger than the area"),
        ({"grid_step": float("nan")}, "finite"),
        ({"grid_step": "0.1"}, "number"),
        ({"horizon": 0}, "horizon"),
        ({"horizon": -3}, "horizon"),
        ({"horizon": 2.5}, "horizon"),
        ({"theta0": float("inf")}, "theta0"),
        ({"value": "q"}, r"value \(--value\) must be one of"),
        ({"max_reward": float("nan")}, "max_reward"),
        ({"grid_step": 0.001}, "larger step"),
    ],
)
def test_bad_analysis_requests(options, match):
    with pytest.raises(AnalysisError, match=match) as error:
        analyze(SteerToTarget(), **options)
    assert "\n" not in str(error.value)


def test_not_a_policy_and_a_mismatched_scenario():
    with pytest.raises(AnalysisError, match="not a policy"):
        analyze(object(), grid_step=1.0, horizon=5)
    data = paper_data()
    data["target"] = {"x": 2.0, "y": 2.0, "theta": 0.0}
    with pytest.raises(AnalysisError, match="does not match the observation"):
        analyze(SteerToTarget(), Scenario.from_dict(data, source="t.toml"), grid_step=1.0)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"max_reward": 0.0}, r"max_reward \(--max-reward\) must be > 0"),
        ({"max_reward": -1.0}, r"max_reward \(--max-reward\) must be > 0"),
        ({"max_reward": 1e39}, r"max_reward \(--max-reward\) must be finite in float32"),
        ({"grid_step": 1e-300}, r"1.4e\+301 x 1.4e\+301 starts \(inf\), more than 16,000,000"),
        ({"grid_step": 1e-4}, r"140001 x 140001 starts \(1.96e\+10\)"),
        ({"grid_step": 0.01, "horizon": 50_000}, r"need 9.81e\+10 closed-loop steps"),
        ({"horizon": 10_000_000}, r"horizon \(--horizon\) must be at most 100,000 steps"),
        ({"horizon": "200"}, r"horizon \(--horizon\) must be a positive whole number"),
        ({"random_starts": 10**8}, "100,000,000 random starts, more than 16,000,000"),
        ({"theta0": 1e39}, r"theta0 \(--theta0\) must be finite in float32"),
        ({"headings": [0.0, 1e39]}, r"headings: 1e\+39 is not a finite angle \(in float32\)"),
    ],
)
def test_requests_beyond_float32_or_the_machine_are_refused_up_front(options, match):
    with pytest.raises(AnalysisError, match=match) as error:
        analyze(SteerToTarget(), **options)
    assert "\n" not in str(error.value)


def test_obstacle_work_is_estimated_up_front():
    data = paper_data()
    data["obstacles"]["points"] = [[1.0 + 0.0001 * i, 13.0] for i in range(90_000)]
    scenario = Scenario.from_dict(data, source="dense.toml")
    with pytest.raises(AnalysisError, match=r"with 90,1\d\d obstacle points need up to"):
        analyze(SteerToTarget(scenario), scenario, grid_step=0.02)


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"headings": 3},
        # a grid that misses the band, one step: only the random starts meet it
        {"random_starts": 200, "grid_step": 4.5, "horizon": 1},
        {"counterexamples": 64, "grid_step": 4.5, "horizon": 1},
    ],
)
def test_an_analysis_refuses_a_policy_that_returns_nan(paper, options):
    """Analyze, the heading sweep, the random-start certificate and the search: a NaN action
    at any step is an error naming the starts and the step, never a ``none`` or ``goal``."""
    from lyapunav.policies import NonFiniteActionError

    policy = BrokenInBand(paper, float("nan"))
    options = {"grid_step": 1.0, "horizon": 40, **options}
    if "horizon" in options and options["horizon"] == 1:  # the grid alone passes
        analyze(policy, paper, grid_step=4.5, horizon=1)
    with pytest.raises(NonFiniteActionError, match=r"from [\d,]+ of [\d,]+ starts, first at step"):
        analyze(policy, paper, **options)
