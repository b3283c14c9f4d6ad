"""ONNX graphs as MLPs: the arrays of a feed-forward actor read off its graph, node by node.

:func:`convert` walks the one chain of nodes from the graph's input to its output
(:mod:`lyapunav.onnx_io` explains what is MLP-shaped and reads the file) and returns the actor as
an :class:`OnnxMLP`, in :class:`~lyapunav.policies.MLPPolicy`'s terms; a graph that is not
MLP-shaped raises :class:`NotMLP` with the reason, and is run through onnxruntime instead. The
layout of the values is followed per axis: ``N`` (the batch), ``F`` (the values of one
observation, or of one layer) or 1; a node that would mix values of different observations is not
part of an MLP. :func:`direction_head` builds the direction encoding's atan2 (ONNX has none) for
the exporter, and the walk recognizes exactly that construction.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lyapunav.errors import LyapunavError, located
from lyapunav.networks import ACTION_BOUND, OBSERVATION_NAMES
from lyapunav.scenario import Scenario

_LAYOUT = {"Reshape", "Flatten", "Squeeze", "Unsqueeze", "Transpose", "Identity", "Dropout", "Cast"}
_ACTIVATIONS = {"Relu": "relu", "Tanh": "tanh", "Sigmoid": "sigmoid"}


class OnnxError(LyapunavError):
    """An ONNX file that cannot be read as an actor of this task."""


class NotMLP(Exception):
    """The graph is not MLP-shaped (the reason); it runs through onnxruntime instead."""


@dataclass(frozen=True)
class OnnxMLP:
    """An MLP-shaped graph as arrays, in :class:`~lyapunav.policies.MLPPolicy`'s terms: the
    observation (4 values) normalized, the layers, the activation between them, the output."""

    layers: list[tuple[np.ndarray, np.ndarray]]
    activation: str  # relu, tanh or sigmoid
    output: str  # tanh, clip or atan2
    scale: float
    observation_offset: np.ndarray
    observation_scale: np.ndarray
    path: Path
    scenario: Scenario | None = None


class OnnxGraph:
    """The graph's input, output, constants (initializers and Constant nodes) and nodes."""

    def __init__(self, path: Path, model: Any):
        from onnx import TensorProto, numpy_helper  # optional: the onnx extra

        graph = model.graph
        tensors = [(tensor.name, tensor) for tensor in graph.initializer]
        self.constants: dict[str, np.ndarray] = {}
        self.nodes = []
        for node in graph.node:
            values = node_attributes(node) if node.op_type == "Constant" else {}
            if node.domain not in ("", "ai.onnx") or len(values) != 1:
                self.nodes.append(node)
            elif isinstance(values.get("value"), TensorProto):
                tensors.append((node.output[0], values["value"]))
            elif set(values) & {"value_float", "value_floats", "value_int", "value_ints"}:
                self.constants[node.output[0]] = np.asarray(next(iter(values.values())))
            else:
                self.nodes.append(node)  # a sparse or string constant: not MLP-shaped
        for name, tensor in tensors:
            if tensor.data_location == TensorProto.EXTERNAL:
                problem = f"tensor '{name}' is stored in an external file (not read)"
                raise OnnxError(located(path, None, problem))
            self.constants[name] = numpy_helper.to_array(tensor)
        inputs = [value for value in graph.input if value.name not in self.constants]
        if len(inputs) != 1:
            problem = f"the graph takes {len(inputs)} inputs; an actor takes one, the observation"
            raise OnnxError(located(path, None, problem))
        self.input = inputs[0]
        self.output = graph.output[0].name
        self.consumers = Counter(name for node in self.nodes for name in node.input if name)


@dataclass
class InputLayout:
    """Where the graph's input keeps the batch and the observation's values."""

    name: str
    dims: list[Any]  # per axis: "N" (the batch), "F" (the values) or 1
    width: int  # values per observation
    batch: str  # first or last
    batch_size: int | None  # a fixed batch size, or None (dynamic)
    feature_shape: tuple[int, ...]  # the input's shape without the batch axis
    dtype: Any


