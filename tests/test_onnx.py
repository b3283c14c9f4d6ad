"""ONNX actors: our agents exported and read back as the same compiled policy (the same actions
and the same analysis), MATLAB- and torch-shaped MLP graphs converted to the compiled path, other
graphs run through onnxruntime, bad files refused in one line. Skipped without onnx and
onnxruntime."""

from __future__ import annotations

import json
import warnings

import jax
import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

import safetensors  # noqa: E402
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from helpers import SMALL  # noqa: E402
from lyapunav import load_agent  # noqa: E402
from lyapunav.agent import save_agent  # noqa: E402
from lyapunav.analysis.analyze import analyze  # noqa: E402
from lyapunav.analysis.compare import load_or_analyze  # noqa: E402
from lyapunav.analysis.options import AnalysisOptions  # noqa: E402
from lyapunav.cli import main  # noqa: E402
from lyapunav.cli.common import policy_and_scenario  # noqa: E402
from lyapunav.networks import Networks, input_scaling  # noqa: E402
from lyapunav.onnx_export import actor_mlp, export_actor  # noqa: E402
from lyapunav.onnx_graph import OnnxError, direction_head  # noqa: E402
from lyapunav.policies import HostPolicy, MLPPolicy, is_compiled, load_policy, onnx_policy  # noqa: E402
from lyapunav.trajectories import simulate  # noqa: E402
from test_shipped_agent import AGENT  # noqa: E402

OBSERVATIONS = (
    np.random.default_rng(0)
    .uniform([0.0, 0.0, -3.1, 0.0], [14.0, 14.0, 6.2, 17.0], (5000, 4))
    .astype(np.float32)
)
#: A small analysis, the same for the agent and its export (one compiled program each).
GRID = {"grid_step": 1.0, "horizon": 40, "progress": False}


@pytest.fixture(scope="module")
def agents(tmp_path_factory):
    """The shipped agent (direction encoding, target scaling, paper scenario) and a fresh one
    (angle encoding, area scaling, the small scenario), each with its ONNX export."""
    folder = tmp_path_factory.mktemp("onnx")
    networks = Networks(input_scaling(SMALL, "area"), 24, 10, "angle")
    rng = np.random.default_rng(3)  # random weights and biases, without compiling an init
    actor, critic = jax.tree_util.tree_map(
        lambda leaf: rng.normal(0.0, 0.4, leaf.shape).astype(np.float32),
        jax.eval_shape(networks.init, jax.random.key(0)),
    )
    save_agent(folder / "angle", actor, critic, {"scenario": SMALL, "networks": networks})
    made = {"direction": load_agent(AGENT), "angle": load_agent(folder / "angle")}
    for name, agent in made.items():
        export_actor(agent, folder / f"{name}.onnx")
    return folder, made


@pytest.mark.parametrize("name", ["angle", "direction"])
def test_the_export_reads_back_as_the_agent(agents, name):
    folder, made = agents
    agent = made[name]
    policy = load_policy(folder / f"{name}.onnx")
    assert isinstance(policy, MLPPolicy) and is_compiled(policy)
    assert policy.output == {"angle": "tanh", "direction": "atan2"}[name]
    assert policy.scenario.to_dict() == agent.scenario.to_dict()
    np.testing.assert_allclose(policy.act(OBSERVATIONS), agent.act(OBSERVATIONS), atol=1e-5, rtol=0)
    model = onnx.load(folder / f"{name}.onnx")
    assert model.opset_import[0].version == 17
    props = {item.key: item.value for item in model.metadata_props}
    assert props["lyapunav.format"] == "lyapunav-actor"
    assert props["lyapunav.observation"] == "x,y,theta,rel_pos"
    assert json.loads(props["lyapunav.scenario"])["name"] == agent.scenario.name
    batch = model.graph.input[0].type.tensor_type.shape.dim[0]
    assert batch.dim_param == "N" and not batch.HasField("dim_value")


@pytest.mark.parametrize("name", ["angle", "direction"])
def test_the_export_gives_the_agents_analysis(agents, name):
    folder, made = agents
    own = analyze(made[name], **GRID)
    read = analyze(load_policy(folder / f"{name}.onnx"), **GRID)
    assert read.scenario.to_dict() == own.scenario.to_dict()
    assert (
        read.verdict == own.verdict and read.statistics["violating"] == own.statistics["violating"]
    )
    for grid in ("lyapunov", "lyapunov_increment", "value_start", "value_end", "final_state"):
        np.testing.assert_allclose(getattr(read, grid), getattr(own, grid), atol=1e-5, rtol=0)
    np.testing.assert_array_equal(read.outcome, own.outcome)
    np.testing.assert_array_equal(read.end_step, own.end_step)


