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


# -- the direction encoding (inputs.action_encoding = "direction") --------------------


@pytest.fixture(scope="module")
def direction():
    networks = Networks(action_encoding="direction")
    return networks, *networks.init(jax.random.key(0))


def test_direction_actor_is_the_atan2_of_two_outputs(direction):
    networks, actor, critic = direction
    assert actor["ActorFC3"]["kernel"].shape == (50, 2)
    assert critic["fc5"]["kernel"].shape == (2, 10)
    assert parameter_count(actor) == 2851 + 51 and parameter_count(critic) == 301 + 10
    observation = np.array([[1.0, 2.0, 0.5, 3.0], [7.0, 1.0, -2.0, 9.0]], np.float32)

    def dense(name, x):
        return x @ np.asarray(actor[name]["kernel"]) + np.asarray(actor[name]["bias"])

    relu = lambda x: np.maximum(x, 0)  # noqa: E731
    head = dense("ActorFC3", relu(dense("ActorFC2", relu(dense("ActorFC1", observation)))))
    expected = np.arctan2(head[:, 1], head[:, 0])
    got = networks.actor_apply(actor, observation)
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)


def test_direction_critic_reads_the_direction_so_it_is_continuous_across_pi(direction):
    networks, _, critic = direction
    observation = jnp.array([[3.0, 4.0, 0.0, 5.0]])
    below, above = jnp.array([math.pi - 1e-4]), jnp.array([-math.pi + 1e-4])
    np.testing.assert_allclose(
        networks.critic_apply(critic, observation, below),
        networks.critic_apply(critic, observation, above),
        atol=1e-4,
    )
    angle = Networks()
    _, angle_critic = angle.init(jax.random.key(0))
    gap = angle.critic_apply(angle_critic, observation, below) - angle.critic_apply(
        angle_critic, observation, above
    )
    assert abs(float(gap[0])) > 1e-3  # the paper's scalar input sees two different actions


def _loop_around(paper, centre, clearance, count=1000):
    """Points at a given clearance (dist_obs) around an island obstacle, in angular order."""
    from lyapunav import dynamics

    angles = np.linspace(0, 2 * np.pi, count, endpoint=False)
    radii = np.linspace(0.5, 2.0, 751)
    rays = (
        np.asarray(centre)
        + radii[None, :, None] * np.stack([np.cos(angles), np.sin(angles)], -1)[:, None, :]
    )
    distance = np.asarray(dynamics.obstacle_distance(paper, jnp.asarray(rays, jnp.float32)))
    first = np.argmax(distance >= clearance, axis=1)
    return rays[np.arange(count), first].astype(np.float32)


def _observations(paper, points):
    target = np.asarray(paper.target[:2], np.float32)
    rel = np.linalg.norm(target - points, axis=1, keepdims=True)
    return np.concatenate([points, np.zeros_like(rel), rel], axis=1)


def _winding(angles) -> int:
    steps = np.diff(np.concatenate([angles, angles[:1]]))
    return int(round(float(np.sum(np.angle(np.exp(1j * steps)))) / (2 * np.pi)))


def test_an_angle_actor_steers_into_every_island(paper):
    """The obstruction of the networks' module docstring: a real-valued angle has winding number
    0 around the block at (5, 5), the block's inward normal 1, so on the loop at clearance 0.52 m
    every angle actor has starts whose first step (0.1 m) collides."""
    from lyapunav import dynamics

    points = _loop_around(paper, (5.0, 5.0), 0.52)
    observations = _observations(paper, points)
    scaling = input_scaling(paper, "target")
    for seed in range(3):
        networks = Networks(scaling)
        actor, _ = networks.init(jax.random.key(seed))
        actions = np.asarray(networks.actor_apply(actor, observations))
        assert _winding(actions) == 0
        moved = points + 0.1 * np.stack([np.cos(actions), np.sin(actions)], -1)
        assert bool(np.any(np.asarray(dynamics.collided(paper, jnp.asarray(moved)))))


def test_a_direction_actor_can_wind_around_an_island(paper):
    """The direction encoding represents a field that circles the block at (5, 5): (u, v) =
    (-(y - 5), x - 5), built from ReLUs by hand, winds once around it, and no point of the
    loop at clearance 0.8 m steps into the block."""
    from lyapunav import dynamics

    networks = Networks(action_encoding="direction")
    actor, _ = networks.init(jax.random.key(0))
    actor = jax.tree_util.tree_map(jnp.zeros_like, actor)
    first = np.zeros((4, 50), np.float32)
    first[0, 0], first[0, 1], first[1, 2], first[1, 3] = (
        1,
        -1,
        1,
        -1,
    )  # relu(+-(x-5)), relu(+-(y-5))
    bias = np.zeros(50, np.float32)
    bias[:4] = [-5, 5, -5, 5]
    second = np.zeros((50, 50), np.float32)
    second[np.arange(4), np.arange(4)] = 1
    head = np.zeros((50, 2), np.float32)
    head[2, 0], head[3, 0], head[0, 1], head[1, 1] = -1, 1, 1, -1
    actor = {
        "ActorFC1": {"kernel": jnp.asarray(first), "bias": jnp.asarray(bias)},
        "ActorFC2": {"kernel": jnp.asarray(second), "bias": actor["ActorFC2"]["bias"]},
        "ActorFC3": {"kernel": jnp.asarray(head), "bias": actor["ActorFC3"]["bias"]},
    }
    points = _loop_around(paper, (5.0, 5.0), 0.8)
    actions = np.asarray(networks.actor_apply(actor, _observations(paper, points)))
    assert _winding(actions) == 1
    moved = points + 0.1 * np.stack([np.cos(actions), np.sin(actions)], -1)
    assert not bool(np.any(np.asarray(dynamics.collided(paper, jnp.asarray(moved)))))
