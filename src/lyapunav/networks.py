"""The actor and the critic of the paper (Tables 1-2, Figure 7), in Flax linen.

Layer names are the paper's, so the weights in an agent file read like MATLAB's layer graph:

- critic (Figure 7a, Table 1): observation (4) -> fc1 (10) -> relu1 -> fc2 (10); action (1) ->
  fc5 (10); add (fc2, fc5) -> relu2 -> fc3 (10) -> relu3 -> fc4 (1). 301 parameters.
- actor (Figure 7b, Table 2): observation (4) -> ActorFC1 (50) -> ActorRelu1 -> ActorFC2 (50) ->
  ActorRelu2 -> ActorFC3 (1) -> ActorTanh -> ActorScaling (x pi). 2,851 parameters.

**Layer sizes.** The hidden widths are the paper's by default; a preset may widen them
(``actor.hidden_units``, ``critic.hidden_units``): the 10-unit critic is the bottleneck of
learning to go around obstacles (measured, issue 7). The sizes are saved in the agent file.

Weights are initialized as MATLAB's ``fullyConnectedLayer`` does by default: Glorot (Xavier)
uniform weights and zero biases.

**Input scaling.** The networks may normalize their inputs with fixed constants,
``(observation - offset) / scale`` and ``action / action_scale``, before the first layer. The
constants are not parameters (the counts above hold) and are part of the network's spec, saved in
the agent file. The ``paper`` preset uses none (offset 0, scale 1); ``tuned`` scales the inputs to
about [-1, 1] (see :func:`input_scaling`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from lyapunav.scenario import Scenario

#: The observation (SPEC.md, Observation): (x, y, theta, RelPos).
OBSERVATION_NAMES = ("x", "y", "theta", "rel_pos")
OBSERVATION_SIZE = len(OBSERVATION_NAMES)
#: ActorScaling: the actor's output is tanh(.) * pi, a steering direction in [-pi, pi].
ACTION_BOUND = math.pi

CRITIC_HIDDEN = 10  # Table 1: all FC layers of the critic have 10 outputs, except fc4
ACTOR_HIDDEN = 50  # Table 2: ActorFC1 and ActorFC2 have 50 outputs

Params = Any  # a pytree of jax arrays
ScalingKind = Literal["none", "area", "target"]


@dataclass(frozen=True)
class InputScaling:
    """Fixed input normalization of both networks (not learned; stored in the agent file)."""

    observation_offset: tuple[float, ...] = (0.0,) * OBSERVATION_SIZE
    observation_scale: tuple[float, ...] = (1.0,) * OBSERVATION_SIZE
    action_scale: float = 1.0

    def to_dict(self) -> dict[str, Any]:
        return {key: list(v) if isinstance(v, tuple) else v for key, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> InputScaling:
        return cls(
            observation_offset=tuple(float(v) for v in data["observation_offset"]),
            observation_scale=tuple(float(v) for v in data["observation_scale"]),
            action_scale=float(data["action_scale"]),
        )


def input_scaling(scenario: Scenario, kind: ScalingKind) -> InputScaling:
    """The input scaling of a preset: ``none`` (the paper), ``area`` or ``target``.

    ``area`` maps x and y from the navigation area to [-1, 1], theta by 1/pi, RelPos by the
    area's diagonal (to about [0, 1]) and the critic's action input by 1/pi. ``target`` scales
    the same but centres x and y on the target: with zero initial biases (MATLAB's
    initialization) every ReLU of the first layers then starts as a half-plane through the
    target, the natural features of a bearing to it.
    """
    if kind == "none":
        return InputScaling()
    x_min, x_max, y_min, y_max = scenario.area
    diagonal = math.hypot(x_max - x_min, y_max - y_min)
    centre = ((x_min + x_max) / 2, (y_min + y_max) / 2)
    if kind == "target":
        centre = scenario.target[:2]
    return InputScaling(
        observation_offset=(*centre, 0.0, 0.0),
        observation_scale=((x_max - x_min) / 2, (y_max - y_min) / 2, math.pi, diagonal),
        action_scale=ACTION_BOUND,
    )


def _dense(features: int, name: str) -> nn.Dense:
    return nn.Dense(
        features,
        name=name,
        kernel_init=nn.initializers.glorot_uniform(),
        bias_init=nn.initializers.zeros,
    )


def _normalized(observation: jnp.ndarray, scaling: InputScaling) -> jnp.ndarray:
    offset = jnp.asarray(scaling.observation_offset, jnp.float32)
    scale = jnp.asarray(scaling.observation_scale, jnp.float32)
    return (jnp.asarray(observation, jnp.float32) - offset) / scale


class Critic(nn.Module):
    """Q(observation, action), Table 1 and Figure 7a. Shapes: (..., 4), (...,) -> (...,)."""

    scaling: InputScaling = InputScaling()
    hidden: int = CRITIC_HIDDEN

    @nn.compact
    def __call__(self, observation: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
        observation_path = _dense(self.hidden, "fc1")(_normalized(observation, self.scaling))
        observation_path = _dense(self.hidden, "fc2")(nn.relu(observation_path))  # relu1
        action_input = jnp.asarray(action, jnp.float32)[..., None] / self.scaling.action_scale
        action_path = _dense(self.hidden, "fc5")(action_input)
        hidden = nn.relu(observation_path + action_path)  # add, relu2
        hidden = nn.relu(_dense(self.hidden, "fc3")(hidden))  # relu3
        return _dense(1, "fc4")(hidden)[..., 0]


class Actor(nn.Module):
    """pi(observation), Table 2, Figure 7b: steering direction in [-pi, pi]; (..., 4) -> (...,)."""

    scaling: InputScaling = InputScaling()
    hidden: int = ACTOR_HIDDEN

    @nn.compact
    def __call__(self, observation: jnp.ndarray) -> jnp.ndarray:
        hidden = nn.relu(_dense(self.hidden, "ActorFC1")(_normalized(observation, self.scaling)))
        hidden = nn.relu(_dense(self.hidden, "ActorFC2")(hidden))  # ActorRelu1, ActorRelu2
        return jnp.tanh(_dense(1, "ActorFC3")(hidden)[..., 0]) * ACTION_BOUND  # tanh, scaling


@dataclass(frozen=True)
class Networks:
    """The pair of networks for one input scaling and layer sizes, with pure ``init`` and
    ``apply`` functions. The defaults are the paper's (Tables 1-2)."""

    scaling: InputScaling = InputScaling()
    actor_hidden: int = ACTOR_HIDDEN
    critic_hidden: int = CRITIC_HIDDEN

    @property
    def actor(self) -> Actor:
        return Actor(self.scaling, self.actor_hidden)

    @property
    def critic(self) -> Critic:
        return Critic(self.scaling, self.critic_hidden)

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> Networks:
        """The networks an ``agent.json`` describes (:meth:`spec`); sizes default to the paper's
        (files written before the sizes were configurable)."""
        return cls(
            InputScaling.from_dict(spec["input_scaling"]),
            int(spec["actor"]["layers"][0][1]),
            int(spec["critic"]["observation_path"][0][1]),
        )

    def init(self, key: jax.Array) -> tuple[Params, Params]:
        """Fresh (actor_params, critic_params), Glorot-uniform weights and zero biases."""
        actor_key, critic_key = jax.random.split(key)
        observation = jnp.zeros((OBSERVATION_SIZE,), jnp.float32)
        actor_params = self.actor.init(actor_key, observation)["params"]
        critic_params = self.critic.init(critic_key, observation, jnp.zeros(()))["params"]
        return actor_params, critic_params

    @property
    def actor_apply(self) -> Callable[[Params, jnp.ndarray], jnp.ndarray]:
        """Pure: (actor_params, observation (..., 4)) -> action (...,).

        The same function object for equal scalings, so that jit caches keyed on it are shared.
        """
        return _actor_apply(self.scaling, self.actor_hidden)

    @property
    def critic_apply(self) -> Callable[[Params, jnp.ndarray, jnp.ndarray], jnp.ndarray]:
        """Pure: (critic_params, observation (..., 4), action (...,)) -> Q (...,)."""
        return _critic_apply(self.scaling, self.critic_hidden)

    def spec(self) -> dict[str, Any]:
        """The network description saved in ``agent.json`` (layers as in Tables 1-2)."""
        return {
            "framework": "flax.linen",
            "initialization": "glorot_uniform weights, zero biases",
            "actor": {
                "layers": [
                    ["ActorFC1", self.actor_hidden],
                    ["ActorRelu1"],
                    ["ActorFC2", self.actor_hidden],
                    ["ActorRelu2"],
                    ["ActorFC3", 1],
                    ["ActorTanh"],
                    ["ActorScaling", ACTION_BOUND],
                ],
            },
            "critic": {
                "observation_path": [
                    ["fc1", self.critic_hidden],
                    ["relu1"],
                    ["fc2", self.critic_hidden],
                ],
                "action_path": [["fc5", self.critic_hidden]],
                "common_path": [
                    ["add"],
                    ["relu2"],
                    ["fc3", self.critic_hidden],
                    ["relu3"],
                    ["fc4", 1],
                ],
            },
            "input_scaling": self.scaling.to_dict(),
        }


@functools.cache
def _actor_apply(scaling: InputScaling, hidden: int):
    actor = Actor(scaling, hidden)

    def actor_apply(params: Params, observation: jnp.ndarray) -> jnp.ndarray:
        return actor.apply({"params": params}, observation)

    return actor_apply


@functools.cache
def _critic_apply(scaling: InputScaling, hidden: int):
    critic = Critic(scaling, hidden)

    def critic_apply(params: Params, observation: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
        return critic.apply({"params": params}, observation, action)

    return critic_apply


def parameter_count(params: Params) -> int:
    """The number of scalars in a parameter pytree."""
    return sum(int(leaf.size) for leaf in jax.tree_util.tree_leaves(params))


def weight_mask(params: Params) -> Params:
    """True at the weight matrices (``kernel``), False at the biases: L2 applies to weights only."""
    return jax.tree_util.tree_map_with_path(
        lambda path, _: getattr(path[-1], "key", None) == "kernel", params
    )
