"""Stable-Baselines3 agents read without unpickling: the actor and the critic of a saved ``.zip``
as plain arrays.

An SB3 zip holds ``data`` (JSON: the spaces, the policy class, the hyperparameters; what JSON
cannot hold is a base64 pickle beside readable first-level fields) and ``policy.pth`` (the
policy's ``state_dict``, a torch file). :func:`read_sb3` reads ``data`` as JSON only and the
weights with ``torch.load(..., weights_only=True)``, which loads tensors and refuses any other
object; no pickle of the file is ever run. The actor becomes an
:class:`~lyapunav.policies.MLPPolicy` (:func:`~lyapunav.policies.sb3_policy`), compiled like our
own agents, and the critic its ``critic_apply`` (:data:`CRITIC_APPLY`) and ``critic_params``.

The actors, as SB3 builds them for a ``Box`` observation of 4 values and a ``Box`` action of 1:

- ``td3`` (TD3 and DDPG): ``actor.mu`` = Linear, activation, ..., Linear, Tanh; the action is the
  tanh output mapped onto the action space's bounds (symmetric here: tanh x high);
- ``sac``: ``actor.latent_pi`` (Linear, activation, ...) then ``actor.mu``; the deterministic
  action is tanh of the mean, mapped onto the bounds;
- ``ppo`` (also A2C): ``mlp_extractor.policy_net`` then ``action_net``; the deterministic action
  is the mean, clipped to the bounds (as ``predict`` clips it).

The critics (:class:`SB3Critic`), for the critic value of Figure 4 (``value="critic"``):

- ``td3`` and ``sac``: ``critic.qf0`` = Linear, activation, ..., Linear on the observation and
  the action concatenated, the action as SB3's critic takes it: scaled into [-1, 1] (a / bound).
  TD3 and SAC train two Q-networks; ``qf0`` is the first, the one TD3's actor maximizes (and
  DDPG's only one), so Q(s, pi(s)) is ``qf0`` at the actor's action;
- ``ppo``: ``mlp_extractor.value_net`` then ``value_net``, the state value V(s). **Decision.**
  PPO and A2C learn no Q(s, a): for them the critic value is V(s), the action ignored (V is the
  value of the policy's actions at s, whose mean is the deterministic action analyzed).

**Decision (what cannot be read).** The activation between the layers is not stored as data
(an ``activation_fn`` in ``policy_kwargs`` is pickled): it is SB3's default for the algorithm
(ReLU for TD3, DDPG and SAC, Tanh for PPO and A2C) unless given; a pickled ``policy_kwargs``
gives a warning that names the assumption.

**Decision (the action's unit).** The action space stored in ``data`` says it: [-1, 1] is the
normalized space (``lyapunav/Navigation-v0`` with ``normalized_actions=True``, or any wrapper
that rescales [-pi, pi] onto it), whose actions are scaled by pi into radians; any other bound
is taken as radians. An explicit ``action_scale`` overrides: the actions are multiplied by it.
"""

from __future__ import annotations

import io
import json
import math
import re
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from lyapunav.errors import LyapunavError, located

#: The radians per unit of a normalized action space: [-1, 1] stands for [-pi, pi].
NORMALIZED_SCALE = math.pi
#: SB3's default activation between the layers, per actor kind.
DEFAULT_ACTIVATION = {"td3": "relu", "sac": "relu", "ppo": "tanh"}
#: The state-dict prefixes of each actor kind's hidden layers and head (None: the head is the
#: last Linear of the hidden prefix).
ACTOR_LAYERS: dict[str, tuple[str, str | None]] = {
    "td3": ("actor.mu.", None),
    "sac": ("actor.latent_pi.", "actor.mu."),
    "ppo": ("mlp_extractor.policy_net.", "action_net."),
}
#: The critic's state-dict prefixes per actor kind (hidden layers, head), and what it values.
CRITIC_LAYERS: dict[str, tuple[str, str | None, str]] = {
    "td3": ("critic.qf0.", None, "q"),
    "sac": ("critic.qf0.", None, "q"),
    "ppo": ("mlp_extractor.value_net.", "value_net.", "v"),
}
INSTALL = "pip install 'lyapunav[sb3]'"


class SB3Error(LyapunavError):
    """A Stable-Baselines3 zip that cannot be read as an actor of this task."""


