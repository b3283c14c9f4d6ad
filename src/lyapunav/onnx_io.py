"""ONNX actors read as data: an MLP-shaped graph as plain arrays, any other through onnxruntime.

An ONNX file is a protobuf message: :func:`read_onnx` parses it (``onnx``, no code runs, nothing
is unpickled) and checks it with ``onnx.checker``. A graph that is an MLP, as MATLAB's
``exportONNXNetwork`` and ``torch.onnx.export`` write a feed-forward actor, becomes an
:class:`OnnxMLP`, arrays that :func:`lyapunav.policies.onnx_policy` turns into a compiled
:class:`~lyapunav.policies.MLPPolicy`: it runs inside the compiled rollout, at the speed of our
own agents. MLP-shaped means one chain from the input to the output of

- layout nodes (Reshape, Flatten, Squeeze, Unsqueeze, Transpose, Identity, Dropout, Cast) that
  move no value between observations: inputs ``[N, 4]``, ``[N, 4, 1, 1]`` or MATLAB's
  ``[4, 1, 1, N]``, with the layer arithmetic row-wise (``x W``) or column-wise (``W x``);
- an input normalization: Sub, Add, Mul, Div by constants, before the first layer;
- layers: MatMul or Gemm, then an Add of the bias (and a Mul or Div by constants, folded in);
- one activation between the layers (Relu, Tanh or Sigmoid);
- the output: Tanh then a Mul by a constant (MATLAB's ``scalingLayer``), a Clip, the bare last
  layer, or the direction encoding's atan2 as :func:`direction_head` builds it.

Anything else (another operator, a branch, a residual) runs through onnxruntime, once per step
for all starts at once, as an :class:`OnnxRuntimeActor` (a host callback; slower, not compiled).

**What the graph cannot say.** The observation is (x, y, theta, RelPos) (SPEC.md): a graph may
take some of them in another order (``observation``, names of
:data:`~lyapunav.networks.OBSERVATION_NAMES`), its batch axis may be the first or the last
(``batch``; default: its one symbolic dimension, else the first), and its output may be a
normalized action (``action_scale`` multiplies it). Each is taken from the argument, else from
the graph's ``metadata_props`` (``lyapunav.observation`` = ``x,y,theta,rel_pos``,
``lyapunav.batch`` = ``first``, ``lyapunav.action_scale`` = ``1``; and ``lyapunav.scenario``,
the scenario as JSON), else the default. Files that :mod:`lyapunav.onnx_export` writes carry
them all. Weights in external data files are not read. A file that is not an ONNX model of this
task raises :class:`OnnxError`, one line naming the file and the problem.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lyapunav.errors import located
from lyapunav.networks import OBSERVATION_NAMES
from lyapunav.onnx_graph import (
    InputLayout,
    NotMLP,
    OnnxError,
    OnnxGraph,
    OnnxMLP,
    convert,
)
from lyapunav.scenario import Scenario

FORMAT = "lyapunav-actor"
FORMAT_VERSION = 1
#: The prefix of the ``metadata_props`` keys that this module reads and the exporter writes.
METADATA = "lyapunav."
BATCH_AXES = ("first", "last")
INSTALL = "pip install 'lyapunav[onnx]'"
_FLOATS = {1: np.float32, 10: np.float16, 11: np.float64}  # ONNX element types


@dataclass(frozen=True)
class _Options:
    observation: tuple[str, ...]
    batch: str | None
    action_scale: float
    scenario: Scenario | None


def read_onnx(
    path: str | Path,
    observation: str | tuple[str, ...] | None = None,
    batch: str | None = None,
    action_scale: float | None = None,
    runtime: str = "auto",
) -> OnnxMLP | OnnxRuntimeActor:
    """The actor of the ONNX file at ``path`` (module docstring): arrays if MLP-shaped (and
    ``runtime`` is ``auto``), else an onnxruntime policy (always with ``onnxruntime``)."""
    path = Path(path)
    if runtime not in ("auto", "onnxruntime"):
        raise OnnxError(f"runtime must be auto or onnxruntime, not {runtime!r}")
    model = _load(path)
    options = _options(path, model, observation, batch, action_scale)
    graph = OnnxGraph(path, model)
    layout = _input_layout(path, graph, options)
    reason = "runtime onnxruntime was asked for"
    if runtime == "auto":
        try:
            return convert(
                path, graph, layout, options.observation, options.action_scale, options.scenario
            )
        except NotMLP as exc:
            reason = str(exc)
    return OnnxRuntimeActor(path, model, graph, layout, options, reason)


def _load(path: Path) -> Any:
    try:
        import onnx  # optional: the onnx extra
    except ImportError:
        raise OnnxError(f"{path}: reading ONNX actors needs onnx: {INSTALL}") from None
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise OnnxError(located(path, None, "missing")) from None
    except OSError as exc:
        raise OnnxError(located(path, None, f"cannot read ({exc.strerror or exc})")) from None
    try:
        model = onnx.load_model_from_string(data)
        onnx.checker.check_model(model)
    except Exception as exc:  # protobuf's DecodeError, the checker's ValidationError
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise OnnxError(located(path, None, f"not a valid ONNX model ({first})")) from None
    if not model.graph.node or not model.graph.output:
        raise OnnxError(located(path, None, "not a valid ONNX model (its graph is empty)"))
    return model


def _options(path: Path, model: Any, observation, batch, action_scale) -> _Options:
    """The layout and scale: the argument, else the graph's metadata, else the default."""
    metadata = {item.key: item.value for item in model.metadata_props}

    def given(name: str, value: Any) -> tuple[Any, str]:
        if value is not None:
            return value, name
        return metadata.get(METADATA + name), f"metadata {METADATA}{name}"

    names, where = given("observation", observation)
    if names is None:
        names = OBSERVATION_NAMES
    if isinstance(names, str):
        names = tuple(part.strip() for part in names.split(","))
    names = tuple(names)
    unknown = [name for name in names if name not in OBSERVATION_NAMES]
    if unknown or not names or len(set(names)) != len(names):
        problem = f"must name distinct values of {', '.join(OBSERVATION_NAMES)}, got {names}"
        raise OnnxError(located(path, None, f"{where} {problem}"))
    batch, where = given("batch", batch)
    if batch is not None and batch not in BATCH_AXES:
        raise OnnxError(located(path, None, f"{where} must be first or last, got {batch!r}"))
    scale, where = given("action_scale", action_scale)
    try:
        scale = 1.0 if scale is None else float(scale)
    except (TypeError, ValueError):
        scale = math.nan
    if not (math.isfinite(scale) and scale > 0):
        raise OnnxError(located(path, None, f"{where} must be a positive number, got {scale}"))
    scenario = None
    if METADATA + "scenario" in metadata:
        source = f"{path}: metadata {METADATA}scenario"
        try:
            scenario = Scenario.from_dict(json.loads(metadata[METADATA + "scenario"]), source)
        except (json.JSONDecodeError, TypeError) as exc:
            raise OnnxError(f"{source}: not valid JSON ({exc})") from None
    return _Options(names, batch, scale, scenario)