@dataclass
class _Chain:
    """The state of the walk along the graph's one chain of nodes."""

    dims: list[Any]
    width: int
    offset: np.ndarray  # the input normalization (x - offset) / scale, per input value
    scale: np.ndarray
    layers: list[list[np.ndarray]] = field(default_factory=list)
    activations: list[str | None] = field(default_factory=list)
    stage: str = "input"  # input, linear (after a layer), activated, scaled, clipped
    post_scale: float = 1.0
    clip: float | None = None


def convert(
    path: Path,
    graph: OnnxGraph,
    layout: InputLayout,
    observation: tuple[str, ...],
    action_scale: float = 1.0,
    scenario: Scenario | None = None,
) -> OnnxMLP:
    """The MLP of the graph, its input taking the ``observation`` values in that order and its
    output multiplied by ``action_scale``; a graph that is not MLP-shaped raises NotMLP."""
    if "?" in layout.dims or layout.dims.count("N") != 1:
        raise NotMLP("its input keeps the observation's values over several axes")
    chain = _Chain(list(layout.dims), layout.width, np.zeros(layout.width), np.ones(layout.width))
    current, output = layout.name, "tanh"
    for index, node in enumerate(graph.nodes):
        if graph.consumers[current] > 1:  # a branch: the direction head, or not an MLP
            _direction_tail(graph, graph.nodes[index:], current, chain)
            current, output = graph.output, "atan2"
            break
        if node.domain not in ("", "ai.onnx") or current not in node.input:
            raise NotMLP(f"node '{node.name or node.op_type}' is not on the one chain")
        constants = [graph.constants.get(name) for name in node.input]
        if any(
            value is None
            for name, value in zip(node.input, constants, strict=True)
            if name != current
        ):
            raise NotMLP(f"node '{node.name or node.op_type}' reads a computed value")
        _step(chain, node, list(node.input).index(current), constants)
        current = node.output[0]
    if current != graph.output or not chain.layers:
        raise NotMLP("its chain does not end in a layer's output at the graph's output")
    return _finish(path, chain, output, observation, action_scale, scenario)


def _step(chain: _Chain, node: Any, position: int, constants: list) -> None:
    """One node of the chain: update the layout, the normalization or the layers."""
    op, attributes = node.op_type, node_attributes(node)
    other = next((value for value in constants if value is not None), None)
    if op in _LAYOUT:
        chain.dims = _layout(chain, op, attributes, constants, position)
    elif op in ("MatMul", "Gemm") and chain.stage in ("input", "activated"):
        chain.layers.append(_linear(chain, op, attributes, constants, position))
        chain.activations.append(None)
        chain.stage = "linear"
    elif op in _ACTIVATIONS and chain.stage == "linear":
        chain.activations[-1] = _ACTIVATIONS[op]
        chain.stage = "activated"
    elif op in ("Add", "Sub", "Mul", "Div") and other is not None:
        _arithmetic(chain, op, position, np.asarray(other, np.float64))
    elif op == "Clip" and chain.stage == "linear" and len(constants) == 3:
        low, high = (float(np.asarray(value)) for value in constants[1:])
        if not (math.isclose(low, -high) and high > 0):
            raise NotMLP("its Clip is not symmetric")
        chain.clip, chain.stage = high, "clipped"
    else:
        raise NotMLP(f"node '{node.name or op}' ({op}) is not part of an MLP here")


def node_attributes(node: Any) -> dict[str, Any]:
    from onnx import helper  # optional: the onnx extra

    return {attribute.name: helper.get_attribute_value(attribute) for attribute in node.attribute}


