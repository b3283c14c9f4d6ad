"""The two conventions of the analysis (SPEC.md, Lyapunov analysis, Decisions): ``strict`` freezes
a terminated rollout and leaves the infeasible starts out; ``paper`` is Figure 4 literally. The
counts are checked against an independent step-by-step rollout of the functional environment."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lyapunav import Scenario, analyze, dynamics, load_analysis
from lyapunav.analysis.compare import compare_analyses
from lyapunav.analysis.horizon import NEVER, NOT_COUNTED
from lyapunav.analysis.store import JSON_NAME
from lyapunav.env.navigation import NavigationFunctional
from lyapunav.errors import LyapunavError
from lyapunav.policies import MLPPolicy, SteerToTarget


def _exact_reward(scenario: Scenario, xy: np.ndarray) -> np.ndarray:
    """Eq. 13 at the starts in float64, written out (dist_target floored at 1e-6)."""
    points = np.asarray(scenario.obstacles, float)
    gaps = ((xy[:, None, :] - points[None]) ** 2).sum(axis=-1).min(axis=1)
    target = np.maximum(np.hypot(*(xy - np.asarray(scenario.target[:2])).T), 1e-6)
    return scenario.lambda_1 / target**2 + scenario.lambda_2 * gaps


def reference_paths(scenario, policy, xy: np.ndarray, steps: int, freeze: bool) -> np.ndarray:
    """States s_0..s_n, (n+1, N, 3), step by step with the functional environment: the start
    runs unless it is within the collision distance (exactly, in float64) or outside the area;
    with ``freeze`` a rollout stays where the environment ends it, else it runs on."""
    functional = NavigationFunctional(scenario)
    starts = np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)
    state, _ = functional.reset_to(starts)
    points = np.asarray(scenario.obstacles, float)
    nearest = np.sqrt(((xy[:, None, :] - points[None]) ** 2).sum(axis=-1).min(axis=1))
    running = nearest >= scenario.collision_distance - 1e-9
    vehicle = np.asarray(state.vehicle)
    step = jax.jit(functional.step)
    paths = [vehicle]
    for _ in range(steps):
        observation = dynamics.observe(scenario, vehicle)
        action = jnp.clip(policy.actor_apply(policy.actor_params, observation), -math.pi, math.pi)
        out = step(state._replace(vehicle=jnp.asarray(vehicle)), action)
        moving = running if freeze else np.ones_like(running)
        vehicle = np.where(moving[:, None], np.asarray(out.state.vehicle), vehicle)
        running = running & ~np.asarray(out.terminated)
        paths.append(vehicle)
    return np.stack(paths)


def reference_judgment(scenario, policy, step: float, horizon: int, conventions: str):
    """(violating starts, max L over the counted starts, where) by the reference rollout."""
    axis = np.round(np.arange(0.0, 14.0 + 1e-9, step), 10)
    grid_x, grid_y = np.meshgrid(axis, axis)
    xy = np.stack([grid_x.ravel(), grid_y.ravel()], axis=-1)
    paths = reference_paths(scenario, policy, xy, horizon, conventions == "strict")
    start = _exact_reward(scenario, xy)
    end = np.asarray(jax.jit(lambda p: _float32_reward(scenario, p))(paths[-1]), np.float64)
    lyapunov, increment = scenario.max_reward - start, start - end
    points = np.asarray(scenario.obstacles, float)
    nearest = np.sqrt(((xy[:, None, :] - points[None]) ** 2).sum(axis=-1).min(axis=1))
    feasible = nearest >= scenario.collision_distance - 1e-9
    counted = (feasible | (conventions == "paper")) & (lyapunov > 0)
    violating = counted & ~((lyapunov > 0) & (increment < 0))
    best = int(np.argmax(np.where(counted, lyapunov, -np.inf)))
    return int(violating.sum()), float(lyapunov[best]), tuple(xy[best])


def _float32_reward(scenario, xy):
    """reward(s) in float32, as the rollout computes value(s_n)."""
    return dynamics.reward(scenario, xy[..., :2])


@pytest.fixture(scope="module")
def half_metre():
    """Steer-to-target on the paper's map, 0.5 m grid, n = 200, under both conventions."""
    scenario = Scenario.paper()
    return {
        conventions: analyze(
            SteerToTarget(scenario), scenario, grid_step=0.5, horizon=200, conventions=conventions
        )
        for conventions in ("strict", "paper")
    }


