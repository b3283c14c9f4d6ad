"""Agent files: a trained actor and critic with everything needed to use and judge them.

An agent is a folder of two files:

- ``agent.safetensors``: the weights, tensors named ``actor/<layer>/<kernel|bias>`` and
  ``critic/<layer>/<kernel|bias>`` with the paper's layer names (Tables 1-2), float32;
- ``agent.json``: the metadata: ``format`` (``"lyapunav-agent"``), ``format_version``, the
  sha256 of the weights file, the observation and action, the network spec (layers and input
  scaling), the full scenario, and what the trainer adds (preset, seed, episodes, steps, final and
  best average return, package versions).

Loading never unpickles: the weights are safetensors and the metadata JSON. Each file is written
atomically, the weights first and ``agent.json`` last; the checksum in ``agent.json`` catches a
weights file that does not belong to it.

Training writes, per seed, ``<out>/seed-<k>/last`` (the agent at the end of training, what MATLAB's
``train`` returns) and ``<out>/seed-<k>/best`` (the agent at the highest moving-average return);
see :mod:`lyapunav.training.run` for the whole run folder.
"""

from __future__ import annotations

import datetime
import functools
import hashlib
import platform
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import jax
import numpy as np
import safetensors.numpy
from jax.typing import ArrayLike

from lyapunav.errors import AgentFileError, LyapunavError, located
from lyapunav.files import atomic_write, inside, read_document, to_json
from lyapunav.networks import (
    ACTION_BOUND,
    OBSERVATION_NAMES,
    ActorApply,
    CriticApply,
    InputScaling,
    Networks,
    Params,
    SpecError,
)
from lyapunav.scenario import Scenario

FORMAT = "lyapunav-agent"
FORMAT_VERSION = 1
JSON_NAME = "agent.json"
WEIGHTS_NAME = "agent.safetensors"
_PACKAGES = ("lyapunav", "jax", "jaxlib", "flax", "optax", "numpy", "safetensors")


# -- tensors <-> pytrees ---------------------------------------------------------------------


def _named_leaves(params: Params, prefix: str) -> list[tuple[str, Any]]:
    """``[("prefix/layer/kernel", leaf), ...]`` in the pytree's order."""
    return [
        ("/".join([prefix, *(str(getattr(part, "key", part)) for part in path)]), leaf)
        for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]
    ]


def flatten_params(params: Params, prefix: str) -> dict[str, np.ndarray]:
    """A nested parameter dict as ``{"prefix/layer/kernel": array}`` (float32 numpy)."""
    return {
        name: np.ascontiguousarray(leaf, np.float32) for name, leaf in _named_leaves(params, prefix)
    }


def unflatten_params(flat: Mapping[str, np.ndarray], template: Params, prefix: str) -> Params:
    """The inverse of :func:`flatten_params` against a template of the expected structure."""
    leaves = [jax.numpy.asarray(flat[name]) for name, _ in _named_leaves(template, prefix)]
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(template), leaves)


def _templates(networks: Networks) -> tuple[Params, Params]:
    """Shape-only (actor, critic) parameter pytrees of the networks (nothing computed)."""
    return jax.eval_shape(networks.init, jax.random.key(0))


def _expected_shapes(networks: Networks) -> dict[str, tuple[int, ...]]:
    actor, critic = _templates(networks)
    named = _named_leaves(actor, "actor") + _named_leaves(critic, "critic")
    return {name: tuple(leaf.shape) for name, leaf in named}


# -- saving ----------------------------------------------------------------------------------


def package_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for package in _PACKAGES:
        try:
            versions[package] = version(package)
        except PackageNotFoundError:  # pragma: no cover - depends on the installation
            continue
    return versions


