"""The actor and critic of Tables 1-2 (Figure 7): layers, parameter counts, shapes, scaling."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lyapunav.networks import (
    InputScaling,
    Networks,
    input_scaling,
    parameter_count,
    weight_mask,
)


@pytest.fixture(scope="module")
def params():
    return Networks().init(jax.random.key(0))


def test_parameter_counts_of_tables_1_and_2(params):
    actor, critic = params
    assert parameter_count(critic) == 301
    assert parameter_count(actor) == 2851


def test_layer_names_and_shapes_are_the_papers(params):
    actor, critic = params
    shapes = jax.tree_util.tree_map(lambda leaf: leaf.shape, (actor, critic))
    assert shapes[0] == {
        "ActorFC1": {"kernel": (4, 50), "bias": (50,)},
        "ActorFC2": {"kernel": (50, 50), "bias": (50,)},
        "ActorFC3": {"kernel": (50, 1), "bias": (1,)},
    }
    assert shapes[1] == {
        "fc1": {"kernel": (4, 10), "bias": (10,)},
        "fc2": {"kernel": (10, 10), "bias": (10,)},
        "fc5": {"kernel": (1, 10), "bias": (10,)},
        "fc3": {"kernel": (10, 10), "bias": (10,)},
        "fc4": {"kernel": (10, 1), "bias": (1,)},
    }


def test_matlab_default_initialization(params):
    actor, critic = params
    for layer in (*actor.values(), *critic.values()):
        assert np.all(layer["bias"] == 0)
        fan_in, fan_out = layer["kernel"].shape
        assert np.abs(layer["kernel"]).max() <= math.sqrt(6 / (fan_in + fan_out)) + 1e-6


def test_critic_graph_by_hand(params):
    """Figure 7a written out with numpy: fc1-relu1-fc2 + fc5, relu2, fc3, relu3, fc4."""
    _, critic = params
    observation = np.array([[1.0, 2.0, 0.5, 3.0], [7.0, 1.0, -2.0, 9.0]], np.float32)
    action = np.array([0.3, -1.2], np.float32)

    def dense(name, x):
        return x @ np.asarray(critic[name]["kernel"]) + np.asarray(critic[name]["bias"])

    relu = lambda x: np.maximum(x, 0)  # noqa: E731
    hidden = relu(dense("fc2", relu(dense("fc1", observation))) + dense("fc5", action[:, None]))
    expected = dense("fc4", relu(dense("fc3", hidden)))[:, 0]
    got = Networks().critic_apply(critic, observation, action)
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)


def test_actor_output_is_scaled_tanh(params):
    actor, _ = params
    big = jax.tree_util.tree_map(lambda leaf: leaf * 100, actor)
    observation = jax.random.normal(jax.random.key(1), (64, 4)) * 10
    actions = Networks().actor_apply(big, observation)
    assert actions.shape == (64,)
    assert float(jnp.abs(actions).max()) <= math.pi + 1e-6
    assert float(jnp.abs(actions).max()) > 3.0  # saturates near pi


def test_batch_shapes(params):
    actor, critic = params
    networks = Networks()
    assert networks.actor_apply(actor, jnp.zeros((4,))).shape == ()
    assert networks.actor_apply(actor, jnp.zeros((2, 3, 4))).shape == (2, 3)
    assert networks.critic_apply(critic, jnp.zeros((2, 3, 4)), jnp.zeros((2, 3))).shape == (2, 3)


def test_input_scaling_is_a_fixed_normalization(paper, params):
    actor, critic = params
    scaling = input_scaling(paper, "area")
    assert scaling.observation_offset == (7.0, 7.0, 0.0, 0.0)
    assert scaling.observation_scale[:3] == (7.0, 7.0, math.pi)
    assert input_scaling(paper, "none") == InputScaling()
    assert input_scaling(paper, "target").observation_offset == (12.0, 12.0, 0.0, 0.0)
    observation = jnp.array([14.0, 0.0, math.pi, 0.0])
    normalized = jnp.array([1.0, -1.0, 1.0, 0.0])
    scaled = Networks(scaling)
    np.testing.assert_allclose(
        scaled.actor_apply(actor, observation), Networks().actor_apply(actor, normalized), 1e-6
    )
    np.testing.assert_allclose(
        scaled.critic_apply(critic, observation, jnp.pi),
        Networks().critic_apply(critic, normalized, 1.0),
        rtol=1e-6,
    )
    assert parameter_count(scaled.init(jax.random.key(0))[1]) == 301


def test_weight_mask_selects_kernels_only(params):
    _, critic = params
    mask = weight_mask(critic)
    assert all(mask[name]["kernel"] and not mask[name]["bias"] for name in critic)