@dataclass(frozen=True)
class SB3Critic:
    """The critic of an SB3 agent as arrays (module docstring): layers as the actor's, the same
    activation between them; ``q``: Q(s, a) on (observation, a / bound), ``v``: V(s)."""

    kind: str  # q (TD3, DDPG, SAC: critic.qf0) or v (PPO, A2C: value_net)
    layers: list[tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class SB3Actor:
    """The actor of an SB3 agent as arrays: layers (kernel (inputs, outputs), bias), the
    activation between them, the output rule and the action bound in radians it maps onto
    (for ``clip``, the head's layer is scaled into radians too); and the agent's critic, if
    the zip holds one."""

    kind: str  # td3 (also DDPG), sac or ppo (also A2C)
    layers: list[tuple[np.ndarray, np.ndarray]]
    activation: str  # relu or tanh
    output: str  # tanh (squashed onto the bounds) or clip
    bound: float  # actions in [-bound, bound] radians: the space's bound times the scale
    path: Path
    algorithm_module: str  # the policy class's module, as the zip names it
    critic: SB3Critic | None = None


def read_sb3(
    path: str | Path, activation: str | None = None, action_scale: float | None = None
) -> SB3Actor:
    """The actor and critic of the SB3 zip at ``path`` (module docstring); ``action_scale``:
    radians per unit of the stored action space (None: pi for [-1, 1], else 1). Problems raise
    SB3Error."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
            weights = archive.read("policy.pth")
    except FileNotFoundError:
        raise SB3Error(located(path, None, "missing")) from None
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        problem = f"not a Stable-Baselines3 zip with data and policy.pth ({exc})"
        raise SB3Error(located(path, None, problem)) from None
    state = _state_dict(path, weights)
    kind = _kind(path, state)
    _check_box(path, data, "observation_space", (4,))
    low, high = _check_box(path, data, "action_space", (1,))
    if not np.isclose(low, -high) or high <= 0:
        problem = f"must be symmetric, [-b, b] (got [{low:g}, {high:g}])"
        raise SB3Error(located(path, "data.action_space", problem))
    chosen = activation or DEFAULT_ACTIVATION[kind]
    if activation is None and ":serialized:" in (data.get("policy_kwargs") or {}):
        warnings.warn(
            f"{path}: policy_kwargs is stored pickled (not read); assuming SB3's default "
            f"activation for {kind}, {chosen}; give the activation if it was another",
            stacklevel=2,
        )
    module = str((data.get("policy_class") or {}).get("__module__", ""))
    if action_scale is None:
        action_scale = NORMALIZED_SCALE if np.isclose(high, 1.0) else 1.0
    hidden, head = ACTOR_LAYERS[kind]
    layers = _layers(path, state, hidden, head, 4, "actor")
    output = "clip" if kind == "ppo" else "tanh"
    if output == "clip":  # scale * clip(mean, -high, high) = clip(scale * mean, -bound, bound)
        kernel, bias = layers[-1]
        layers[-1] = (kernel * np.float32(action_scale), bias * np.float32(action_scale))
    return SB3Actor(
        kind=kind,
        layers=layers,
        activation=chosen,
        output=output,
        bound=float(high) * float(action_scale),
        path=path,
        algorithm_module=module,
        critic=_critic(path, state, kind),
    )


def _critic(path: Path, state: dict[str, np.ndarray], kind: str) -> SB3Critic | None:
    """The critic's layers, or None if the zip holds none (a policy saved without it)."""
    hidden, head, value = CRITIC_LAYERS[kind]
    if f"{hidden}0.weight" not in state and (head is None or f"{head}weight" not in state):
        return None
    inputs = 5 if value == "q" else 4  # the observation, and the action for Q(s, a)
    return SB3Critic(value, _layers(path, state, hidden, head, inputs, "critic"))


def _forward(params: dict[str, Any], inputs: jax.Array, activation: Any) -> jax.Array:
    """The one output of the critic's Linear layers with ``activation`` between them."""
    hidden = inputs
    for index, (kernel, bias) in enumerate(params["layers"]):
        hidden = hidden @ kernel + bias
        if index < len(params["layers"]) - 1:
            hidden = activation(hidden)
    return hidden[..., 0]


def _critic_apply(activation: str, kind: str) -> Any:
    between = CRITIC_ACTIVATIONS[activation]

    def critic_apply(
        params: dict[str, Any], observation: jax.Array, action: jax.Array
    ) -> jax.Array:
        """Q(s, a) (``q``: on the observation and a / bound, as SB3's critic takes the action)
        or V(s) (``v``: the action ignored), (..., 4) and (...,) -> (...,)."""
        inputs = jnp.asarray(observation, jnp.float32)
        if kind == "q":
            scaled = jnp.asarray(action, jnp.float32) / params["bound"]
            scaled = jnp.broadcast_to(scaled, inputs.shape[:-1])[..., None]
            inputs = jnp.concatenate([inputs, scaled], -1)
        return _forward(params, inputs, between)

    return critic_apply


#: The activations an SB3 network may have between its layers (those MLPPolicy takes).
CRITIC_ACTIVATIONS = {"relu": jax.nn.relu, "tanh": jnp.tanh, "sigmoid": jax.nn.sigmoid}
#: The pure critic per (activation, kind): ``critic_apply(critic_params, observation, action)``,
#: one function object each, so that equal critics share their compiled programs.
CRITIC_APPLY = {
    (activation, kind): _critic_apply(activation, kind)
    for activation in CRITIC_ACTIVATIONS
    for kind in ("q", "v")
}


def critic_params(actor: SB3Actor) -> dict[str, Any]:
    """The parameters of ``CRITIC_APPLY[(actor.activation, actor.critic.kind)]``: the layers
    and the action bound in radians (the critic reads a / bound)."""
    layers = [(jnp.asarray(kernel), jnp.asarray(bias)) for kernel, bias in actor.critic.layers]
    return {"layers": layers, "bound": jnp.asarray(actor.bound, jnp.float32)}


def _state_dict(path: Path, weights: bytes) -> dict[str, np.ndarray]:
    try:
        import torch  # optional: the sb3 extra
    except ImportError:
        raise SB3Error(
            f"{path}: reading Stable-Baselines3 agents needs PyTorch: {INSTALL}"
        ) from None
    try:
        state = torch.load(io.BytesIO(weights), weights_only=True, map_location="cpu")
    except Exception as exc:  # torch raises many kinds; weights_only refuses anything else
        problem = f"not a file of tensors only ({type(exc).__name__}); refused, nothing unpickled"
        raise SB3Error(located(path, "policy.pth", problem)) from None
    return {key: value.detach().numpy() for key, value in state.items() if hasattr(value, "numpy")}


def _kind(path: Path, state: dict[str, np.ndarray]) -> str:
    for kind, (hidden, _) in ACTOR_LAYERS.items():
        if f"{hidden}0.weight" in state:
            return kind
    problem = (
        "holds no actor of TD3, DDPG, SAC, PPO or A2C (actor.mu, actor.latent_pi or action_net)"
    )
    raise SB3Error(located(path, "policy.pth", problem))


def _check_box(path: Path, data: dict[str, Any], key: str, shape: tuple[int, ...]) -> tuple:
    """(low, high) of a Box space of ``shape``, from the readable fields SB3 stores beside it."""
    space = data.get(key)
    where = f"data.{key}"
    if not isinstance(space, dict) or "Box" not in str(space.get(":type:", "")):
        raise SB3Error(located(path, where, "must be a gymnasium Box"))
    if tuple(space.get("_shape") or ()) != shape:
        problem = f"has shape {tuple(space.get('_shape') or ())}, this task's is {shape}"
        raise SB3Error(located(path, where, problem))
    try:
        low, high = (_numbers(space[name]) for name in ("low", "high"))
    except (KeyError, ValueError):
        raise SB3Error(located(path, where, "has no readable low and high")) from None
    return float(low.min()), float(high.max())


def _numbers(text: Any) -> np.ndarray:
    """The numbers of a numpy array's str(), as SB3 stores a space's bounds: '[-3.1415927]'."""
    return np.asarray([float(part) for part in re.sub(r"[\[\],]", " ", str(text)).split()])


def _layers(
    path: Path, state: dict[str, np.ndarray], hidden: str, head: str | None, inputs: int, what: str
) -> list:
    """A network's Linear layers in order: the numbered hidden ones (state-dict prefix
    ``hidden``), then the head, if apart; it must take ``inputs`` values and give one."""
    pattern = re.compile(re.escape(hidden) + r"(\d+)\.weight")
    numbered = sorted(
        (int(found.group(1)), key) for key in state if (found := pattern.fullmatch(key))
    )
    keys = [key for _, key in numbered] + ([f"{head}weight"] if head else [])
    layers = []
    for key in keys:
        kernel, bias = state.get(key), state.get(key.removesuffix("weight") + "bias")
        if kernel is None or bias is None or kernel.ndim != 2 or bias.shape != kernel.shape[:1]:
            raise SB3Error(located(path, f"policy.pth.{key}", "is not a Linear layer"))
        layers.append((kernel.T.astype(np.float32), bias.astype(np.float32)))
    if not layers:
        raise SB3Error(located(path, f"policy.pth.{hidden}0.weight", "missing"))
    sizes = [layers[0][0].shape[0]] + [kernel.shape[1] for kernel, _ in layers]
    if sizes[0] != inputs or sizes[-1] != 1:
        problem = f"the {what}'s sizes are {sizes}; this task needs {inputs} inputs and 1 output"
        raise SB3Error(located(path, "policy.pth", problem))
    return layers


__all__ = [
    "ACTOR_LAYERS",
    "CRITIC_ACTIVATIONS",
    "CRITIC_APPLY",
    "CRITIC_LAYERS",
    "DEFAULT_ACTIVATION",
    "NORMALIZED_SCALE",
    "SB3Actor",
    "SB3Critic",
    "SB3Error",
    "critic_params",
    "read_sb3",
]
