"""Beyond the grid: certificate, heading sweep, horizon profile, goal step, saved sections."""

from __future__ import annotations

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

from helpers import paper_data
from lyapunav import Scenario, analyze, dynamics, load_analysis, simulate
from lyapunav.analysis.horizon import NEVER, NOT_COUNTED
from lyapunav.analysis.store import GRIDS_NAME, JSON_NAME
from lyapunav.errors import AnalysisError
from lyapunav.policies import MLPPolicy, SteerToTarget
from lyapunav.rollout import EXIT, GOAL


def _bearing(target, observation):
    return jnp.arctan2(target[1] - observation[..., 1], target[0] - observation[..., 0])


class WestOfLine:
    """Steers west while x < 2.8 m, else at the target: from every start west of the line it
    leaves the area moving away from the target (Delta L > 0), from every other start it closes
    in on the target (Delta L < 0). On the open field the violating share of the feasible area
    is exactly 2.8 / 14 = 20%."""

    actor_params = {"target": jnp.asarray([12.0, 12.0])}

    @staticmethod
    def actor_apply(params, observation):
        west = observation[..., 0] < 2.8
        return jnp.where(west, jnp.pi, _bearing(params["target"], observation))


class SouthAtHeadingPi:
    """Steers at the target (7, 10), except from the start heading pi within 1 m of the wall,
    where its first step goes south: into the wall from the row y = 0.5 m (a collision, Delta
    L > 0); after the first step the heading is fd * U3, never pi again."""

    actor_params = {"target": jnp.asarray([7.0, 10.0])}

    @staticmethod
    def actor_apply(params, observation):
        south = (jnp.abs(observation[..., 2] - jnp.pi) < 1e-3) & (observation[..., 1] < 1.0)
        return jnp.where(south, -jnp.pi / 2, _bearing(params["target"], observation))


class PerpendicularFirst:
    """From the start heading 3.5 rad (never observed again: |theta| <= fd pi < pi afterwards),
    one step of 0.1 m perpendicular to the bearing (clockwise), then straight at the target.
    The distance to the target is sqrt(d0^2 + 0.01) > d0 after step 1 and below d0 from step 2
    on, so Delta_1 L > 0 and Delta_n L < 0 for n >= 2: every counted start is stable from n = 2,
    except those whose first step leaves the area."""

    actor_params = {"target": jnp.asarray([12.0, 12.0])}

    @staticmethod
    def actor_apply(params, observation):
        bearing = _bearing(params["target"], observation)
        side = bearing - jnp.pi / 2
        side = jnp.arctan2(jnp.sin(side), jnp.cos(side))
        return jnp.where(observation[..., 2] > 3.2, side, bearing)


class LinearCritic:
    """Steers at the target; its critic is Q(obs, a) = x - 10 y (the action ignored)."""

    actor_params = {"target": jnp.asarray([12.0, 12.0])}
    critic_params = {"weights": jnp.asarray([1.0, -10.0, 0.0, 0.0])}

    @staticmethod
    def actor_apply(params, observation):
        return _bearing(params["target"], observation)

    @staticmethod
    def critic_apply(params, observation, action):
        return observation @ params["weights"] + 0.0 * action


@pytest.fixture(scope="module")
def field() -> Scenario:
    data = paper_data()
    data["obstacles"] = {"points": [], "segment": [], "rectangle": []}
    return Scenario.from_dict(data, source="open-field")


# -- the statistical certificate -------------------------------------------------------------


@pytest.fixture(scope="module")
def west(field):
    return analyze(
        WestOfLine(), field, grid_step=1.0, horizon=40, random_starts=2000, horizon_profile=True
    )


