"""The actor and the critic of the paper (Tables 1-2, Figure 7), in Flax linen.

Layer names are the paper's, so the weights in an agent file read like MATLAB's layer graph:

- critic (Figure 7a, Table 1): observation (4) -> fc1 (10) -> relu1 -> fc2 (10); action (1) ->
  fc5 (10); add (fc2, fc5) -> relu2 -> fc3 (10) -> relu3 -> fc4 (1). 301 parameters.
- actor (Figure 7b, Table 2): observation (4) -> ActorFC1 (50) -> ActorRelu1 -> ActorFC2 (50) ->
  ActorRelu2 -> ActorFC3 (1) -> ActorTanh -> ActorScaling (x pi). 2,851 parameters.

**Layer sizes.** The hidden widths are the paper's by default; a preset may widen them
(``actor.hidden_units``, ``critic.hidden_units``): the 10-unit critic is the bottleneck of
learning to go around obstacles (measured). The sizes are saved in the agent file.

Weights are initialized as MATLAB's ``fullyConnectedLayer`` does by default: Glorot (Xavier)
uniform weights and zero biases.

**Action encoding.** The paper's actor ends in tanh x pi, a real number in [-pi, pi] (``angle``).
Any continuous real-valued angle has winding number 0 around a loop, while the inward normal of a
loop around an obstacle has winding number 1: so on every curve at a clearance c around an island
obstacle there is a start where such an actor steers straight at the obstacle, and for
c < collision distance + V dt it collides on its first step. No ``angle`` actor is stable (Eq. 19)
on all starts near an island (the last violations of the guided agents are such first-step
collisions behind each block). The ``direction`` encoding escapes that: ActorFC3 has 2 outputs
(u, v) and the steering direction is atan2(v, u), whose direction field may wind around an
obstacle (its zero lies inside it); the critic reads the action as (cos U3, sin U3), continuous
across +-pi, in fc5 (2 inputs). The encoding is saved in the agent file.

**Input scaling.** The networks may normalize their inputs with fixed constants,
``(observation - offset) / scale`` and ``action / action_scale``, before the first layer. The
constants are not parameters (the counts above hold) and are part of the network's spec, saved in
the agent file. The ``paper`` preset uses none (offset 0, scale 1); ``tuned`` scales the inputs to
about [-1, 1] (see :func:`input_scaling`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from lyapunav.scenario import Scenario
from lyapunav.scenario_spec import FLOAT32_MAX, FLOAT32_TINY

#: The observation (SPEC.md, Observation): (x, y, theta, RelPos).
OBSERVATION_NAMES = ("x", "y", "theta", "rel_pos")
OBSERVATION_SIZE = len(OBSERVATION_NAMES)
#: ActorScaling: the actor's output is tanh(.) * pi, a steering direction in [-pi, pi].
ACTION_BOUND = math.pi

CRITIC_HIDDEN = 10  # Table 1: all FC layers of the critic have 10 outputs, except fc4
ACTOR_HIDDEN = 50  # Table 2: ActorFC1 and ActorFC2 have 50 outputs

Params = Any  # a pytree of jax arrays
ScalingKind = Literal["none", "area", "target"]
ActionEncoding = Literal["angle", "direction"]
#: The pure, jax-traceable actor: (actor_params, observation (..., 4)) -> action (...,).
ActorApply = Callable[[Params, jax.Array], jax.Array]
#: The pure critic: (critic_params, observation (..., 4), action (...,)) -> Q (...,).
CriticApply = Callable[[Params, jax.Array, jax.Array], jax.Array]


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
        """The scaling of :meth:`to_dict`; a value that cannot normalize (not 4 finite offsets,
        a scale that is not positive and finite in float32) raises :class:`SpecError`."""
        if not isinstance(data, dict):
            raise SpecError(None, f"must be a table of {', '.join(_SCALING_KEYS)}")
        return cls(
            observation_offset=_numbers(data, "observation_offset", positive=False),
            observation_scale=_numbers(data, "observation_scale", positive=True),
            action_scale=_number("action_scale", _present(data, "action_scale"), positive=True),
        )


_SCALING_KEYS = ("observation_offset", "observation_scale", "action_scale")


class SpecError(ValueError):
    """A network spec that does not describe these networks: the key (dotted, or None for the
    whole spec) and the problem."""

    def __init__(self, key: str | None, problem: str):
        super().__init__(f"{key}: {problem}" if key else problem)
        self.key, self.problem = key, problem


def _number(key: str, value: Any, positive: bool) -> float:
    """A finite float32 number (positive and normal when ``positive``: it divides)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SpecError(key, f"must be a number, got {value!r}")
    if not abs(value) <= FLOAT32_MAX:
        raise SpecError(key, f"must be finite in float32, got {value!r}")
    if positive and not value >= FLOAT32_TINY:
        raise SpecError(key, f"must be positive (it divides the input), got {value!r}")
    return float(value)