def _input_layout(path: Path, graph: OnnxGraph, options: _Options) -> InputLayout:
    value = graph.input
    tensor = value.type.tensor_type
    if not value.type.HasField("tensor_type") or tensor.elem_type not in _FLOATS:
        problem = f"input '{value.name}' must be a float tensor (float32, float16 or float64)"
        raise OnnxError(located(path, None, problem))
    sizes = [dim.dim_value if dim.HasField("dim_value") else None for dim in tensor.shape.dim]
    if not tensor.HasField("shape"):
        sizes = [None, len(options.observation)]
    if not sizes:
        raise OnnxError(located(path, None, f"input '{value.name}' is a scalar"))
    symbolic = [axis for axis, size in enumerate(sizes) if size is None]
    only_last = len(sizes) > 1 and symbolic == [len(sizes) - 1]  # MATLAB's [4, 1, 1, N]
    batch = options.batch or ("last" if only_last else "first")
    axis = 0 if batch == "first" else len(sizes) - 1
    rest = [size for index, size in enumerate(sizes) if index != axis]
    if rest.count(None) > 1:
        problem = f"input '{value.name}' has shape {_shape(sizes)}: more than one unknown axis"
        raise OnnxError(located(path, None, problem))
    known = math.prod(size for size in rest if size is not None)
    wanted = len(options.observation)
    if None in rest and wanted % known == 0:
        rest[rest.index(None)] = wanted // known
    width = math.prod(rest)
    if width != wanted:
        problem = (
            f"input '{value.name}' of shape {_shape(sizes)} takes {width} values per observation; "
            f"the observation given is {wanted}: {', '.join(options.observation)} (give the "
            "values it takes, in its order, as observation=...)"
        )
        raise OnnxError(located(path, None, problem))
    dims: list[Any] = [1 if size == 1 else "F" for size in rest]
    if width == 1 and rest:
        dims[-1] = "F"
    if dims.count("F") != 1:  # the values over several axes: no row to follow
        dims = ["?" for _ in rest]
    dims.insert(axis, "N")
    return InputLayout(
        value.name, dims, width, batch, sizes[axis], tuple(rest), _FLOATS[tensor.elem_type]
    )