def test_certificate_covers_a_known_violating_share(west):
    true_share = 2.8 / 14.0
    certificate = west.certificate.certificate
    assert certificate.trials == 2000 and certificate.confidence == 0.99
    assert certificate.upper_bound >= true_share
    assert certificate.observed_share == pytest.approx(true_share, abs=0.04)
    assert certificate.upper_bound - certificate.observed_share < 0.03
    # each random start violates exactly when it lies west of the line
    starts = west.certificate.starts
    np.testing.assert_array_equal(west.certificate.violating, starts[:, 0] < 2.8)
    assert np.all(starts[:, 2] == 0.0) and not certificate.over_headings
    # next to the grid's own share: the columns x = 0, 1, 2 of 15
    assert west.certificate.grid_share == pytest.approx(0.2)
    assert west.verdict == "unstable"
    statement = west.certificate.statement()
    assert statement.startswith("With 99% confidence, at most ")
    assert "of the feasible area violates the decrease condition at n = 40" in statement


def test_profile_of_a_policy_that_never_changes_its_mind(west):
    profile = west.profile
    counted = int(west.counted.sum())
    violating = int(west.violating.sum())
    assert counted == 224 and violating == 45  # the peak (12, 12) is not counted
    np.testing.assert_array_equal(profile.holding, np.full(40, counted - violating))
    expected = np.where(west.violating, NEVER, np.where(west.counted, 1, NOT_COUNTED))
    np.testing.assert_array_equal(profile.stable_from, expected)
    assert profile.stable_from_n is None and profile.first_stable_n is None


def test_certificate_over_headings(wall):
    result = analyze(
        SteerToTarget(wall),
        wall,
        grid_step=2.0,
        horizon=100,
        random_starts=400,
        random_headings=True,
        confidence=0.9,
        seed=3,
    )
    check = result.certificate
    assert check.certificate.over_headings and check.certificate.seed == 3
    theta = check.starts[:, 2]
    assert theta.min() >= -math.pi and theta.max() < math.pi and theta.std() > 1.5
    assert check.certificate.violations == 0
    assert check.certificate.upper_bound == pytest.approx(1 - 0.1 ** (1 / 400))
    assert "90% confidence" in check.statement() and "feasible start space" in check.statement()
    # every random start is feasible (rejection sampling in the rollout's float32)
    assert not np.asarray(dynamics.collided(wall, check.starts)).any()


# -- the heading sweep -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def sweep(wall):
    return analyze(
        SouthAtHeadingPi(), wall, grid_step=0.5, horizon=100, headings=4, horizon_profile=True
    )


def test_heading_sweep_finds_the_heading_that_breaks_eq_19(sweep):
    headings = sweep.headings
    np.testing.assert_allclose(headings.theta, [0.0, math.pi / 2, math.pi, 3 * math.pi / 2])
    assert sweep.verdict == "unstable" and headings.verdict == "unstable"
    assert [sweep.at_heading(k).verdict for k in range(4)] == [
        "stable",
        "stable",
        "unstable",
        "stable",
    ]
    row = np.argmin(np.abs(sweep.y - 0.5))
    expected = np.zeros_like(sweep.violating)
    expected[row] = True
    np.testing.assert_array_equal(sweep.violating, expected)
    assert headings.worst_heading == 2
    np.testing.assert_allclose(headings.worst_theta[row], math.pi)
    # the worst-case grids are the rollouts from heading pi there: collisions at step 1
    assert np.all(sweep.end_step[row] == 1) and np.all(sweep.outcome[row] == 3)
    summary = headings.summary(sweep.x, sweep.y)
    assert summary["positions_violating"] == sweep.x.size
    assert [entry["violating"] for entry in summary["per_heading"]] == [0, 0, sweep.x.size, 0]
    assert summary["worst_heading"]["theta"] == pytest.approx(math.pi)


def test_the_paper_heading_alone_and_an_explicit_list(wall, sweep):
    alone = analyze(SouthAtHeadingPi(), wall, grid_step=0.5, horizon=100)
    assert alone.stable and alone.headings is None
    listed = analyze(SouthAtHeadingPi(), wall, grid_step=0.5, horizon=100, headings=[math.pi, 0.0])
    np.testing.assert_array_equal(listed.violating, sweep.violating)
    assert listed.headings.worst_heading == 0
    assert listed.parameters["headings"] == [math.pi, 0.0]
    np.testing.assert_allclose(listed.lyapunov_increment, sweep.lyapunov_increment, atol=1e-6)