def save_agent(
    folder: str | Path, actor_params: Params, critic_params: Params, metadata: Mapping[str, Any]
) -> Path:
    """Write ``folder/agent.safetensors`` and ``folder/agent.json``, each atomically.

    ``metadata`` must hold ``scenario`` (a Scenario or its dict) and may hold ``networks`` (a
    :class:`~lyapunav.networks.Networks`: scaling and layer sizes) or ``input_scaling`` (an
    :class:`~lyapunav.networks.InputScaling` or its dict; default none, paper sizes) and anything
    JSON-serializable (preset, seed, episodes, ...). Returns the folder.
    """
    folder = Path(folder)
    if "scenario" not in metadata:
        raise ValueError("save_agent: metadata must contain 'scenario'")
    extra = dict(metadata)
    scenario = extra.pop("scenario")
    if isinstance(scenario, Mapping):
        scenario = Scenario.from_dict(dict(scenario))
    scenario = Scenario.resolve(scenario)
    scaling = _scaling(extra.pop("input_scaling", None))
    networks = extra.pop("networks", None) or Networks(scaling)
    tensors = {**flatten_params(actor_params, "actor"), **flatten_params(critic_params, "critic")}
    expected = _expected_shapes(networks)
    got = {name: tuple(array.shape) for name, array in tensors.items()}
    if got != expected:
        raise ValueError(f"save_agent: parameters do not match Tables 1-2: {got} != {expected}")
    weights = safetensors.numpy.save(tensors, metadata={"format": FORMAT})
    document = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "weights": {"file": WEIGHTS_NAME, "sha256": hashlib.sha256(weights).hexdigest()},
        "observation": {"names": list(OBSERVATION_NAMES), "units": ["m", "m", "rad", "m"]},
        "action": {
            "name": "steering direction U3",
            "unit": "rad",
            "bounds": [-ACTION_BOUND, ACTION_BOUND],
        },
        "networks": networks.spec(),
        "scenario": scenario.to_dict(),
        **extra,
        "versions": package_versions(),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    text = to_json(document)
    atomic_write(folder / WEIGHTS_NAME, weights)
    atomic_write(folder / JSON_NAME, text)
    return folder


def _scaling(value: InputScaling | Mapping[str, Any] | None) -> InputScaling:
    if value is None:
        return InputScaling()
    if isinstance(value, InputScaling):
        return value
    return InputScaling.from_dict(dict(value))


# -- loading ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Agent:
    """A trained DDPG agent: the actor (policy) and the critic (Q) of Tables 1-2.

    ``act`` and ``q`` take and return numpy arrays; ``actor_apply`` and ``critic_apply`` are the
    pure, jax-traceable functions, to compile rollouts with the parameters as arguments.
    """

    actor_params: Params
    critic_params: Params
    scenario: Scenario
    metadata: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None
    networks: Networks = Networks()

    @property
    def actor_apply(self) -> ActorApply:
        """Pure: (actor_params, observation (..., 4)) -> steering direction (...,) in radians."""
        return self.networks.actor_apply

    @property
    def critic_apply(self) -> CriticApply:
        """Pure: (critic_params, observation (..., 4), action (...,)) -> Q (...,)."""
        return self.networks.critic_apply

    def act(self, observation: ArrayLike) -> np.ndarray:
        """The actor's action, (N, 4) -> (N,) or (4,) -> (), radians in [-pi, pi]."""
        observation = np.asarray(observation, np.float32)
        return np.asarray(_jitted(self.networks.actor_apply)(self.actor_params, observation))

    def q(self, observation: ArrayLike, action: ArrayLike) -> np.ndarray:
        """The critic's value Q(observation, action), (N, 4), (N,) -> (N,)."""
        observation = np.asarray(observation, np.float32)
        action = np.asarray(action, np.float32)
        values = _jitted(self.networks.critic_apply)(self.critic_params, observation, action)
        return np.asarray(values)

    def __repr__(self) -> str:
        where = f" from {self.path}" if self.path else ""
        return f"Agent(scenario={self.scenario.name!r}{where})"


@functools.cache
def _jitted(function: Callable[..., jax.Array]) -> Callable[..., jax.Array]:
    return jax.jit(function)


def _locate(path: Path) -> Path:
    """The agent.json for a folder, a JSON file or a weights file."""
    if path.is_dir():
        return path / JSON_NAME
    if path.suffix == ".safetensors":
        sibling = path.with_suffix(".json")
        return sibling if sibling.exists() else path.with_name(JSON_NAME)
    return path