def test_onnxruntime_runs_the_export_as_the_agent_acts(agents):
    folder, made = agents
    runner = onnx_policy(folder / "angle.onnx", runtime="onnxruntime")
    assert isinstance(runner, HostPolicy)
    expected = made["angle"].act(OBSERVATIONS)
    np.testing.assert_allclose(runner.policy.act(OBSERVATIONS), expected, atol=1e-5, rtol=0)


def test_the_direction_heads_atan2_is_jnp_arctan2():
    """ONNX has no Atan2: the head built of Atan, Div and Where gives atan2(v, u) within 5e-7
    rad (two float32 steps of pi), on both axes and at the origin too."""
    nodes, constants = direction_head("uv", "angle")
    graph = helper.make_graph(
        nodes,
        "head",
        [helper.make_tensor_value_info("uv", TensorProto.FLOAT, ["N", 2])],
        [helper.make_tensor_value_info("angle", TensorProto.FLOAT, ["N", 1])],
        constants,
    )
    session = ort.InferenceSession(
        _model(graph).SerializeToString(), providers=["CPUExecutionProvider"]
    )
    rng = np.random.default_rng(1)
    uv = rng.standard_normal((20000, 2)) * 10.0 ** rng.uniform(-6, 6, (20000, 2))
    axes = [[0, 0], [0, 1], [0, -1], [1, 0], [-1, 0], [-1, 1e-30], [-1, -1e-30], [1e-30, -1]]
    uv = np.concatenate([uv, axes]).astype(np.float32)
    (angle,) = session.run(None, {"uv": uv})
    expected = np.asarray(jax.numpy.arctan2(uv[:, 1], uv[:, 0]))
    assert np.abs(angle[:, 0] - expected).max() <= 5e-7


# -- graphs from elsewhere ---------------------------------------------------------------------


def _model(graph, opset=17, props=None):
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)], ir_version=8)
    if props:
        helper.set_model_props(model, props)
    onnx.checker.check_model(model)
    return model


def _constant(name, value):
    return numpy_helper.from_array(np.asarray(value, np.float32), name)


def _save(tmp_path, name, nodes, initializers, shape, output_shape=("N", 1), props=None):
    graph = helper.make_graph(
        nodes,
        name,
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, list(shape))],
        [helper.make_tensor_value_info("act", TensorProto.FLOAT, list(output_shape))],
        initializers,
    )
    path = tmp_path / f"{name}.onnx"
    path.write_bytes(_model(graph, props=props).SerializeToString())
    return path


def _weights(seed, sizes):
    rng = np.random.default_rng(seed)
    return [
        (rng.normal(0, 0.3, (a, b)).astype(np.float32), rng.normal(0, 0.1, b).astype(np.float32))
        for a, b in zip(sizes[:-1], sizes[1:], strict=True)
    ]


def matlab_nchw(tmp_path):
    """MATLAB's exportONNXNetwork of an image-input actor: [N, 4, 1, 1], Flatten, Gemm with the
    weights (outputs, inputs) (transB), Relu, ..., Tanh, then its scalingLayer: Mul by pi, Add 0."""
    layers = _weights(0, (4, 12, 12, 1))
    nodes = [helper.make_node("Flatten", ["obs"], ["flat"], axis=1)]
    initializers = []
    current = "flat"
    for index, (kernel, bias) in enumerate(layers):
        initializers += [_constant(f"W{index}", kernel.T), _constant(f"B{index}", bias)]
        nodes.append(
            helper.make_node("Gemm", [current, f"W{index}", f"B{index}"], [f"fc{index}"], transB=1)
        )
        current = f"fc{index}"
        if index < len(layers) - 1:
            nodes.append(helper.make_node("Relu", [current], [f"relu{index}"]))
            current = f"relu{index}"
    initializers += [_constant("pi", [np.pi]), _constant("zero", [0.0])]
    nodes += [
        helper.make_node("Tanh", [current], ["tanh"]),
        helper.make_node("Mul", ["tanh", "pi"], ["scaled"]),
        helper.make_node("Add", ["scaled", "zero"], ["act"]),
    ]
    path = _save(tmp_path, "matlab_nchw", nodes, initializers, ("N", 4, 1, 1))

    def reference(observation):
        hidden = observation.astype(np.float64)
        for index, (kernel, bias) in enumerate(layers):
            hidden = hidden @ kernel + bias
            hidden = np.maximum(hidden, 0) if index < len(layers) - 1 else np.tanh(hidden) * np.pi
        return hidden[:, 0]

    return path, reference