def test_profile_over_the_headings(sweep):
    profile = sweep.profile
    headings = sweep.headings
    assert profile.last_break.shape == (4, *sweep.infeasible.shape)
    assert profile.counted == int(headings.counted.sum())
    assert profile.holding[-1] == profile.counted - int(headings.violating.sum())
    positions = profile.position_stable_from
    np.testing.assert_array_equal(positions == NEVER, sweep.violating)
    largest = np.where(headings.counted, profile.stable_from, 0).max(axis=0)
    np.testing.assert_array_equal(positions[~sweep.violating], largest[~sweep.violating])


# -- the horizon profile ---------------------------------------------------------------------


def test_profile_by_hand_stable_from_step_two(field):
    result = analyze(
        PerpendicularFirst(), field, grid_step=1.0, horizon=30, theta0=3.5, horizon_profile=True
    )
    profile = result.profile
    exited = result.counted & (result.end_step == 1) & (result.termination == EXIT)
    assert 0 < exited.sum() < result.counted.sum() / 4
    expected = np.where(exited, NEVER, 2)
    np.testing.assert_array_equal(profile.stable_from[result.counted], expected[result.counted])
    counted = profile.counted
    assert profile.holding[0] == 0  # n = 1: the first step increases L everywhere
    np.testing.assert_array_equal(profile.holding[1:], counted - int(exited.sum()))
    assert np.all(np.diff(profile.share) >= 0)  # once decreasing, L keeps decreasing
    assert profile.stable_from_n is None and profile.never_stable == int(exited.sum())


def test_steer_to_target_on_an_open_field_is_stable_from_the_first_step(field):
    result = analyze(SteerToTarget(field), field, grid_step=1.0, horizon=30, horizon_profile=True)
    profile = result.profile
    np.testing.assert_array_equal(profile.stable_from[result.counted], 1)
    np.testing.assert_array_equal(profile.share, 1.0)
    assert profile.stable_from_n == 1 and profile.first_stable_n == 1
    assert "stable at every horizon from n = 1 through n = 30" in profile.statement()


def _first(mask: np.ndarray) -> np.ndarray:
    """Per row, the index of the first True (-1 if none)."""
    return np.where(mask.any(axis=1), np.argmax(mask, axis=1), -1)


def test_profile_and_goal_step_equal_the_step_by_step_rewards():
    """The running reductions (bounds where they decide, exact values elsewhere) give what the
    whole (n, N) table of Delta_j L gives, on the paper map with a random actor."""
    scenario, policy, horizon = Scenario.paper(), MLPPolicy.random(4), 60
    result = analyze(policy, scenario, grid_step=1.0, horizon=horizon, horizon_profile=True)
    starts = np.stack(
        [*np.meshgrid(result.x, result.y), np.zeros(result.infeasible.shape)], axis=-1
    ).reshape(-1, 3)
    paths = simulate(policy, starts, horizon, scenario)
    rewards = paths.rewards().astype(np.float32)
    holds = rewards[:, 1:] > rewards[:, :1]  # Delta_j L < 0, j = 1..n
    counted = result.counted.ravel()
    np.testing.assert_array_equal(result.profile.holding, (holds & counted[:, None]).sum(axis=0))
    breaks = ~holds & counted[:, None]
    last = np.where(breaks.any(axis=1), horizon - np.argmax(breaks[:, ::-1], axis=1), 0)
    expected = np.where(counted, np.where(last < horizon, last + 1, NEVER), NOT_COUNTED)
    np.testing.assert_array_equal(result.profile.stable_from.ravel(), expected)
    assert len(set(expected[counted].tolist())) > 3  # the signs change along the way
    # goal_step: the first state within the goal radius while running
    distance = np.asarray(dynamics.target_distance(scenario, paths.states))
    running = (
        np.arange(horizon + 1)[None]
        < np.where(paths.termination == 0, horizon + 1, paths.end_step)[:, None]
    )
    goal_step = _first((distance <= scenario.goal_radius) & running)
    np.testing.assert_array_equal(result.goal_step.ravel(), goal_step)
    np.testing.assert_array_equal(paths.goal_step, goal_step)
    assert (goal_step >= 0).any() and (goal_step < 0).any()