def _present(data: dict[str, Any], key: str) -> Any:
    if key not in data:
        raise SpecError(key, "missing")
    return data[key]


def _numbers(data: dict[str, Any], key: str, positive: bool) -> tuple[float, ...]:
    values = _present(data, key)
    if not isinstance(values, list) or len(values) != OBSERVATION_SIZE:
        got = f"{len(values)} entries" if isinstance(values, list) else repr(values)
        problem = (
            f"must list {OBSERVATION_SIZE} numbers ({', '.join(OBSERVATION_NAMES)}), got {got}"
        )
        raise SpecError(key, problem)
    return tuple(_number(f"{key}[{i}]", value, positive) for i, value in enumerate(values))


def _scaling(spec: dict[str, Any]) -> InputScaling:
    """The input scaling of a spec; its errors name the key under ``input_scaling``."""
    if "input_scaling" not in spec:
        raise SpecError("input_scaling", "missing")
    try:
        return InputScaling.from_dict(spec["input_scaling"])
    except SpecError as exc:
        key = _key(["input_scaling", *([exc.key] if exc.key else [])])
        raise SpecError(key, exc.problem) from None


def _width(spec: dict[str, Any], *path: str | int) -> int:
    """The width of the first dense layer of a path of the spec: a positive whole number."""
    value: Any = spec
    for depth, part in enumerate(path):
        key = _key(path[: depth + 1])
        if isinstance(part, int):
            if not isinstance(value, list) or len(value) <= part:
                raise SpecError(key, "missing")
        elif not isinstance(value, dict) or part not in value:
            raise SpecError(key, "missing")
        value = value[part]
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise SpecError(_key(path), f"must be a width of at least 1 unit, got {value!r}")
    return value


def _key(path: Sequence[str | int]) -> str:
    text = ""
    for part in path:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else part)
    return text


def _first_difference(given: Any, expected: Any, key: str) -> tuple[str, Any, Any] | None:
    """The first place (dotted key, given, expected) where two spec parts differ."""
    if isinstance(expected, dict) and isinstance(given, dict):
        for name in expected:
            if name not in given:
                return f"{key}.{name}", "missing", expected[name]
            found = _first_difference(given[name], expected[name], f"{key}.{name}")
            if found:
                return found
        return None
    if isinstance(expected, list) and isinstance(given, list) and len(given) == len(expected):
        for index, (mine, theirs) in enumerate(zip(given, expected, strict=True)):
            found = _first_difference(mine, theirs, f"{key}[{index}]")
            if found:
                return found
        return None
    same = type(given) is type(expected) or {type(given), type(expected)} <= {int, float}
    return None if same and given == expected else (key, given, expected)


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


def _normalized(observation: jax.Array, scaling: InputScaling) -> jax.Array:
    offset = jnp.asarray(scaling.observation_offset, jnp.float32)
    scale = jnp.asarray(scaling.observation_scale, jnp.float32)
    return (jnp.asarray(observation, jnp.float32) - offset) / scale