def matlab_columns(tmp_path):
    """A column-wise graph with the batch last ([4, 1, 1, N]): Reshape to [4, N], W x + b (b of
    shape [outputs, 1]), Tanh between the layers; a normalization (x - c) * k first; no scaling
    of the tanh output (action_scale gives it)."""
    layers = _weights(1, (4, 10, 1))
    centre, factor = np.float32([7, 7, 0, 0]), np.float32([1 / 7, 1 / 7, 1 / np.pi, 0.05])
    initializers = [
        _constant("shape", [4, -1]),
        _constant("centre", centre.reshape(4, 1)),
        _constant("factor", factor.reshape(4, 1)),
    ]
    initializers[0] = numpy_helper.from_array(np.asarray([4, -1], np.int64), "shape")
    nodes = [
        helper.make_node("Reshape", ["obs", "shape"], ["columns"]),
        helper.make_node("Sub", ["columns", "centre"], ["centred"]),
        helper.make_node("Mul", ["centred", "factor"], ["normal"]),
    ]
    current = "normal"
    for index, (kernel, bias) in enumerate(layers):
        initializers += [
            _constant(f"W{index}", kernel.T),
            _constant(f"B{index}", bias.reshape(-1, 1)),
        ]
        nodes += [
            helper.make_node("MatMul", [f"W{index}", current], [f"mm{index}"]),
            helper.make_node("Add", [f"mm{index}", f"B{index}"], [f"fc{index}"]),
            helper.make_node("Tanh", [f"fc{index}"], [f"tanh{index}"]),
        ]
        current = f"tanh{index}"
    nodes[-1].output[0] = "act"
    path = _save(tmp_path, "matlab_columns", nodes, initializers, (4, 1, 1, "N"), (1, "N"))

    def reference(observation):
        hidden = (observation.astype(np.float64) - centre) * factor
        for kernel, bias in layers:
            hidden = np.tanh(hidden @ kernel + bias)
        return hidden[:, 0] * np.pi

    return path, reference


@pytest.mark.parametrize("build", [matlab_nchw, matlab_columns])
def test_matlab_shaped_graphs_run_compiled(tmp_path, build):
    path, reference = build(tmp_path)
    scale = np.pi if build is matlab_columns else None
    policy = onnx_policy(path, action_scale=scale)
    assert isinstance(policy, MLPPolicy)
    np.testing.assert_allclose(policy.act(OBSERVATIONS), reference(OBSERVATIONS), atol=1e-5, rtol=0)
    runner = onnx_policy(path, action_scale=scale, runtime="onnxruntime")
    np.testing.assert_allclose(policy.act(OBSERVATIONS), runner.policy.act(OBSERVATIONS), atol=1e-5)


def test_a_torch_export_runs_compiled(tmp_path):
    torch = pytest.importorskip("torch")

    class Actor(torch.nn.Module):
        def __init__(self):
            super().__init__()
            torch.manual_seed(0)
            self.net = torch.nn.Sequential(
                torch.nn.Linear(3, 16),
                torch.nn.ReLU(),
                torch.nn.Linear(16, 16),
                torch.nn.ReLU(),
                torch.nn.Linear(16, 1),
                torch.nn.Tanh(),
            )

        def forward(self, observation):
            return (self.net(observation) * np.pi).squeeze(-1)  # [N], as torch actors do

    actor, path = Actor().eval(), tmp_path / "torch.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            actor,
            torch.zeros(2, 3),
            path,
            dynamo=False,
            input_names=["obs"],
            output_names=["act"],
            dynamic_axes={"obs": {0: "N"}, "act": {0: "N"}},
        )
    policy = onnx_policy(path, observation="rel_pos,x,y")  # a graph of 3 of the values
    assert isinstance(policy, MLPPolicy)
    with torch.no_grad():
        expected = actor(torch.from_numpy(OBSERVATIONS[:, [3, 0, 1]])).numpy()
    np.testing.assert_allclose(policy.act(OBSERVATIONS), expected, atol=1e-5, rtol=0)


def test_a_graph_that_is_no_mlp_runs_through_onnxruntime(tmp_path):
    """A residual branch and a LeakyRelu: onnxruntime runs it, once per step for all starts."""
    (kernel, bias), (head, head_bias) = _weights(2, (4, 4, 1))
    nodes = [
        helper.make_node("Gemm", ["obs", "W", "B"], ["fc"]),
        helper.make_node("LeakyRelu", ["fc"], ["leaky"], alpha=0.1),
        helper.make_node("Add", ["leaky", "obs"], ["residual"]),
        helper.make_node("Gemm", ["residual", "H", "HB"], ["head"]),
        helper.make_node("Sin", ["head"], ["act"]),
    ]
    constants = [
        _constant("W", kernel),
        _constant("B", bias),
        _constant("H", head),
        _constant("HB", head_bias),
    ]
    path = _save(
        tmp_path, "residual", nodes, constants, ("N", 4), props={"lyapunav.action_scale": "3"}
    )
    policy = load_policy(path)
    assert isinstance(policy, HostPolicy) and "branches" in policy.policy.reason
    hidden = OBSERVATIONS @ kernel + bias
    expected = np.sin(
        (np.where(hidden > 0, hidden, 0.1 * hidden) + OBSERVATIONS) @ head + head_bias
    )
    np.testing.assert_allclose(policy.policy.act(OBSERVATIONS), 3 * expected[:, 0], atol=1e-5)
    result = analyze(policy, SMALL, grid_step=1.0, horizon=8, progress=False)
    assert result.policy["compiled"] is False and result.policy["path"] == str(path)