def _layout(chain: _Chain, op: str, attributes: dict, constants: list, position: int) -> list:
    """The axes after a layout node: data keeps its order, so N and F keep theirs."""
    dims = chain.dims
    if position != 0 or (op == "Dropout" and len(constants) > 2):
        raise NotMLP(f"{op} with these inputs is not a layout change")
    if op == "Cast" and attributes.get("to") not in (1, 10, 11):  # float32, float16, float64
        raise NotMLP("a Cast to a type that is not a float")
    if op in ("Identity", "Dropout", "Cast"):
        return dims
    if op == "Transpose":
        perm = attributes.get("perm", list(range(len(dims)))[::-1])
        return [dims[axis] for axis in perm]
    if op == "Flatten":
        axis = attributes.get("axis", 1)
        axis = axis + len(dims) if axis < 0 else axis
        return [_merge(dims[:axis]), _merge(dims[axis:])]
    axes = attributes.get("axes")
    if axes is None and len(constants) > 1 and constants[1] is not None:
        axes = [int(axis) for axis in np.asarray(constants[1]).reshape(-1)]
    if op == "Squeeze":  # of axes of size 1, the values' too where there is one value
        ones = [i for i, d in enumerate(dims) if d == 1 or (d == "F" and chain.width == 1)]
        axes = [axis % len(dims) for axis in axes] if axes else ones
        if any(axis not in ones for axis in axes):
            raise NotMLP("Squeeze of an axis that is not 1")
        return [dim for axis, dim in enumerate(dims) if axis not in axes]
    if op == "Unsqueeze":
        result = list(dims)
        for axis in sorted(a % (len(dims) + len(axes)) for a in axes or []):
            result.insert(axis, 1)
        return result
    target = np.asarray(constants[1]).reshape(-1)
    return _reshape(dims, chain.width, target, attributes.get("allowzero", 0))


def _merge(dims: list) -> Any:
    named = [dim for dim in dims if dim != 1]
    if len(named) > 1:
        raise NotMLP("a Flatten merges the batch and the values")
    return named[0] if named else 1


def _reshape(dims: list, width: int, target: np.ndarray, allowzero: int) -> list:
    result: list[Any] = []
    for index, size in enumerate(int(size) for size in target):
        if size == 0 and not allowzero and index < len(dims):
            result.append(dims[index])
        elif size in (1, -1):
            result.append(1 if size == 1 else "rest")
        else:
            result.append("F" if size == width and "F" in dims and "F" not in result else "?")
    for name in ("N", "F"):
        if name not in result and "rest" in result:
            result[result.index("rest")] = name
    result = [1 if dim == "rest" else dim for dim in result]
    named, before = [d for d in result if d != 1], [d for d in dims if d != 1]
    if named != before:
        raise NotMLP("a Reshape moves values between observations")
    return result


def _vector(value: np.ndarray, dims: list, width: int) -> np.ndarray:
    """A constant that broadcasts over the values only, as one number per value."""
    if value.ndim > len(dims):
        raise NotMLP("a constant with more axes than the values")
    aligned = [1] * (len(dims) - value.ndim) + list(value.shape)
    for dim, size in zip(dims, aligned, strict=True):
        if size != 1 and not (dim == "F" and size == width):
            raise NotMLP("a constant that differs between observations")
    return np.broadcast_to(value.reshape(-1), (width,)).astype(np.float64)


def _linear(chain: _Chain, op: str, attributes: dict, constants: list, position: int) -> list:
    """A layer's (kernel (inputs, outputs), bias (outputs,)) from MatMul or Gemm."""
    dims = chain.dims
    rows = [d for d in dims if d != 1] == ["N", "F"]
    if op == "MatMul":
        weight = np.asarray(constants[1 - position])
        if weight.ndim != 2 or len(dims) < 2:
            raise NotMLP("a MatMul that is not observations times a matrix")
        if position == 0 and dims[-1] == "F" and rows:
            kernel = weight
        elif position == 1 and dims[-2:] == ["F", "N"]:
            kernel = weight.T
        else:
            raise NotMLP("a MatMul over the batch axis")
        bias = np.zeros(kernel.shape[1], kernel.dtype)
    else:
        if len(dims) != 2 or position > 1 or len(constants) < 2:
            raise NotMLP("a Gemm that is not observations times a matrix")
        transposed = attributes.get("transA" if position == 0 else "transB", 0)
        seen = dims[::-1] if transposed else dims
        other = np.asarray(constants[1 - position])
        other = other.T if attributes.get("transB" if position == 0 else "transA", 0) else other
        if seen != (["N", "F"] if position == 0 else ["F", "N"]):
            raise NotMLP("a Gemm over the batch axis")
        kernel = other if position == 0 else other.T
        dims = seen
        alpha, beta = attributes.get("alpha", 1.0), attributes.get("beta", 1.0)
        kernel = kernel if alpha == 1 else kernel * np.float32(alpha)
        bias = np.zeros(kernel.shape[1], kernel.dtype)
    if kernel.shape[0] != chain.width:
        raise NotMLP(f"a layer of {kernel.shape[0]} inputs after {chain.width} values")
    chain.dims, chain.width = list(dims), kernel.shape[1]
    if op == "Gemm" and len(constants) > 2 and constants[2] is not None:
        bias = _vector(np.asarray(constants[2], np.float64) * beta, chain.dims, chain.width)
    return [np.asarray(kernel, np.float32), np.asarray(bias, np.float32)]