def _shape(sizes: list[int | None]) -> str:
    return "[" + ", ".join("?" if size is None else str(size) for size in sizes) + "]"


# -- any other graph: onnxruntime --------------------------------------------------------------


class OnnxRuntimeActor:
    """An ONNX actor run by onnxruntime (CPU) on the host: a :class:`~lyapunav.policies.Policy`
    (``act``) that :class:`~lyapunav.policies.HostPolicy` calls once per step for all starts.

    ``reason``: why the graph is not converted to the compiled path."""

    def __init__(
        self,
        path: Path,
        model: Any,
        graph: OnnxGraph,
        layout: InputLayout,
        options: _Options,
        reason: str,
    ):
        try:
            import onnxruntime  # optional: the onnx extra
        except ImportError:
            problem = f"not MLP-shaped ({reason}): running it needs onnxruntime: {INSTALL}"
            raise OnnxError(located(path, None, problem)) from None
        settings = onnxruntime.SessionOptions()
        settings.log_severity_level = 3
        try:
            self.session = onnxruntime.InferenceSession(
                model.SerializeToString(), settings, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime's own error types
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise OnnxError(located(path, None, f"onnxruntime cannot run it ({first})")) from None
        self.path, self.layout, self.reason = path, layout, reason
        self.output_name = graph.output
        self.index = [OBSERVATION_NAMES.index(name) for name in options.observation]
        self.action_scale = options.action_scale
        self.scenario = options.scenario

    def act(self, observation: Any) -> np.ndarray:
        """Steering directions (N,) in radians for observations (N, 4) (x, y, theta, RelPos)."""
        observation = np.asarray(observation, np.float32)
        rows = observation.reshape(-1, len(OBSERVATION_NAMES))[:, self.index]
        size = self.layout.batch_size
        if size is None or size == len(rows):
            actions = self._run(rows)
        else:  # a graph of a fixed batch size: in batches of it, the last one padded
            count = -(-len(rows) // size) * size
            padded = np.concatenate([rows, np.repeat(rows[-1:], count - len(rows), 0)])
            batches = [self._run(padded[i : i + size]) for i in range(0, count, size)]
            actions = np.concatenate(batches)[: len(rows)]
        return (actions * self.action_scale).astype(np.float32).reshape(observation.shape[:-1])

    def _run(self, rows: np.ndarray) -> np.ndarray:
        count, shape = len(rows), self.layout.feature_shape
        rows = rows.astype(self.layout.dtype)
        batch = rows.reshape(count, *shape) if self.layout.batch == "first" else rows.T
        if self.layout.batch == "last":
            batch = batch.reshape(*shape, count)
        (actions,) = self.session.run([self.output_name], {self.layout.name: batch})
        actions = np.asarray(actions, np.float64)
        if actions.size != count:
            problem = (
                f"returned {actions.size} values for {count} observations; an actor returns "
                "one steering direction per observation"
            )
            raise OnnxError(located(self.path, None, problem))
        return actions.reshape(count)

    def __repr__(self) -> str:
        return f"OnnxRuntimeActor({str(self.path)!r})"


__all__ = [
    "BATCH_AXES",
    "FORMAT",
    "FORMAT_VERSION",
    "METADATA",
    "OnnxError",
    "OnnxMLP",
    "OnnxRuntimeActor",
    "read_onnx",
]