# -- bad files and the command line ------------------------------------------------------------


def _one_line_error(capsys, args, path):
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0]
    return err[0]


def test_a_file_that_is_not_onnx_is_one_line(tmp_path, capsys):
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"\x08\x07garbage that is not protobuf \xff\xfe" * 8)
    with pytest.raises(OnnxError, match="not a valid ONNX model"):
        load_policy(garbage)
    line = _one_line_error(capsys, ["analyze", str(garbage), "--out", str(tmp_path / "a")], garbage)
    assert "not a valid ONNX model" in line and not (tmp_path / "a").exists()
    missing = tmp_path / "missing.onnx"
    with pytest.raises(OnnxError, match="missing"):
        load_policy(missing)


def test_a_graph_of_another_width_is_one_line(tmp_path, capsys):
    ((kernel, bias),) = _weights(3, (5, 1))
    nodes = [
        helper.make_node("Gemm", ["obs", "W", "B"], ["fc"]),
        helper.make_node("Tanh", ["fc"], ["act"]),
    ]
    path = _save(tmp_path, "wide", nodes, [_constant("W", kernel), _constant("B", bias)], ("N", 5))
    with pytest.raises(OnnxError, match=r"takes 5 values per observation.*x, y, theta, rel_pos"):
        load_policy(path)
    out = tmp_path / "analysis"
    line = _one_line_error(capsys, ["analyze", str(path), "--out", str(out)], path)
    assert "observation=" in line and not out.exists()
    exported = tmp_path / "wide-again.onnx"
    _one_line_error(capsys, ["export", str(path), "--out", str(exported)], path)
    assert not exported.exists()
    with pytest.raises(OnnxError, match="must name distinct values"):
        onnx_policy(path, observation="x,y,speed,theta,rel_pos")


def test_export_and_analyze_at_the_command_line(agents, tmp_path, capsys):
    folder, made = agents
    actor = tmp_path / "actor.onnx"
    assert main(["export", str(folder / "angle"), "--format", "onnx", "--out", str(actor)]) == 0
    out = tmp_path / "analysis"
    args = ["analyze", str(actor), "--grid-step", "1", "--horizon", "40", "--out", str(out)]
    assert main(args) == 0
    saved = json.loads((out / "analysis.json").read_text())
    assert saved["policy"]["path"] == str(actor) and saved["policy"]["compiled"] is True
    own = analyze(made["angle"], **GRID)
    assert saved["verdict"] == own.verdict and saved["scenario"]["name"] == "small"
    assert saved["statistics"]["violating"] == own.statistics["violating"]
    # an earlier export is replaced; any other file is refused, and left as it was
    assert main(["export", str(AGENT), "--out", str(actor)]) == 0
    other = tmp_path / "other.onnx"
    other.write_text("mine")
    _one_line_error(capsys, ["export", str(AGENT), "--out", str(other)], other)
    assert other.read_text() == "mine"
    weights = tmp_path / "actor.safetensors"
    assert main(["export", str(AGENT), "--format", "safetensors", "--out", str(weights)]) == 0
    with safetensors.safe_open(weights, "np") as handle:
        assert handle.metadata()["output"] == "atan2"
        kernel = handle.get_tensor("layers.0.kernel")
    expected = actor_mlp(made["direction"]).actor_params["layers"][0][0]
    np.testing.assert_array_equal(kernel, np.asarray(expected))


def test_simulate_falsify_and_compare_take_the_onnx_file(agents):
    """They load AGENT with load_policy (the CLI through policy_and_scenario): the compiled MLP,
    whose trajectories end where the analysis' rollouts end."""
    folder, made = agents
    path = folder / "angle.onnx"
    policy, scenario = policy_and_scenario(str(path), None)
    assert isinstance(policy, MLPPolicy) and scenario is None
    options = AnalysisOptions(**GRID)
    _, compared = load_or_analyze(str(path), None, options)
    assert compared.statistics == analyze(made["angle"], options=options).statistics
    paths = simulate(policy, [(2.0, 3.0, 0.0)], GRID["horizon"])
    assert paths.scenario.to_dict() == SMALL.to_dict()
    row, column = np.flatnonzero(compared.y == 3.0)[0], np.flatnonzero(compared.x == 2.0)[0]
    np.testing.assert_allclose(paths.final_states[0], compared.final_state[row, column], atol=1e-5)