def test_profile_with_the_critic(field):
    result = analyze(
        LinearCritic(), field, grid_step=2.0, horizon=20, value="critic", horizon_profile=True
    )
    starts = np.stack(
        [*np.meshgrid(result.x, result.y), np.zeros(result.infeasible.shape)], axis=-1
    ).reshape(-1, 3)
    paths = simulate(LinearCritic(), starts, 20, field)
    values = (paths.states[..., 0] - 10 * paths.states[..., 1]).astype(np.float32)
    holds = (values[:, 1:] > values[:, :1]) & result.counted.ravel()[:, None]
    np.testing.assert_array_equal(result.profile.holding, holds.sum(axis=0))
    assert 0 < result.profile.holding[-1] < result.profile.counted


def test_goal_step_by_hand(field):
    # 9.75 m from the target, 0.1 m per step: within 0.5 m after 93 steps
    paths = simulate(SteerToTarget(field), [[2.25, 12.0, 0.0], [13.0, 12.0, 0.0]], 120, field)
    assert paths.goal_step.tolist() == [93, 5]


# -- saving and loading the sections ----------------------------------------------------------


@pytest.fixture(scope="module")
def everything():
    return analyze(
        SteerToTarget(),
        Scenario.paper(),
        grid_step=1.0,
        horizon=40,
        headings=[0.0, 1.0],
        horizon_profile=True,
        random_starts=200,
        counterexamples=64,
    )


def test_sections_round_trip(everything, tmp_path):
    folder = everything.save(tmp_path / "result")
    loaded = load_analysis(folder)
    for name, array in everything.grids().items():
        np.testing.assert_array_equal(loaded.grids()[name], array, err_msg=name)
    original, again = everything.summary(), loaded.summary()
    for key in ("created", "elapsed_s"):
        original.pop(key), again.pop(key)
    assert json.loads(json.dumps(again, default=str)) == json.loads(
        json.dumps(original, default=str)
    )
    assert loaded.counterexamples.found and loaded.counterexamples.trajectories is not None
    np.testing.assert_array_equal(
        loaded.counterexamples.trajectories.states, everything.counterexamples.trajectories.states
    )
    assert loaded.certificate.statement() == everything.certificate.statement()
    assert loaded.profile.stable_from_n == everything.profile.stable_from_n
    assert loaded.headings.worst_heading == everything.headings.worst_heading
    assert loaded.mean_steps_to_goal() == pytest.approx(everything.mean_steps_to_goal())
    document = json.loads((folder / JSON_NAME).read_text())
    assert document["format_version"] == 3
    for section in ("headings", "horizon_profile", "certificate", "counterexamples"):
        assert isinstance(document[section], dict), section
    assert document["horizon_profile"]["share"][-1] == pytest.approx(everything.profile.share[-1])
    assert document["certificate"]["statement"] == everything.certificate.statement()
    assert document["statistics"]["mean_steps_to_goal"] is not None


def test_a_version_1_analysis_still_loads(everything, tmp_path):
    plain = analyze(SteerToTarget(), Scenario.paper(), grid_step=2.0, horizon=20)
    folder = plain.save(tmp_path / "old")
    document = json.loads((folder / JSON_NAME).read_text())
    document["format_version"] = 1
    for key in ("headings", "horizon_profile", "certificate", "counterexamples", "grids_sha256"):
        document.pop(key)
    (folder / JSON_NAME).write_text(json.dumps(document))
    grids = dict(np.load(folder / GRIDS_NAME))
    grids.pop("goal_step")
    np.savez(folder / GRIDS_NAME, **grids)
    loaded = load_analysis(folder)
    assert loaded.goal_step is None and loaded.profile is None and loaded.headings is None
    assert loaded.verdict == plain.verdict and loaded.mean_steps_to_goal() is None
    # it predates the conventions and the outcome rule: it says it uses the strict ones and the
    # old rule, and its passes within the goal radius are its goal outcomes
    assert loaded.parameters["conventions"] == "strict" == loaded.conventions
    assert loaded.parameters["outcome_rule"] == "goal-first" == loaded.outcome_rule
    np.testing.assert_array_equal(loaded.reached_goal, loaded.outcome == GOAL)
    assert loaded.summary()["outcome_rule"]["name"] == "goal-first"


