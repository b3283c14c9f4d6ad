"""The options of an analysis: checked once where they enter, one line naming the option."""

from __future__ import annotations

import inspect
import math

import pytest
from pydantic import ValidationError

from lyapunav import Scenario, analyze
from lyapunav.analysis.falsify import falsify
from lyapunav.analysis.options import AnalysisOptions, OptionError
from lyapunav.errors import AnalysisError
from lyapunav.policies import SteerToTarget


def test_the_keywords_of_analyze_default_to_the_options_defaults():
    """analyze() keeps its keywords; they and the options model must not drift apart."""
    parameters = inspect.signature(analyze).parameters
    for name, field in AnalysisOptions.model_fields.items():
        if name == "search_headings":  # the search's own: analyze() decides it from the rest
            continue
        assert parameters[name].default == field.default, name


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"grid_step": 0.0}, r"^grid_step \(--grid-step\) must be > 0"),
        ({"grid_step": "0.1"}, r"^grid_step \(--grid-step\) must be a number"),
        ({"grid_step": float("nan")}, r"^grid_step \(--grid-step\) must be finite"),
        ({"horizon": 2.5}, r"^horizon \(--horizon\) must be a positive whole number"),
        ({"horizon": 10_000_000}, r"^horizon \(--horizon\) must be at most 100,000 steps"),
        ({"theta0": 1e39}, r"^theta0 \(--theta0\) must be finite in float32"),
        ({"value": "q"}, r"^value \(--value\) must be one of reward, critic"),
        ({"max_reward": 0.0}, r"^max_reward \(--max-reward\) must be > 0"),
        ({"conventions": "matlab"}, r"^conventions \(--conventions\) must be one of strict, paper"),
        ({"chunk_size": 0}, r"^chunk_size \(--chunk-size\) must be a positive whole number"),
        ({"headings": 0}, r"^headings: K must be a positive whole number"),
        ({"headings": [1.0, 1.0]}, r"^headings: 1 is listed twice"),
        ({"random_starts": True}, r"^random starts must be a positive whole number"),
        ({"confidence": 1.0}, r"^confidence must be in \(0, 1\)"),
        ({"counterexamples": 10}, r"^budget must be at least 32 rollouts"),
        ({"seed": 1.5}, r"^seed \(--seed\) must be a whole number"),
        ({"horizon_profile": "yes"}, r"^horizon_profile \(--horizon-profile\) must be True"),
        ({"progress": 1}, r"^progress \(--progress\) must be True or False"),
        ({"grid_size": 0.1}, r"^'grid_size' is not an option of an analysis \(the options: "),
    ],
)
def test_bad_options_are_one_line_naming_the_option(options, match):
    with pytest.raises(OptionError, match=match) as error:
        AnalysisOptions(**options)
    assert isinstance(error.value, AnalysisError) and not isinstance(error.value, ValidationError)
    assert "\n" not in str(error.value)
    assert error.value.option == next(iter(options))


def test_the_first_bad_option_is_the_one_reported():
    with pytest.raises(OptionError, match="grid_step") as error:
        AnalysisOptions(grid_step=-1.0, horizon=0)
    assert error.value.option == "grid_step" and error.value.value == -1.0


def test_a_count_of_headings_starts_at_theta0():
    options = AnalysisOptions(headings=4, theta0=0.5)
    quarter = math.pi / 2
    assert options.headings == pytest.approx(tuple(0.5 + quarter * k for k in range(4)))
    assert options.start_headings == options.headings
    listed = AnalysisOptions(headings=[math.pi, 0.0])
    assert listed.headings == (math.pi, 0.0)
    assert AnalysisOptions(theta0=0.25).start_headings == (0.25,)


def test_the_options_are_frozen_and_valid_once_built():
    options = AnalysisOptions(grid_step=0.5, horizon=100)
    with pytest.raises(ValidationError):
        options.grid_step = 0.0  # a programming error, not a user's option
    assert AnalysisOptions(**options.model_dump()) == options


def test_on_a_scenario_the_step_and_the_work_are_checked_and_max_reward_filled():
    paper = Scenario.paper()
    met = AnalysisOptions(grid_step=0.5).for_scenario(paper)
    assert met.max_reward == paper.max_reward and met.grid_step == 0.5
    assert AnalysisOptions(max_reward=50.0).for_scenario(paper).max_reward == 50.0
    with pytest.raises(AnalysisError, match=r"^grid_step \(--grid-step\) 20 m is larger"):
        AnalysisOptions(grid_step=20.0).for_scenario(paper)
    with pytest.raises(AnalysisError, match=r"gives 140001 x 140001 starts \(1.96e\+10\)"):
        AnalysisOptions(grid_step=1e-4).for_scenario(paper)
    with pytest.raises(AnalysisError, match="100,000,000 random starts, more than"):
        AnalysisOptions(random_starts=10**8).for_scenario(paper)
    with pytest.raises(AnalysisError, match="a budget of 1,000,000,000 rollouts, more than"):
        AnalysisOptions(counterexamples=10**9).for_scenario(paper)


def test_the_search_alone_needs_a_budget_and_not_a_grid():
    paper = Scenario.paper()
    with pytest.raises(OptionError, match=r"counterexamples \(--counterexamples\) is needed"):
        AnalysisOptions().for_search(paper)
    # a grid too fine to run does not stop a search that runs no grid
    searched = AnalysisOptions(grid_step=1e-4, counterexamples=64).for_search(paper)
    assert searched.max_reward == paper.max_reward


@pytest.mark.parametrize(
    ("options", "theta"),
    [
        ({"theta0": 0.5}, 0.5),
        ({"theta0": 0.5, "headings": 2}, None),
        ({"theta0": 0.5, "random_starts": 10, "random_headings": True}, None),
        ({"theta0": 0.5, "random_starts": 10}, 0.5),
        ({"theta0": 0.5, "headings": 2, "search_headings": False}, 0.5),
        ({"theta0": 0.5, "search_headings": True}, None),
    ],
)
def test_the_search_covers_headings_when_the_grid_or_the_random_starts_do(options, theta):
    assert AnalysisOptions(**options).search_theta == theta


def test_analyze_takes_the_options_as_keywords_or_as_a_model(paper):
    by_keywords = analyze(SteerToTarget(paper), paper, grid_step=2.0, horizon=20, theta0=0.5)
    options = AnalysisOptions(grid_step=2.0, horizon=20, theta0=0.5)
    by_model = analyze(SteerToTarget(paper), paper, options=options)
    assert by_model.parameters == by_keywords.parameters
    assert (by_model.lyapunov_increment == by_keywords.lyapunov_increment).all()
    with pytest.raises(OptionError, match=r"not both \(horizon\)") as error:
        analyze(SteerToTarget(paper), paper, horizon=30, options=options)
    assert "\n" not in str(error.value)
    with pytest.raises(OptionError, match="options must be AnalysisOptions"):
        analyze(SteerToTarget(paper), paper, options={"grid_step": 2.0})


def test_falsify_takes_the_options_as_keywords_or_as_a_model(wall):
    by_keywords = falsify(SteerToTarget(wall), wall, horizon=60, budget=64, theta=0.0, seed=3)
    options = AnalysisOptions(horizon=60, counterexamples=64, theta0=0.0, seed=3)
    by_model = falsify(SteerToTarget(wall), wall, options=options)
    assert by_model.parameters == by_keywords.parameters
    assert by_model.best_increment == by_keywords.best_increment