def _read_json(json_path: Path) -> dict[str, Any]:
    return read_document(
        json_path, FORMAT, {FORMAT_VERSION}, AgentFileError, "missing: not an agent folder or file"
    )


def _field(document: dict[str, Any], json_path: Path, *keys: str) -> Any:
    value: Any = document
    for depth, key in enumerate(keys):
        if not isinstance(value, dict) or key not in value:
            raise AgentFileError(located(json_path, ".".join(keys[: depth + 1]), "missing"))
        value = value[key]
    return value


def _weights_path(json_path: Path, document: dict[str, Any]) -> Path:
    """The weights file that agent.json names: it must lie in the agent's own folder."""
    name = _field(document, json_path, "weights", "file")
    return inside(json_path.parent, name, AgentFileError, json_path, "weights.file")


def _read_weights(json_path: Path, document: dict[str, Any]) -> dict[str, np.ndarray]:
    weights_path = _weights_path(json_path, document)
    try:
        data = weights_path.read_bytes()
    except OSError:
        raise AgentFileError(located(weights_path, None, "missing (named in agent.json)")) from None
    if hashlib.sha256(data).hexdigest() != _field(document, json_path, "weights", "sha256"):
        problem = "does not match the sha256 in agent.json (changed or half-written)"
        raise AgentFileError(located(weights_path, None, problem))
    try:
        return safetensors.numpy.load(data)
    except Exception as exc:  # SafetensorError and friends: a damaged file
        problem = f"not a valid safetensors file ({exc})"
        raise AgentFileError(located(weights_path, None, problem)) from None


def _check_tensors(
    tensors: Mapping[str, np.ndarray], expected: Mapping[str, tuple[int, ...]], source: Path
) -> None:
    for name, shape in expected.items():
        if name not in tensors:
            raise AgentFileError(located(source, None, f"tensor '{name}' missing"))
        if tuple(tensors[name].shape) != shape:
            problem = f"tensor '{name}' has shape {tuple(tensors[name].shape)}, expected {shape}"
            raise AgentFileError(located(source, None, problem))
        if tensors[name].dtype != np.float32:
            problem = f"tensor '{name}' has dtype {tensors[name].dtype}, expected float32"
            raise AgentFileError(located(source, None, problem))
    unexpected = sorted(set(tensors) - set(expected))
    if unexpected:
        raise AgentFileError(located(source, None, f"unexpected tensor '{unexpected[0]}'"))


def _networks(document: dict[str, Any], json_path: Path) -> Networks:
    """The networks of the ``networks`` spec; a spec that does not describe them (layers,
    widths, input scaling) raises AgentFileError naming the key."""
    try:
        return Networks.from_spec(_field(document, json_path, "networks"))
    except SpecError as exc:
        key = "networks" + (f".{exc.key}" if exc.key else "")
        raise AgentFileError(located(json_path, key, exc.problem)) from None


def load_agent(path: str | Path) -> Agent:
    """Load an agent from its folder, its ``agent.json`` or its ``agent.safetensors``.

    Any problem (missing or truncated file, another format, tensors that do not match the
    network spec) raises :class:`~lyapunav.errors.AgentFileError` naming the file and the problem.
    """
    json_path = _locate(Path(path))
    document = _read_json(json_path)
    try:
        scenario = Scenario.from_dict(
            _field(document, json_path, "scenario"), source=f"{json_path}: scenario"
        )
        networks = _networks(document, json_path)
    except (LyapunavError, KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, AgentFileError):
            raise
        raise AgentFileError(located(json_path, None, f"invalid metadata ({exc})")) from None
    tensors = _read_weights(json_path, document)
    weights_path = _weights_path(json_path, document)
    _check_tensors(tensors, _expected_shapes(networks), weights_path)
    actor_template, critic_template = _templates(networks)
    return Agent(
        actor_params=unflatten_params(tensors, actor_template, "actor"),
        critic_params=unflatten_params(tensors, critic_template, "critic"),
        scenario=scenario,
        metadata=document,
        path=json_path.parent,
        networks=networks,
    )


__all__ = ["FORMAT", "FORMAT_VERSION", "Agent", "load_agent", "save_agent"]