def test_under_the_papers_conventions_steer_to_target_has_no_violating_start(half_metre):
    """Figure 4 literally: 0 violating starts, and max L = 100 - 5/288 = 99.9826, the L at
    (0, 0), an obstacle point (the paper's agent J has the same max L)."""
    result = half_metre["paper"]
    statistics = result.statistics
    assert statistics["violating"] == 0 and result.stable
    peak = statistics["lyapunov"]["max"]
    assert round(peak["value"], 4) == round(100 - 5 / 288, 4) == 99.9826
    assert peak["at"] == [0.0, 0.0]
    assert statistics["counted"] == statistics["starts"] - statistics["peak"] == 840
    policy = SteerToTarget(result.scenario)
    violating, largest, at = reference_judgment(result.scenario, policy, 0.5, 200, "paper")
    assert violating == 0 and largest == pytest.approx(peak["value"], abs=1e-12) and at == (0, 0)


def test_under_the_strict_conventions_steer_to_target_collides_behind_the_blocks(half_metre):
    result = half_metre["strict"]
    statistics = result.statistics
    policy = SteerToTarget(result.scenario)
    violating, largest, _ = reference_judgment(result.scenario, policy, 0.5, 200, "strict")
    assert statistics["violating"] == violating == 176 and not result.stable
    assert statistics["counted"] == 716 and statistics["lyapunov"]["max"]["value"] == pytest.approx(
        largest, abs=1e-12
    )
    # the violating starts are the ones that end in a collision
    collided = result.outcome == 3
    assert (result.violating <= collided).all()


def test_both_record_the_same_outcomes(half_metre):
    strict, paper = half_metre["strict"], half_metre["paper"]
    np.testing.assert_array_equal(strict.outcome, paper.outcome)
    np.testing.assert_array_equal(strict.end_step, paper.end_step)
    np.testing.assert_array_equal(strict.reached_goal, paper.reached_goal)
    assert strict.statistics["outcomes_all_feasible"] == paper.statistics["outcomes_all_feasible"]
    # without freezing a collided rollout ends elsewhere than where it collided
    moved = (strict.outcome == 3) & ~strict.infeasible
    assert (np.abs(strict.final_state[moved] - paper.final_state[moved]).max(axis=-1) > 0.05).all()


def test_the_horizon_profile_without_freezing_equals_the_step_by_step_rewards():
    """Under ``paper`` the profile follows every counted start, the infeasible ones too, through
    all n steps; the same as the whole table of Delta_j L of the reference rollout."""
    scenario, policy, horizon = Scenario.paper(), MLPPolicy.random(4), 60
    result = analyze(
        policy, scenario, grid_step=1.0, horizon=horizon, horizon_profile=True, conventions="paper"
    )
    grid_x, grid_y = np.meshgrid(result.x, result.y)
    xy = np.stack([grid_x.ravel(), grid_y.ravel()], axis=-1)
    paths = reference_paths(scenario, policy, xy, horizon, freeze=False)
    rewards = np.asarray(_float32_reward(scenario, jnp.asarray(paths)), np.float64)
    holds = (rewards[1:] > _exact_reward(scenario, xy)[None]).T  # Delta_j L < 0, j = 1..n
    counted = result.counted.ravel()
    assert (counted & result.infeasible.ravel()).sum() > 20  # the boundary points are counted
    np.testing.assert_array_equal(result.profile.holding, (holds & counted[:, None]).sum(axis=0))
    breaks = ~holds & counted[:, None]
    last = np.where(breaks.any(axis=1), horizon - np.argmax(breaks[:, ::-1], axis=1), 0)
    expected = np.where(counted, np.where(last < horizon, last + 1, NEVER), NOT_COUNTED)
    np.testing.assert_array_equal(result.profile.stable_from.ravel(), expected)
    np.testing.assert_allclose(result.final_state.reshape(-1, 3), paths[-1], atol=2e-3)


def test_the_conventions_are_saved_stated_and_loaded(half_metre, tmp_path):
    result = half_metre["paper"]
    folder = result.save(tmp_path / "paper")
    document = json.loads((folder / JSON_NAME).read_text())
    assert document["format_version"] == 3
    assert document["parameters"]["conventions"] == "paper"
    assert document["conventions"]["name"] == "paper"
    assert "Figure 4 literally" in document["conventions"]["meaning"]
    assert document["outcome_rule"]["name"] == "ended"
    reached = int((result.reached_goal & ~result.infeasible).sum())
    assert document["statistics"]["reached"] == reached
    loaded = load_analysis(folder)
    assert loaded.conventions == "paper" and loaded.statistics == result.statistics
    np.testing.assert_array_equal(loaded.counted, result.counted)
    np.testing.assert_array_equal(loaded.reached_goal, result.reached_goal)
    # a file naming unknown conventions is refused, one line naming the key
    document["parameters"]["conventions"] = "matlab"
    document.pop("grids_sha256")
    (folder / JSON_NAME).write_text(json.dumps(document))
    with pytest.raises(LyapunavError, match="parameters.conventions.*strict, paper"):
        load_analysis(folder)