def _arithmetic(chain: _Chain, op: str, position: int, value: np.ndarray) -> None:
    """Sub, Add, Mul or Div by a constant: the input normalization, a layer's bias or scaling
    (folded into it), or the output's scaling (MATLAB's scalingLayer)."""
    vector = _vector(value, chain.dims, chain.width)
    if position == 1 and op in ("Div", "Sub") and chain.stage != "input":
        raise NotMLP(f"a constant {op} the values")
    if chain.stage == "input":
        if op == "Div" and position == 1 or op in ("Mul", "Div") and not vector.all():
            raise NotMLP(f"{op} of the input that is not a normalization")
        if op in ("Add", "Sub"):
            sign = -1.0 if op == "Add" else 1.0
            chain.offset = chain.offset + sign * vector * chain.scale
            if position == 1:  # c - x = (x - c) / -1
                chain.scale = -chain.scale
        else:
            chain.scale = chain.scale * vector if op == "Div" else chain.scale / vector
    elif chain.stage == "linear":
        kernel, bias = chain.layers[-1]
        if op in ("Add", "Sub"):
            bias = bias + np.float32(1 if op == "Add" else -1) * vector.astype(np.float32)
        else:
            factor = (vector if op == "Mul" else 1.0 / vector).astype(np.float32)
            kernel, bias = kernel * factor, bias * factor
        chain.layers[-1] = [kernel, bias]
    elif chain.stage in ("activated", "scaled") and chain.activations[-1] == "tanh":
        if chain.width != 1 or (op in ("Add", "Sub") and vector.any()):
            raise NotMLP("an output that is not tanh times a constant")
        if op in ("Mul", "Div"):
            chain.post_scale *= float(vector[0]) if op == "Mul" else 1.0 / float(vector[0])
        chain.stage = "scaled"
    else:
        raise NotMLP(f"{op} of a constant after an activation")


def _finish(
    path: Path,
    chain: _Chain,
    output: str,
    observation: tuple[str, ...],
    action_scale: float,
    scenario: Scenario | None,
) -> OnnxMLP:
    """The MLP of a walked chain, on all 4 observation values (rows of the first kernel in
    the graph's order; the values it does not take get zero rows)."""
    hidden = chain.activations[:-1]
    if None in hidden or len(set(hidden)) > 1:
        raise NotMLP("its layers do not have one activation between them")
    if output != "atan2":
        if chain.width != 1:
            raise NotMLP(f"its last layer has {chain.width} outputs, not one steering direction")
        if chain.activations[-1] not in (None, "tanh"):
            raise NotMLP(f"its output is {chain.activations[-1]}, not tanh or linear")
    layers = [list(layer) for layer in chain.layers]
    scale = action_scale
    if output == "atan2":
        if scale != 1.0:
            raise OnnxError(located(path, None, "action_scale does not apply to a direction"))
    elif chain.activations[-1] == "tanh":
        scale *= chain.post_scale
    else:  # linear or clipped: the scale folded into the last layer, clipped to its bound
        if scale != 1.0:
            layers[-1] = [layer * np.float32(scale) for layer in layers[-1]]
        output, scale = "clip", (chain.clip or ACTION_BOUND) * scale
    index = [OBSERVATION_NAMES.index(name) for name in observation]
    offset, divisor = np.zeros(len(OBSERVATION_NAMES)), np.ones(len(OBSERVATION_NAMES))
    offset[index], divisor[index] = chain.offset, chain.scale
    if index != list(range(len(OBSERVATION_NAMES))):
        first = np.zeros((len(OBSERVATION_NAMES), layers[0][0].shape[1]), np.float32)
        first[index] = layers[0][0]
        layers[0][0] = first
    return OnnxMLP(
        layers=[(kernel, bias) for kernel, bias in layers],
        activation=hidden[0] if hidden else "relu",
        output=output,
        scale=float(scale),
        observation_offset=offset.astype(np.float32),
        observation_scale=divisor.astype(np.float32),
        path=path,
        scenario=scenario,
    )