class Critic(nn.Module):
    """Q(observation, action), Table 1 and Figure 7a. Shapes: (..., 4), (...,) -> (...,)."""

    scaling: InputScaling = InputScaling()
    hidden: int = CRITIC_HIDDEN
    encoding: ActionEncoding = "angle"

    @nn.compact
    def __call__(self, observation: jax.Array, action: jax.Array) -> jax.Array:
        observation_path = _dense(self.hidden, "fc1")(_normalized(observation, self.scaling))
        observation_path = _dense(self.hidden, "fc2")(nn.relu(observation_path))  # relu1
        action = jnp.asarray(action, jnp.float32)
        if self.encoding == "direction":
            action_input = jnp.stack([jnp.cos(action), jnp.sin(action)], axis=-1)
        else:
            action_input = action[..., None] / self.scaling.action_scale
        action_path = _dense(self.hidden, "fc5")(action_input)
        hidden = nn.relu(observation_path + action_path)  # add, relu2
        hidden = nn.relu(_dense(self.hidden, "fc3")(hidden))  # relu3
        return _dense(1, "fc4")(hidden)[..., 0]


class Actor(nn.Module):
    """pi(observation), Table 2, Figure 7b: steering direction in [-pi, pi]; (..., 4) -> (...,)."""

    scaling: InputScaling = InputScaling()
    hidden: int = ACTOR_HIDDEN
    encoding: ActionEncoding = "angle"

    @nn.compact
    def __call__(self, observation: jax.Array) -> jax.Array:
        hidden = nn.relu(_dense(self.hidden, "ActorFC1")(_normalized(observation, self.scaling)))
        hidden = nn.relu(_dense(self.hidden, "ActorFC2")(hidden))  # ActorRelu1, ActorRelu2
        if self.encoding == "direction":  # ActorAtan2 (module docstring)
            direction = _dense(2, "ActorFC3")(hidden)
            return jnp.arctan2(direction[..., 1], direction[..., 0])
        return jnp.tanh(_dense(1, "ActorFC3")(hidden)[..., 0]) * ACTION_BOUND  # tanh, scaling


