"""An agent's actor written for other tools: an ONNX graph, or its weights as safetensors.

The actor is first put in :class:`~lyapunav.policies.MLPPolicy`'s terms (:func:`actor_mlp`):
for our agents (Table 2, :mod:`lyapunav.networks`) the input scaling (observation - offset) /
scale, the layers with ReLU between them, and the head, tanh x pi (``angle``) or atan2(v, u) of
the two outputs (``direction``). Both files hold exactly that:

- **ONNX** (:func:`onnx_model`): input ``observation`` [N, 4] float32 (x, y, theta, RelPos, the
  batch N dynamic), output ``action`` [N, 1], the steering direction U3 in radians. Nodes: Sub
  and Div (the input scaling, where there is one), Gemm per layer, Relu (Tanh, Sigmoid) between
  them, then Tanh and Mul (the scale), Clip, or the atan2 of
  :func:`lyapunav.onnx_graph.direction_head` (ONNX has no Atan2). Opset :data:`OPSET` (any from
  13 up), the lowest IR version for it; ``metadata_props`` name lyapunav, the format, the layout
  (``lyapunav.observation``, ``lyapunav.batch``, ``lyapunav.action_scale``) and the scenario
  (``lyapunav.scenario``, JSON), so that :func:`lyapunav.policies.onnx_policy` reads it back as
  the same compiled policy. onnxruntime's result is within 1e-5 rad of the agent's.
- **safetensors** (:func:`safetensors_bytes`): tensors ``layers.<i>.kernel`` (inputs, outputs),
  ``layers.<i>.bias``, ``observation_offset`` and ``observation_scale`` (4 each), float32; the
  header's metadata: ``format``, ``activation``, ``output`` (tanh x ``scale``, clip to
  [-scale, scale] or atan2), ``observation`` and ``scenario`` (JSON):
  action = output(layers((observation - offset) / scale)).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import safetensors
import safetensors.numpy

from lyapunav.agent import Agent
from lyapunav.errors import LyapunavError
from lyapunav.files import atomic_write, to_json
from lyapunav.networks import ACTION_BOUND, OBSERVATION_NAMES, OBSERVATION_SIZE
from lyapunav.onnx_graph import direction_head
from lyapunav.onnx_io import FORMAT, FORMAT_VERSION, INSTALL, METADATA
from lyapunav.policies import MLPPolicy
from lyapunav.version import __version__

#: The ONNX opset of the exported graphs (ONNX 1.12, onnxruntime 1.12 and later read it).
OPSET = 17
#: The lowest opset the graph can be written in (Slice and Clip take their bounds as inputs).
MIN_OPSET = 13
#: The head of our actors per action encoding (:mod:`lyapunav.networks`).
ENCODING_OUTPUT = {"angle": "tanh", "direction": "atan2"}
_ACTIVATION_NODES = {"relu": "Relu", "tanh": "Tanh", "sigmoid": "Sigmoid"}


class ExportError(LyapunavError):
    """A policy that cannot be exported, or an export request that cannot be met."""


def actor_mlp(policy: Any) -> MLPPolicy:
    """The actor of an agent (:class:`~lyapunav.agent.Agent`) as an :class:`MLPPolicy` that acts
    exactly as the agent does (the same arrays and operations); an MLPPolicy as it is."""
    if isinstance(policy, MLPPolicy):
        return policy
    if not isinstance(policy, Agent):
        raise ExportError(
            f"only agents and MLP policies (agent folders, Stable-Baselines3 zips, MLP-shaped "
            f"ONNX graphs) can be exported, not {type(policy).__name__}"
        )
    networks = policy.networks
    dense = [layer[0] for layer in networks.spec()["actor"]["layers"] if layer[0][:7] == "ActorFC"]
    layers = [
        (policy.actor_params[name]["kernel"], policy.actor_params[name]["bias"]) for name in dense
    ]
    return MLPPolicy(
        layers,
        ACTION_BOUND,
        "relu",
        ENCODING_OUTPUT[networks.action_encoding],
        path=policy.path,
        observation_offset=networks.scaling.observation_offset,
        observation_scale=networks.scaling.observation_scale,
        scenario=policy.scenario,
    )


def _parts(policy: Any) -> tuple[MLPPolicy, list[tuple[np.ndarray, np.ndarray]], dict[str, Any]]:
    """The MLP, its layers as numpy arrays and what both formats record beside them."""
    mlp = actor_mlp(policy)
    params = mlp.actor_params
    layers = [(np.asarray(kernel), np.asarray(bias)) for kernel, bias in params["layers"]]
    if layers[0][0].shape[0] != OBSERVATION_SIZE:
        raise ExportError(f"the actor takes {layers[0][0].shape[0]} inputs, not the 4 observed")
    record = {
        "format": FORMAT,
        "format_version": str(FORMAT_VERSION),
        "version": __version__,
        "observation": ",".join(OBSERVATION_NAMES),
        "batch": "first",
        "action_scale": "1",
        "activation": mlp.activation,
        "output": mlp.output,
    }
    if getattr(policy, "networks", None) is not None:
        record["action_encoding"] = policy.networks.action_encoding
        record["input_scaling"] = to_json(policy.networks.scaling, end="")
    if mlp.scenario is not None:
        record["scenario"] = to_json(mlp.scenario, end="")
    return mlp, layers, record


def onnx_model(policy: Any, opset: int = OPSET) -> Any:
    """The ONNX ``ModelProto`` of the policy's actor (module docstring)."""
    try:
        import onnx  # optional: the onnx extra
        from onnx import TensorProto, helper, numpy_helper
    except ImportError:
        raise ExportError(f"exporting ONNX needs onnx: {INSTALL}") from None
    if not MIN_OPSET <= opset <= onnx.defs.onnx_opset_version():
        top = onnx.defs.onnx_opset_version()
        raise ExportError(f"opset (--opset) must be from {MIN_OPSET} to {top}, got {opset}")
    mlp, layers, record = _parts(policy)
    params = mlp.actor_params
    nodes, initializers = [], []

    def add(op: str, inputs: list[str], output: str, **constants: np.ndarray) -> str:
        for name, value in constants.items():
            initializers.append(numpy_helper.from_array(np.asarray(value, np.float32), name))
        nodes.append(helper.make_node(op, [*inputs, *constants], [output], name=output))
        return output

    current = "observation"
    offset, scale = (
        np.asarray(params["observation_offset"]),
        np.asarray(params["observation_scale"]),
    )
    if offset.any():
        current = add("Sub", [current], "centred", observation_offset=offset)
    if (scale != 1).any():
        current = add("Div", [current], "normalized", observation_scale=scale)
    for index, (kernel, bias) in enumerate(layers, start=1):
        current = add(
            "Gemm",
            [current],
            f"fc{index}",
            **{f"fc{index}.kernel": kernel, f"fc{index}.bias": bias},
        )
        if index < len(layers):
            current = add(_ACTIVATION_NODES[mlp.activation], [current], f"{mlp.activation}{index}")
    bound = np.asarray(params["scale"])
    if mlp.output == "tanh":
        add("Mul", [add("Tanh", [current], "tanh")], "action", action_scale=bound)
    elif mlp.output == "clip":
        add("Clip", [current], "action", action_low=-bound, action_high=bound)
    else:
        head, constants = direction_head(current, "action")
        nodes.extend(head)
        initializers.extend(constants)
    graph = helper.make_graph(
        nodes,
        "lyapunav-actor",
        [helper.make_tensor_value_info("observation", TensorProto.FLOAT, ["N", OBSERVATION_SIZE])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["N", 1])],
        initializers,
    )
    opsets = [helper.make_opsetid("", opset)]
    model = helper.make_model(
        graph,
        opset_imports=opsets,
        ir_version=helper.find_min_ir_version_for(opsets),
        producer_name="lyapunav",
        producer_version=__version__,
        doc_string="The actor of a lyapunav agent: observation (x, y, theta, RelPos) [N, 4] -> "
        "steering direction U3 in radians [N, 1].",
    )
    helper.set_model_props(model, {METADATA + key: value for key, value in record.items()})
    onnx.checker.check_model(model)
    return model


