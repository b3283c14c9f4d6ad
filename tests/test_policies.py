"""Policies: the reference policy, the compiled protocol, host callbacks, and their checks."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from helpers import paper_data
from lyapunav import Scenario
from lyapunav.errors import AgentFileError, AnalysisError
from lyapunav.policies import (
    HostPolicy,
    MLPPolicy,
    SteerToTarget,
    check_actions,
    check_scenario,
    compiled,
    has_critic,
    is_compiled,
    load_policy,
    resolve_scenario,
)


class ActOnly:
    """A foreign policy: only ``act`` (numpy in, numpy out)."""

    def act(self, observation):
        return np.zeros(np.asarray(observation).shape[0], np.float32)


def test_steer_to_target_is_the_bearing_to_the_target(paper):
    policy = SteerToTarget(paper)
    observation = np.array(
        [[2.0, 12.0, 0.0, 10.0], [12.0, 2.0, 0.0, 10.0], [13.0, 13.0, 0.0, 1.4]], np.float32
    )
    expected = [0.0, math.pi / 2, -3 * math.pi / 4]
    np.testing.assert_allclose(policy.act(observation), expected, atol=1e-6)
    compiled_actions = policy.actor_apply(policy.actor_params, jnp.asarray(observation))
    np.testing.assert_allclose(np.asarray(compiled_actions), expected, atol=1e-6)


def test_steer_to_target_follows_the_scenario_target():
    data = paper_data()
    data["target"] = {"x": 2.0, "y": 2.0, "theta": 0.0}
    policy = SteerToTarget(Scenario.from_dict(data))
    assert policy.act(np.array([[2.0, 12.0, 0.0, 10.0]]))[0] == pytest.approx(-math.pi / 2)


def test_mlp_policy_has_the_paper_actor_shape_and_bounded_actions():
    policy = MLPPolicy.random(seed=3)
    shapes = [tuple(kernel.shape) for kernel, _ in policy.actor_params["layers"]]
    assert shapes == [(4, 50), (50, 50), (50, 1)]
    actions = policy.act(np.random.default_rng(0).uniform(0, 14, (64, 4)))
    assert actions.shape == (64,)
    assert np.all(np.abs(actions) <= math.pi)


def test_compiled_keeps_compiled_policies_and_wraps_the_others():
    steer = SteerToTarget()
    assert compiled(steer) is steer and is_compiled(steer)
    wrapped = compiled(ActOnly())
    assert isinstance(wrapped, HostPolicy)
    actions = wrapped.actor_apply((), jnp.zeros((5, 4), jnp.float32))
    assert np.asarray(actions).shape == (5,)
    with pytest.raises(AnalysisError, match="not a policy"):
        compiled(object())


def test_has_critic():
    class WithQ(ActOnly):
        def q(self, observation, action):
            return np.ones(len(observation))

    assert not has_critic(SteerToTarget())
    assert not has_critic(compiled(ActOnly()))
    assert has_critic(compiled(WithQ()))
    values = compiled(WithQ()).critic_apply((), jnp.zeros((3, 4)), jnp.zeros(3))
    np.testing.assert_array_equal(np.asarray(values), np.ones(3))


@pytest.mark.parametrize(
    ("act", "match"),
    [
        (lambda obs: np.zeros((len(obs), 2)), "shape"),
        (lambda obs: np.full(len(obs), np.nan), "non-finite"),
        (lambda obs: 1 / 0, "fails"),
    ],
)
def test_check_actions_rejects_bad_policies(paper, act, match):
    class Bad:
        pass

    bad = Bad()
    bad.act = act
    with pytest.raises(AnalysisError, match=match):
        check_actions(compiled(bad), paper)


def test_check_scenario_wants_the_target_the_agent_observes(paper):
    class Trained(ActOnly):
        scenario = paper

    data = paper_data()
    data["obstacles"] = {"points": [], "segment": [], "rectangle": []}
    check_scenario(Trained(), Scenario.from_dict(data))  # other obstacles: allowed
    data["target"] = {"x": 11.0, "y": 12.0, "theta": 0.0}
    with pytest.raises(AnalysisError, match="does not match the observation"):
        check_scenario(Trained(), Scenario.from_dict(data, source="moved.toml"))
    with pytest.raises(AnalysisError, match="moved.toml"):
        resolve_scenario(Trained(), Scenario.from_dict(data, source="moved.toml"))
    assert resolve_scenario(Trained(), None) is paper
    assert resolve_scenario(ActOnly(), None) is Scenario.paper()


def test_load_policy(tmp_path, open_field):
    policy = load_policy("steer-to-target", open_field)
    assert isinstance(policy, SteerToTarget) and policy.scenario is open_field
    not_an_agent = tmp_path / "notes.txt"
    not_an_agent.write_text("hello")
    with pytest.raises(AgentFileError):
        load_policy(not_an_agent)