@dataclass(frozen=True)
class Networks:
    """The pair of networks for one input scaling and layer sizes, with pure ``init`` and
    ``apply`` functions. The defaults are the paper's (Tables 1-2)."""

    scaling: InputScaling = InputScaling()
    actor_hidden: int = ACTOR_HIDDEN
    critic_hidden: int = CRITIC_HIDDEN
    action_encoding: ActionEncoding = "angle"

    @property
    def actor(self) -> Actor:
        return Actor(self.scaling, self.actor_hidden, self.action_encoding)

    @property
    def critic(self) -> Critic:
        return Critic(self.scaling, self.critic_hidden, self.action_encoding)

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> Networks:
        """The networks an ``agent.json`` describes (:meth:`spec`).

        The widths are read from the first layer of each network and the encoding from the
        actor's head; the whole layer lists must then be those of :meth:`spec` (same layers,
        same widths everywhere), and the input scaling must be able to normalize. Anything else
        raises :class:`SpecError` naming the key (``actor.layers[2]``) and the problem.
        """
        if not isinstance(spec, dict):
            raise SpecError(None, "must be a table with actor, critic and input_scaling")
        actor_width = _width(spec, "actor", "layers", 0, 1)
        critic_width = _width(spec, "critic", "observation_path", 0, 1)
        layers = spec["actor"]["layers"]
        heads = [layer[0] for layer in layers if isinstance(layer, list) and layer]
        encoding = "direction" if "ActorAtan2" in heads else "angle"
        networks = cls(_scaling(spec), actor_width, critic_width, encoding)
        expected = networks.spec()
        for part in ("actor", "critic"):
            found = _first_difference(spec[part], expected[part], part)
            if found:
                key, given, wanted = found
                problem = (
                    f"is {given!r}, expected {wanted!r} (the layers of Tables 1-2 at these widths)"
                )
                raise SpecError(key, "missing" if given == "missing" else problem)
        return networks

    def init(self, key: jax.Array, heading: bool = True) -> tuple[Params, Params]:
        """Fresh (actor_params, critic_params), Glorot-uniform weights and zero biases; without
        ``heading``, the heading input's weights zero (:func:`without_heading`)."""
        actor_key, critic_key = jax.random.split(key)
        observation = jnp.zeros((OBSERVATION_SIZE,), jnp.float32)
        actor_params = self.actor.init(actor_key, observation)["params"]
        critic_params = self.critic.init(critic_key, observation, jnp.zeros(()))["params"]
        params = actor_params, critic_params
        return params if heading else without_heading(params)

    @property
    def actor_apply(self) -> ActorApply:
        """Pure: (actor_params, observation (..., 4)) -> action (...,).

        The same function object for equal scalings, so that jit caches keyed on it are shared.
        """
        return _actor_apply(self.scaling, self.actor_hidden, self.action_encoding)

    @property
    def critic_apply(self) -> CriticApply:
        """Pure: (critic_params, observation (..., 4), action (...,)) -> Q (...,)."""
        return _critic_apply(self.scaling, self.critic_hidden, self.action_encoding)

    def spec(self) -> dict[str, Any]:
        """The network description saved in ``agent.json`` (layers as in Tables 1-2)."""
        head = [["ActorFC3", 1], ["ActorTanh"], ["ActorScaling", ACTION_BOUND]]
        if self.action_encoding == "direction":
            head = [["ActorFC3", 2], ["ActorAtan2"]]
        return {
            "framework": "flax.linen",
            "initialization": "glorot_uniform weights, zero biases",
            "action_encoding": self.action_encoding,
            "actor": {
                "layers": [
                    ["ActorFC1", self.actor_hidden],
                    ["ActorRelu1"],
                    ["ActorFC2", self.actor_hidden],
                    ["ActorRelu2"],
                    *head,
                ],
            },
            "critic": {
                "observation_path": [
                    ["fc1", self.critic_hidden],
                    ["relu1"],
                    ["fc2", self.critic_hidden],
                ],
                "action_path": [
                    *([["ActionDirection"]] if self.action_encoding == "direction" else []),
                    ["fc5", self.critic_hidden],
                ],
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
def _actor_apply(
    scaling: InputScaling, hidden: int, encoding: ActionEncoding = "angle"
) -> ActorApply:
    actor = Actor(scaling, hidden, encoding)

    def actor_apply(params: Params, observation: jax.Array) -> jax.Array:
        return actor.apply({"params": params}, observation)

    return actor_apply


@functools.cache
def _critic_apply(
    scaling: InputScaling, hidden: int, encoding: ActionEncoding = "angle"
) -> CriticApply:
    critic = Critic(scaling, hidden, encoding)

    def critic_apply(params: Params, observation: jax.Array, action: jax.Array) -> jax.Array:
        return critic.apply({"params": params}, observation, action)

    return critic_apply


def parameter_count(params: Params) -> int:
    """The number of scalars in a parameter pytree."""
    return sum(int(leaf.size) for leaf in jax.tree_util.tree_leaves(params))


#: The layers that read the observation, and the row of their kernels that weighs the heading.
OBSERVATION_LAYERS = ("ActorFC1", "fc1")
HEADING_INPUT = OBSERVATION_NAMES.index("theta")


def without_heading(params: Params) -> Params:
    """``params`` (a network's, or its gradient; batched or not) with the weights of the heading
    input set to zero: a network that moves alike from every start heading (preset option
    ``inputs.heading = "ignored"``)."""

    def zeroed(path, leaf):
        keys = [getattr(entry, "key", None) for entry in path[-2:]]
        if keys[-1] == "kernel" and keys[0] in OBSERVATION_LAYERS:
            return leaf.at[..., HEADING_INPUT, :].set(0)
        return leaf

    return jax.tree_util.tree_map_with_path(zeroed, params)


def reads_heading(*params: Params) -> bool:
    """Whether any of these networks has a heading weight that is not zero."""
    changed = jax.tree_util.tree_map(
        lambda a, b: bool(jnp.any(a != b)), params, without_heading(params)
    )
    return any(jax.tree_util.tree_leaves(changed))


def weight_mask(params: Params) -> Params:
    """True at the weight matrices (``kernel``), False at the biases: L2 applies to weights only."""
    return jax.tree_util.tree_map_with_path(
        lambda path, _: getattr(path[-1], "key", None) == "kernel", params
    )
