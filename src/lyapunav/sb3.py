"""Stable-Baselines3 agents read without unpickling: the actor of a saved ``.zip`` as plain arrays.

An SB3 zip holds ``data`` (JSON: the spaces, the policy class, the hyperparameters; what JSON
cannot hold is a base64 pickle beside readable first-level fields) and ``policy.pth`` (the
policy's ``state_dict``, a torch file). :func:`read_sb3` reads ``data`` as JSON only and the
weights with ``torch.load(..., weights_only=True)``, which loads tensors and refuses any other
object; no pickle of the file is ever run. The actor becomes an
:class:`~lyapunav.policies.MLPPolicy` (:func:`sb3_policy`), compiled like our own agents.

The actors, as SB3 builds them for a ``Box`` observation of 4 values and a ``Box`` action of 1:

- ``td3`` (TD3 and DDPG): ``actor.mu`` = Linear, activation, ..., Linear, Tanh; the action is the
  tanh output mapped onto the action space's bounds (symmetric here: tanh x high);
- ``sac``: ``actor.latent_pi`` (Linear, activation, ...) then ``actor.mu``; the deterministic
  action is tanh of the mean, mapped onto the bounds;
- ``ppo`` (also A2C): ``mlp_extractor.policy_net`` then ``action_net``; the deterministic action
  is the mean, clipped to the bounds (as ``predict`` clips it).

**Decision (what cannot be read).** The activation between the layers is not stored as data
(an ``activation_fn`` in ``policy_kwargs`` is pickled): it is SB3's default for the algorithm
(ReLU for TD3, DDPG and SAC, Tanh for PPO and A2C) unless given; a pickled ``policy_kwargs``
gives a warning that names the assumption. ``action_scale`` multiplies the action, for agents
trained on a normalized action space ([-1, 1] standing for [-pi, pi]: ``action_scale = pi``).
"""

from __future__ import annotations

import io
import json
import re
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lyapunav.errors import LyapunavError, located

#: SB3's default activation between the layers, per actor kind.
DEFAULT_ACTIVATION = {"td3": "relu", "sac": "relu", "ppo": "tanh"}
#: The state-dict prefixes of each actor kind's hidden layers and head (None: the head is the
#: last Linear of the hidden prefix).
ACTOR_LAYERS: dict[str, tuple[str, str | None]] = {
    "td3": ("actor.mu.", None),
    "sac": ("actor.latent_pi.", "actor.mu."),
    "ppo": ("mlp_extractor.policy_net.", "action_net."),
}
INSTALL = "pip install 'lyapunav[sb3]'"


class SB3Error(LyapunavError):
    """A Stable-Baselines3 zip that cannot be read as an actor of this task."""


@dataclass(frozen=True)
class SB3Actor:
    """The actor of an SB3 agent as arrays: layers (kernel (inputs, outputs), bias), the
    activation between them, the output rule and the action bound it maps onto."""

    kind: str  # td3 (also DDPG), sac or ppo (also A2C)
    layers: list[tuple[np.ndarray, np.ndarray]]
    activation: str  # relu or tanh
    output: str  # tanh (squashed onto the bounds) or clip
    bound: float  # the action space is [-bound, bound] (times action_scale)
    path: Path
    algorithm_module: str  # the policy class's module, as the zip names it


def read_sb3(
    path: str | Path, activation: str | None = None, action_scale: float = 1.0
) -> SB3Actor:
    """The actor of the SB3 zip at ``path`` (module docstring); problems raise SB3Error."""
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
    return SB3Actor(
        kind=kind,
        layers=_layers(path, state, kind),
        activation=chosen,
        output="clip" if kind == "ppo" else "tanh",
        bound=float(high) * float(action_scale),
        path=path,
        algorithm_module=module,
    )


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


def _layers(path: Path, state: dict[str, np.ndarray], kind: str) -> list:
    """The actor's Linear layers in order: the numbered hidden ones, then the head, if apart."""
    hidden, head = ACTOR_LAYERS[kind]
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
    sizes = [layers[0][0].shape[0]] + [kernel.shape[1] for kernel, _ in layers]
    if sizes[0] != 4 or sizes[-1] != 1:
        problem = f"the actor's sizes are {sizes}; this task needs 4 inputs and 1 output"
        raise SB3Error(located(path, "policy.pth", problem))
    return layers


__all__ = ["ACTOR_LAYERS", "DEFAULT_ACTIVATION", "SB3Actor", "SB3Error", "read_sb3"]