def safetensors_bytes(policy: Any) -> bytes:
    """The policy's actor as a safetensors file (module docstring)."""
    mlp, layers, record = _parts(policy)
    tensors = {}
    for index, (kernel, bias) in enumerate(layers):
        tensors[f"layers.{index}.kernel"] = np.ascontiguousarray(kernel, np.float32)
        tensors[f"layers.{index}.bias"] = np.ascontiguousarray(bias, np.float32)
    for name in ("observation_offset", "observation_scale"):
        tensors[name] = np.ascontiguousarray(mlp.actor_params[name], np.float32)
    del record["action_scale"], record["batch"]
    record["scale"] = repr(float(mlp.actor_params["scale"]))
    return safetensors.numpy.save(tensors, record)


def export_actor(policy: Any, path: str | Path, format: str = "onnx", opset: int = OPSET) -> Path:
    """Write the policy's actor to ``path`` as ``onnx`` or ``safetensors``, atomically (the file
    appears whole or not at all). Returns the path."""
    if format == "onnx":
        data = onnx_model(policy, opset).SerializeToString()
    elif format == "safetensors":
        data = safetensors_bytes(policy)
    else:
        raise ExportError(f"format (--format) must be onnx or safetensors, not {format!r}")
    return atomic_write(path, data)


def annotated_onnx(path: str | Path, out: str | Path, layout: dict[str, str]) -> Path:
    """Copy the ONNX graph at ``path`` to ``out`` with ``layout`` (observation, batch,
    action_scale; already checked by reading it) in its ``metadata_props``: how a graph that is
    not MLP-shaped keeps the options it needs for every command."""
    import onnx  # optional: the onnx extra

    model = onnx.load_model_from_string(Path(path).read_bytes())
    props = {item.key: item.value for item in model.metadata_props}
    props.update({METADATA + key: value for key, value in layout.items()})
    props.setdefault(METADATA + "format", FORMAT)
    del model.metadata_props[:]
    onnx.helper.set_model_props(model, props)
    return atomic_write(out, model.SerializeToString())


def earlier_export(path: str | Path) -> bool:
    """Whether ``path`` is a file that this module wrote (its format is recorded in it): the
    only kind of file that an export replaces."""
    path = Path(path)
    if not path.is_file():
        return False
    try:
        if path.suffix == ".safetensors":
            with safetensors.safe_open(path, "np") as handle:
                return (handle.metadata() or {}).get("format") == FORMAT
        import onnx  # optional: the onnx extra

        model = onnx.load_model_from_string(path.read_bytes())
    except Exception:  # not readable as either: not ours
        return False
    return any(
        item.key == METADATA + "format" and item.value == FORMAT for item in model.metadata_props
    )


def layout_record(observation: str | None, batch: str | None, action_scale: float | None) -> dict:
    """The layout options given, as the metadata records them."""
    given = {"observation": observation, "batch": batch, "action_scale": action_scale}
    return {key: str(value) for key, value in given.items() if value is not None}


__all__ = [
    "ENCODING_OUTPUT",
    "ExportError",
    "MIN_OPSET",
    "OPSET",
    "actor_mlp",
    "annotated_onnx",
    "earlier_export",
    "export_actor",
    "layout_record",
    "onnx_model",
    "safetensors_bytes",
]
