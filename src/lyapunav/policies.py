"""Policies: what closes the loop s(t+1) = f(s(t), pi(s(t))) of Eq. 18.

Two kinds of policy drive the rollouts and the Lyapunov analysis:

- a :class:`CompiledPolicy` provides ``actor_apply(params, observation)``, a pure, jax-traceable
  function, and its ``actor_params``; it runs inside the compiled rollout, the parameters passed
  as arguments so that one compiled program serves every policy with the same function and
  parameter shapes. Agents (:func:`lyapunav.load_agent`) are compiled policies; they also
  provide ``critic_apply`` and ``critic_params`` for the critic value of Figure 4.
- any other object with ``act(observation) -> actions`` (a :class:`Policy`: a numpy function, a
  PyTorch model wrapped by the user) runs through :func:`jax.pure_callback`, once per step for
  all starts at once (:class:`HostPolicy`). ``q(observation, actions)``, if present, is its critic.

Observations are (x, y, theta, RelPos), shape (N, 4) (SPEC.md, Observation); actions are the
steering direction U3 in radians, shape (N,). The rollout clips actions to [-pi, pi], the action
space of the environment.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from lyapunav import dynamics
from lyapunav.agent import load_agent
from lyapunav.errors import AnalysisError
from lyapunav.onnx_io import OnnxMLP, read_onnx
from lyapunav.sb3 import CRITIC_APPLY, critic_params, read_sb3
from lyapunav.scenario import Scenario

#: Bound of the steering direction U3 (the environment's action space).
ACTION_BOUND = math.pi
#: A policy's actor inside compiled code: ``actor_apply(actor_params, observation) -> action``.
ActorApply = Callable[[Any, jax.Array], jax.Array]


class NonFiniteActionError(AnalysisError):
    """The policy returned NaN or an infinity as an action: its rollouts have no outcome."""


@runtime_checkable
class Policy(Protocol):
    """Anything that maps a batch of observations (N, 4) to steering directions (N,) in radians."""

    def act(self, observation: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class CompiledPolicy(Protocol):
    """A policy that runs inside compiled code: ``actor_apply(actor_params, obs (..., 4))``.

    Optionally also ``critic_apply(critic_params, obs (..., 4), action (...,)) -> Q (...,)`` and
    ``critic_params`` (Eq. 17), for ``value="critic"``.
    """

    @property
    def actor_params(self) -> Any: ...

    def actor_apply(self, params: Any, observation: jax.Array) -> jax.Array: ...


def _bearing(params: dict[str, jax.Array], observation: jax.Array) -> jax.Array:
    target = params["target"]
    return jnp.arctan2(target[1] - observation[..., 1], target[0] - observation[..., 0])


class SteerToTarget:
    """The reference policy: steer straight at the target, U3 = atan2(y_t - y, x_t - x).

    It reads x and y from the observation (SPEC.md, Observation) and knows the target's
    position, a parameter, so one compiled program serves every target. On a map without
    obstacles it reaches the goal from everywhere and its Lyapunov increment (Eq. 19) is
    negative everywhere off the target peak; behind an obstacle it collides.
    """

    def __init__(self, scenario: Scenario | str | None = None):
        self.scenario = Scenario.resolve(scenario)
        target_x, target_y, _ = self.scenario.target
        self.actor_params = {"target": jnp.asarray([target_x, target_y], jnp.float32)}

    actor_apply = staticmethod(_bearing)

    def act(self, observation: ArrayLike) -> np.ndarray:
        """The bearing to the target, (N, 4) -> (N,) radians (numpy)."""
        observation = np.asarray(observation, np.float32)
        target_x, target_y, _ = self.scenario.target
        bearing = np.arctan2(target_y - observation[..., 1], target_x - observation[..., 0])
        return bearing.astype(np.float32)

    def __repr__(self) -> str:
        return f"SteerToTarget(scenario={self.scenario.name!r})"


def _hidden(params: dict[str, Any], observation: jax.Array, activation: Any) -> jax.Array:
    """The last layer's outputs of a feed-forward network with ``activation`` between, on the
    observation normalized as the agents' networks normalize it, (observation - offset) / scale
    (:class:`lyapunav.networks.InputScaling`; offset 0 and scale 1 leave it exactly as is)."""
    observation = jnp.asarray(observation, jnp.float32)
    hidden = (observation - params["observation_offset"]) / params["observation_scale"]
    layers = params["layers"]
    for index, (kernel, bias) in enumerate(layers):
        hidden = hidden @ kernel + bias
        if index < len(layers) - 1:
            hidden = activation(hidden)
    return hidden


#: The activations between the layers of an :class:`MLPPolicy`.
MLP_ACTIVATIONS = {"relu": jax.nn.relu, "tanh": jnp.tanh, "sigmoid": jax.nn.sigmoid}
#: The outputs of an :class:`MLPPolicy`: ``tanh`` x scale, clipped to [-scale, scale], or the
#: direction encoding's atan2(v, u) of the last layer's two outputs (u, v)
#: (:mod:`lyapunav.networks`, Action encoding).
MLP_OUTPUTS = ("tanh", "clip", "atan2")


def _mlp_apply(activation: str, output: str) -> ActorApply:
    between = MLP_ACTIVATIONS[activation]

    def actor_apply(params: dict[str, Any], observation: jax.Array) -> jax.Array:
        hidden = _hidden(params, observation, between)
        if output == "atan2":
            return jnp.arctan2(hidden[..., 1], hidden[..., 0])
        if output == "clip":
            return jnp.clip(hidden[..., 0], -params["scale"], params["scale"])
        return jnp.tanh(hidden[..., 0]) * params["scale"]

    return actor_apply


#: The actor function per (hidden activation, output): one function object each, so that the
#: compiled programs of equal networks are shared.
MLP_APPLY = {
    (activation, output): _mlp_apply(activation, output)
    for activation in MLP_ACTIVATIONS
    for output in MLP_OUTPUTS
}
_JITTED_MLP = {key: jax.jit(apply) for key, apply in MLP_APPLY.items()}


class MLPPolicy:
    """A feed-forward actor from plain weight arrays: the observation normalized,
    (observation - ``observation_offset``) / ``observation_scale`` (default: as it is), the
    layers with ``activation`` (relu, tanh or sigmoid) between them, then the output: ``tanh``
    x ``scale`` (squashed), clipped to [-scale, scale] (``clip``), or ``atan2`` of the last
    layer's two outputs (u, v), the direction encoding of :mod:`lyapunav.networks`.

    The shape of the paper's actor (Table 2: 4-50-50-1, ActorTanh, ActorScaling) by default;
    useful to analyze weights exported from elsewhere (Stable-Baselines3, :mod:`lyapunav.sb3`;
    ONNX graphs, :mod:`lyapunav.onnx_io`) and in benchmarks (:meth:`random`). ``layers`` is a
    list of (kernel (inputs, outputs), bias (outputs,)) pairs; ``path``: the file the weights
    came from, if any; ``scenario``: the scenario it was trained in, if known (the default
    scenario of an analysis, and checked against the one given, as an agent's is).
    """

    def __init__(
        self,
        layers: list[tuple[ArrayLike, ArrayLike]],
        scale: float = ACTION_BOUND,
        activation: str = "relu",
        output: str = "tanh",
        path: str | Path | None = None,
        observation_offset: ArrayLike = (0.0, 0.0, 0.0, 0.0),
        observation_scale: ArrayLike = (1.0, 1.0, 1.0, 1.0),
        scenario: Scenario | None = None,
    ):
        if (activation, output) not in MLP_APPLY:
            raise AnalysisError(
                f"an MLP policy takes activation {', '.join(MLP_ACTIVATIONS)} and output "
                f"{', '.join(MLP_OUTPUTS)}, not {activation!r} and {output!r}"
            )
        if output == "atan2" and np.shape(layers[-1][1]) != (2,):
            raise AnalysisError("an MLP policy with output atan2 needs 2 outputs (u, v)")
        self.actor_params = {
            "layers": [
                (jnp.asarray(kernel, jnp.float32), jnp.asarray(bias, jnp.float32))
                for kernel, bias in layers
            ],
            "scale": jnp.asarray(scale, jnp.float32),
            "observation_offset": jnp.asarray(observation_offset, jnp.float32).reshape(4),
            "observation_scale": jnp.asarray(observation_scale, jnp.float32).reshape(4),
        }
        self.activation, self.output, self.path = activation, output, path
        self.scenario = scenario
        self.actor_apply = MLP_APPLY[(activation, output)]

    @classmethod
    def random(cls, seed: int = 0, sizes: tuple[int, ...] = (4, 50, 50, 1)) -> MLPPolicy:
        """Glorot-uniform weights and zero biases; default sizes are the paper's actor."""
        rng = np.random.default_rng(seed)
        layers = []
        for inputs, outputs in zip(sizes[:-1], sizes[1:], strict=True):
            limit = math.sqrt(6.0 / (inputs + outputs))
            layers.append((rng.uniform(-limit, limit, (inputs, outputs)), np.zeros(outputs)))
        return cls(layers)

    def act(self, observation: ArrayLike) -> np.ndarray:
        """The action (N, 4) -> (N,) in numpy, through the same function as the compiled path."""
        jitted = _JITTED_MLP[(self.activation, self.output)]
        return np.asarray(jitted(self.actor_params, jnp.asarray(observation, jnp.float32)))


class HostPolicy:
    """Any :class:`Policy` (``act``, optional ``q``) as a compiled policy, via host callbacks.

    Inside the compiled rollout, each step calls ``policy.act`` once with the observations of all
    starts, (N, 4) float32 numpy, and expects (N,) actions back.
    """

    def __init__(self, policy: Any):
        self.policy = policy
        self.actor_params: tuple = ()
        self.critic_params: tuple = ()

    def _act(self, observation: np.ndarray) -> np.ndarray:
        actions = np.asarray(self.policy.act(np.asarray(observation, np.float32)), np.float32)
        return actions.reshape(observation.shape[:-1])

    def _q(self, observation: np.ndarray, action: np.ndarray) -> np.ndarray:
        values = self.policy.q(np.asarray(observation, np.float32), np.asarray(action, np.float32))
        return np.asarray(values, np.float32).reshape(observation.shape[:-1])

    def actor_apply(self, params: Any, observation: jax.Array) -> jax.Array:
        shape = jax.ShapeDtypeStruct(observation.shape[:-1], jnp.float32)
        return jax.pure_callback(self._act, shape, observation)

    def critic_apply(self, params: Any, observation: jax.Array, action: jax.Array) -> jax.Array:
        shape = jax.ShapeDtypeStruct(observation.shape[:-1], jnp.float32)
        return jax.pure_callback(self._q, shape, observation, action)

    @property
    def has_critic(self) -> bool:
        return callable(getattr(self.policy, "q", None))

    def __repr__(self) -> str:
        return f"HostPolicy({self.policy!r})"


def is_compiled(policy: Any) -> bool:
    """Whether the policy provides ``actor_apply`` and ``actor_params`` (runs compiled)."""
    return callable(getattr(policy, "actor_apply", None)) and hasattr(policy, "actor_params")


def has_critic(policy: Any) -> bool:
    """Whether the policy can give Q(s, a): ``critic_apply`` + ``critic_params``, or ``q``."""
    if isinstance(policy, HostPolicy):
        return policy.has_critic
    if is_compiled(policy):
        return callable(getattr(policy, "critic_apply", None)) and hasattr(policy, "critic_params")
    return callable(getattr(policy, "q", None))


def compiled(policy: Any) -> CompiledPolicy:
    """The policy as a :class:`CompiledPolicy`: itself, or a :class:`HostPolicy` around ``act``.

    Anything else raises :class:`~lyapunav.errors.AnalysisError`.
    """
    if is_compiled(policy):
        return policy
    if isinstance(policy, Policy):
        return HostPolicy(policy)
    raise AnalysisError(
        f"{type(policy).__name__} is not a policy: it needs act(observation) or "
        "actor_apply(params, observation) and actor_params"
    )


def describe(policy: Any) -> dict[str, Any]:
    """A short JSON-able description of a policy, saved with analysis results."""
    inner = policy.policy if isinstance(policy, HostPolicy) else policy
    info: dict[str, Any] = {"type": f"{type(inner).__module__}.{type(inner).__qualname__}"}
    path = getattr(inner, "path", None)
    if path is not None:
        info["path"] = str(path)
    info["compiled"] = is_compiled(inner)
    return info


def check_actions(policy: Any, scenario: Scenario) -> None:
    """Call the policy once on two observations and check the shape and values it returns.

    Catches, before any compilation, a policy that does not take the 4 observations of this
    scenario or returns something other than one finite steering direction per observation.
    """
    observation = np.asarray(
        [[*scenario.target[:2], 0.0, 0.0], [scenario.area[0], scenario.area[2], 0.0, 1.0]],
        np.float32,
    )
    name = type(policy.policy if isinstance(policy, HostPolicy) else policy).__name__
    try:
        actions = np.asarray(policy.actor_apply(policy.actor_params, jnp.asarray(observation)))
    except AnalysisError:
        raise
    except Exception as exc:
        raise AnalysisError(
            f"policy {name} fails on observations (x, y, theta, RelPos) of shape (2, 4): {exc}"
        ) from None
    if actions.shape != (2,):
        raise AnalysisError(
            f"policy {name} returned actions of shape {actions.shape} for observations of shape "
            "(2, 4); expected (2,)"
        )
    if not np.isfinite(actions).all():
        raise NonFiniteActionError(f"policy {name} returned non-finite actions {actions.tolist()}")


def check_scenario(policy: Any, scenario: Scenario) -> None:
    """The scenario must give the observation that the policy was trained on.

    RelPos (Eq. 6) is measured from the target: an agent trained for one target observes
    nonsense under another. Maps with other obstacles, areas or constants are allowed (a
    robustness test).
    """
    own = getattr(policy.policy if isinstance(policy, HostPolicy) else policy, "scenario", None)
    if not isinstance(own, Scenario) or own is scenario:
        return
    if not np.allclose(own.target[:2], scenario.target[:2], atol=1e-9):
        where = getattr(policy, "path", None) or type(policy).__name__
        raise AnalysisError(
            f"{scenario.source}: target ({scenario.target[0]:g}, {scenario.target[1]:g}) does "
            f"not match the observation of {where}, trained for the target "
            f"({own.target[0]:g}, {own.target[1]:g}) (RelPos, Eq. 6)"
        )


def resolve_scenario(policy: Any, scenario: Scenario | str | None) -> Scenario:
    """The scenario to run a policy in: the one given (checked against the policy's own), else
    the policy's own (an agent's training scenario), else the paper's."""
    if scenario is None:
        inner = policy.policy if isinstance(policy, HostPolicy) else policy
        own = getattr(inner, "scenario", None)
        return own if isinstance(own, Scenario) else Scenario.paper()
    scenario = Scenario.resolve(scenario)
    check_scenario(policy, scenario)
    return scenario


def raw_action(
    actor_apply: ActorApply, actor_params: Any, scenario: Scenario, state: ArrayLike
) -> jax.Array:
    """a = pi(s) (Eq. 16) on the observation of s, as the policy returns it (float32)."""
    return jnp.asarray(actor_apply(actor_params, dynamics.observe(scenario, state)), jnp.float32)


def policy_action(
    actor_apply: ActorApply, actor_params: Any, scenario: Scenario, state: ArrayLike
) -> jax.Array:
    """a = pi(s) (Eq. 16) on the observation of s, clipped to the action space [-pi, pi]."""
    action = raw_action(actor_apply, actor_params, scenario, state)
    return jnp.clip(action, -ACTION_BOUND, ACTION_BOUND)


def check_finite_actions(starts: ArrayLike, nonfinite_step: ArrayLike) -> None:
    """Refuse rollouts in which the policy returned NaN or inf: they have no outcome (a NaN
    state never collides, leaves or arrives), so counting them as ``none`` or ``goal`` would be
    wrong; without freezing, nor an s_n. The message names how many starts, the first step and
    a start where it happened."""
    bad = np.flatnonzero(np.asarray(nonfinite_step) >= 0)
    if bad.size == 0:
        return
    first = bad[np.argmin(np.asarray(nonfinite_step)[bad])]
    x, y, theta = (float(value) for value in np.asarray(starts)[first])
    raise NonFiniteActionError(
        f"the policy returned a non-finite action (NaN or inf) from {bad.size:,} of "
        f"{len(nonfinite_step):,} starts, first at step {int(nonfinite_step[first])}, e.g. from "
        f"(x, y, theta) = ({x:.6g}, {y:.6g}, {theta:.6g}); their rollouts have no outcome"
    )


#: Policies that the command line knows by name (instead of an agent path).
BUILTIN_POLICIES = {"steer-to-target": SteerToTarget}


def load_policy(spec: str | Path, scenario: Scenario | None = None) -> CompiledPolicy:
    """A built-in policy by name (``steer-to-target``, for ``scenario``), a Stable-Baselines3
    ``.zip`` (:func:`sb3_policy`), an ONNX actor ``.onnx`` (:func:`onnx_policy`) or an agent
    from its folder or files (:func:`lyapunav.load_agent`; a bad file raises
    ``AgentFileError``)."""
    name = str(spec)
    if name in BUILTIN_POLICIES and not Path(name).exists():
        return BUILTIN_POLICIES[name](scenario)
    if name.endswith(".zip"):
        return sb3_policy(spec)
    if name.endswith(".onnx"):
        return onnx_policy(spec)
    return load_agent(spec)


def onnx_policy(
    path: str | Path,
    observation: str | tuple[str, ...] | None = None,
    batch: str | None = None,
    action_scale: float | None = None,
    runtime: str = "auto",
) -> CompiledPolicy:
    """An ONNX actor, read as data (:func:`lyapunav.onnx_io.read_onnx`): an MLP-shaped graph
    as a compiled :class:`MLPPolicy`, any other run by onnxruntime through a
    :class:`HostPolicy` (always with ``runtime="onnxruntime"``). ``observation`` (the values of
    (x, y, theta, RelPos) that the graph takes, in its order), ``batch`` (its batch axis:
    ``first`` or ``last``) and ``action_scale`` (times its output): where the graph's metadata
    does not say."""
    actor = read_onnx(path, observation, batch, action_scale, runtime)
    if not isinstance(actor, OnnxMLP):
        return HostPolicy(actor)
    return MLPPolicy(
        actor.layers,
        actor.scale,
        actor.activation,
        actor.output,
        path=actor.path,
        observation_offset=actor.observation_offset,
        observation_scale=actor.observation_scale,
        scenario=actor.scenario,
    )


def sb3_policy(
    path: str | Path, activation: str | None = None, action_scale: float | None = None
) -> MLPPolicy:
    """A Stable-Baselines3 agent's actor (TD3, DDPG, SAC, PPO, A2C) as a compiled MLP policy,
    read without unpickling (:func:`lyapunav.sb3.read_sb3`; ``action_scale`` None: from the
    zip's action space), with its critic for ``value="critic"``: Q(s, pi(s)) of ``qf0``, or
    PPO's and A2C's V(s)."""
    actor = read_sb3(path, activation, action_scale)
    policy = MLPPolicy(actor.layers, actor.bound, actor.activation, actor.output, path=actor.path)
    if actor.critic is not None:
        policy.critic_apply = CRITIC_APPLY[(actor.activation, actor.critic.kind)]
        policy.critic_params = critic_params(actor)
    return policy


__all__ = [
    "ACTION_BOUND",
    "ActorApply",
    "BUILTIN_POLICIES",
    "CompiledPolicy",
    "HostPolicy",
    "MLPPolicy",
    "NonFiniteActionError",
    "Policy",
    "SteerToTarget",
    "check_actions",
    "check_finite_actions",
    "check_scenario",
    "compiled",
    "describe",
    "has_critic",
    "is_compiled",
    "load_policy",
    "onnx_policy",
    "policy_action",
    "raw_action",
    "sb3_policy",
    "resolve_scenario",
]