def direction_head(values: str, output: str, prefix: str = "direction") -> tuple[list, list]:
    """(nodes, initializers) of the steering direction atan2(v, u) of ``values`` ([N, 2]: u, v)
    as ``output`` ([N, 1]): ONNX has no Atan2, so it is Atan(v / u), turned by +-pi where u < 0,
    and +-pi/2 (0 at the origin) where u = 0; within 5e-7 rad (two float32 steps of pi) of
    ``jnp.arctan2`` on the same (u, v)."""
    from onnx import helper, numpy_helper  # optional: the onnx extra

    def name(part: str) -> str:
        return f"{prefix}/{part}"

    constants = {
        "starts_u": np.asarray([0], np.int64),
        "starts_v": np.asarray([1], np.int64),
        "ends_v": np.asarray([2], np.int64),
        "axes": np.asarray([1], np.int64),
        "zero": np.asarray(0.0, np.float32),
        "half_pi": np.asarray(math.pi / 2, np.float32),
        "pi": np.asarray(math.pi, np.float32),
        "minus_pi": np.asarray(-math.pi, np.float32),
    }
    initializers = [numpy_helper.from_array(value, name(key)) for key, value in constants.items()]
    steps = [  # (operator, inputs, output): names of this head's values, or of the constants
        ("Slice", [values, "starts_u", "starts_v", "axes"], "u"),
        ("Slice", [values, "starts_v", "ends_v", "axes"], "v"),
        ("Div", ["v", "u"], "ratio"),
        ("Atan", ["ratio"], "base"),
        ("Sign", ["v"], "sign_v"),
        ("Mul", ["sign_v", "half_pi"], "on_axis"),
        ("Equal", ["u", "zero"], "u_zero"),
        ("Where", ["u_zero", "on_axis", "base"], "straight"),
        ("Less", ["v", "zero"], "v_negative"),
        ("Where", ["v_negative", "minus_pi", "pi"], "turn"),
        ("Add", ["straight", "turn"], "turned"),
        ("Less", ["u", "zero"], "u_negative"),
        ("Where", ["u_negative", "turned", "straight"], output),
    ]
    nodes = [
        helper.make_node(
            op,
            [part if part == values else name(part) for part in inputs],
            [out if out == output else name(out)],
            name=name(out),
        )
        for op, inputs, out in steps
    ]
    return nodes, initializers


def _direction_tail(graph: OnnxGraph, tail: list, values: str, chain: _Chain) -> None:
    """The nodes after the last layer must be :func:`direction_head` of its 2 outputs."""
    from onnx import numpy_helper  # optional: the onnx extra

    if chain.stage != "linear" or chain.width != 2 or chain.dims != ["N", "F"]:
        raise NotMLP("it branches, and not into the direction head after a layer of 2")
    nodes, initializers = direction_head(values, graph.output)
    own = {tensor.name: numpy_helper.to_array(tensor) for tensor in initializers}
    expected = _signature(nodes, values, own, graph.output)
    if expected is None or _signature(tail, values, graph.constants, graph.output) != expected:
        raise NotMLP("it branches after the last layer, into something else than atan2")


def _signature(nodes: list, source: str, constants: dict, output: str) -> list | None:
    """The computation of ``nodes`` from ``source`` regardless of the names: per node its
    operator, attributes and where each input comes from (a node's output or a constant)."""
    origin: dict[str, Any] = {source: ("source",)}
    signature = []
    for index, node in enumerate(nodes):
        inputs = []
        for name in node.input:
            if name in origin:
                inputs.append(origin[name])
            elif name in constants:
                value = np.asarray(constants[name])
                inputs.append(("constant", value.dtype.str, value.shape, value.tobytes()))
            else:
                return None
        attributes = sorted((key, repr(value)) for key, value in node_attributes(node).items())
        signature.append((node.op_type, node.domain or "", tuple(inputs), tuple(attributes)))
        origin.update({name: ("node", index, k) for k, name in enumerate(node.output)})
    return signature if nodes and nodes[-1].output[0] == output else None


__all__ = [
    "InputLayout",
    "NotMLP",
    "OnnxError",
    "OnnxGraph",
    "OnnxMLP",
    "node_attributes",
    "convert",
    "direction_head",
]