def _damage_npz(folder, change):
    """Change the grids in a file without the sha256 (as written before analysis.json recorded
    it), so that the checks of the sections themselves are reached."""
    grids = dict(np.load(folder / GRIDS_NAME))
    change(grids)
    np.savez(folder / GRIDS_NAME, **grids)
    document = json.loads((folder / JSON_NAME).read_text())
    document.pop("grids_sha256")
    (folder / JSON_NAME).write_text(json.dumps(document))


@pytest.mark.parametrize(
    ("damage", "match"),
    [
        (lambda g: g.update(heading_value_end=g["heading_value_end"][:1]), "heading_value_end"),
        (lambda g: g.update(heading_value_end=g["heading_value_end"] + 1), "worst case"),
        (lambda g: g.update(profile_holding=g["profile_holding"] + 1), "profile_holding"),
        (lambda g: g.update(profile_last_break=g["profile_last_break"][0]), "last_break"),
        (lambda g: g.pop("heading_goal_step"), "heading_goal_step.*missing"),
    ],
)
def test_damaged_sections_give_clear_errors(everything, tmp_path, damage, match):
    folder = everything.save(tmp_path / "result")
    _damage_npz(folder, damage)
    with pytest.raises(AnalysisError, match=match) as error:
        load_analysis(folder)
    assert "\n" not in str(error.value)


def test_a_future_version_is_refused_clearly(tmp_path):
    folder = analyze(SteerToTarget(), grid_step=2.0, horizon=20).save(tmp_path / "result")
    document = json.loads((folder / JSON_NAME).read_text())
    document["format_version"] = 4
    (folder / JSON_NAME).write_text(json.dumps(document))
    with pytest.raises(AnalysisError, match="unsupported version 4 .*reads versions 1, 2, 3"):
        load_analysis(folder)


# -- bad requests ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"random_starts": 0}, "random starts must be a positive whole number"),
        ({"random_starts": -5}, "random starts must be a positive whole number"),
        ({"random_starts": 2.5}, "random starts must be a positive whole number"),
        ({"random_starts": 10, "confidence": 1.0}, r"confidence must be in \(0, 1\)"),
        ({"random_starts": 10, "confidence": 0.0}, r"confidence must be in \(0, 1\)"),
        ({"random_starts": 10, "confidence": -0.5}, r"confidence must be in \(0, 1\)"),
        ({"random_starts": 10, "confidence": "high"}, "confidence must be a number"),
        ({"headings": 0}, "K must be a positive whole number"),
        ({"headings": -4}, "K must be a positive whole number"),
        ({"headings": 1000}, "at most 360"),
        ({"headings": []}, "empty"),
        ({"headings": [0.0, "x"]}, "not an angle"),
        ({"headings": [0.0, float("nan")]}, "not a finite angle"),
        ({"headings": [1.0, 1.0]}, "listed twice"),
        ({"headings": "8"}, "count K or a list"),
        ({"counterexamples": 10}, "budget must be at least 32"),
        ({"counterexamples": 0}, "budget"),
        ({"seed": 1.5}, "seed"),
    ],
)
def test_bad_requests_beyond_the_grid(options, match):
    with pytest.raises(AnalysisError, match=match) as error:
        analyze(SteerToTarget(), grid_step=1.0, horizon=5, **options)
    assert "\n" not in str(error.value)