def test_compare_states_the_conventions_and_refuses_a_mix(half_metre):
    comparison = compare_analyses([half_metre["paper"]], ["steer"])
    assert dict(comparison.table())["conventions"] == ["paper"]
    assert comparison.parameters["conventions"] == "paper"
    assert "under the paper conventions" in comparison.conclusion
    with pytest.raises(LyapunavError, match="conventions is 'strict' but a's is 'paper'"):
        compare_analyses([half_metre["paper"], half_metre["strict"]], ["a", "b"])


def test_both_verdicts_side_by_side_and_what_the_papers_check_passes_that_collides(half_metre):
    """The grid under the other conventions beside an agent's row: the verdicts, and the
    feasible starts that Figure 4 passes (Delta L < 0 without freezing) whose rollout collides,
    counted again from the reference rollout."""
    strict, paper = half_metre["strict"], half_metre["paper"]
    scenario, policy = strict.scenario, SteerToTarget(strict.scenario)
    grid_x, grid_y = np.meshgrid(strict.x, strict.y)
    xy = np.stack([grid_x.ravel(), grid_y.ravel()], axis=-1)
    frozen = reference_paths(scenario, policy, xy, 200, freeze=True)[-1]
    running_on = reference_paths(scenario, policy, xy, 200, freeze=False)[-1]
    points = np.asarray(scenario.obstacles, float)

    def clearance(at):
        return np.sqrt(((at[:, None, :2] - points[None]) ** 2).sum(axis=-1).min(axis=1))

    feasible = clearance(xy) >= scenario.collision_distance - 1e-9
    collided = feasible & (clearance(frozen) < scenario.collision_distance)
    start = _exact_reward(scenario, xy)
    end = np.asarray(jax.jit(lambda p: _float32_reward(scenario, p))(running_on), np.float64)
    passes = feasible & (scenario.max_reward - start > 0) & (start - end < 0)
    expected = int((passes & collided).sum())
    assert expected > 100  # most of the 176 starts that collide behind the blocks

    for first, other in ((strict, paper), (paper, strict)):
        comparison = compare_analyses([first], ["steer"], [other])
        check = comparison.rows[0].cross_check
        assert check.conventions == other.conventions and check.verdict == other.verdict
        assert check.violations == other.statistics["violating"]
        assert check.passed_colliding == expected
        table = dict(comparison.table())
        verdict = f"{other.verdict} ({other.conventions})"
        assert table["verdict under the other conventions"] == [verdict]
        assert table["passed by the paper's check, colliding"] == [f"{expected:,}"]
        assert (
            "The paper's check (Figure 4 literally) calls steer stable, but under the strict "
            f"conventions 176 of its 716 counted starts break Eq. 19; the paper's check passes "
            f"{expected:,} feasible starts from which steer collides."
        ) in comparison.conclusion
        assert comparison.to_dict()["agents"][0]["cross_check"]["passed_colliding"] == expected
        summary = " ".join(comparison.summary)
        assert "The paper's check (Figure 4 literally) calls steer stable" in summary
        assert f"passes {expected:,} feasible starts from which the agent collides" in summary
        _, (row,) = comparison.summary_table()
        assert row[1:3] == [first.verdict, other.verdict]  # under each convention
    with pytest.raises(LyapunavError, match="both analyses use the strict conventions"):
        compare_analyses([strict], ["steer"], [strict])
    data = scenario.to_dict()
    data["obstacles"] = {"points": [], "segment": [], "rectangle": []}
    elsewhere = Scenario.from_dict(data, source="open")
    other = analyze(SteerToTarget(elsewhere), elsewhere, grid_step=0.5, horizon=200)
    with pytest.raises(LyapunavError, match="of another scenario"):
        compare_analyses([strict], ["steer"], [other])


def test_a_heading_sweep_counts_the_infeasible_starts_under_paper():
    scenario = Scenario.paper()
    policy = SteerToTarget(scenario)
    result = analyze(policy, scenario, grid_step=2.0, horizon=20, headings=2, conventions="paper")
    sweep = result.headings
    assert sweep.conventions == "paper"
    assert sweep.counted[:, result.infeasible].all()
    assert result.statistics["counted"] == result.infeasible.size - result.statistics["peak"]
