"""Agent files: save/load round trip, the Agent API, and clear errors for bad files."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

import lyapunav
from lyapunav.agent import FORMAT_VERSION, load_agent, save_agent
from lyapunav.errors import AgentFileError, LyapunavError
from lyapunav.networks import Networks, input_scaling


@pytest.fixture
def saved(tmp_path, paper):
    scaling = input_scaling(paper, "area")
    actor, critic = Networks(scaling).init(jax.random.key(3))
    folder = save_agent(
        tmp_path / "agent",
        actor,
        critic,
        {"scenario": paper, "input_scaling": scaling, "seed": 3, "preset": {"name": "test"}},
    )
    return folder, actor, critic, scaling


def test_round_trip_keeps_weights_scenario_and_metadata(saved, paper):
    folder, actor, critic, scaling = saved
    agent = lyapunav.load_agent(folder)
    for original, loaded in ((actor, agent.actor_params), (critic, agent.critic_params)):
        same = jax.tree_util.tree_map(np.array_equal, original, loaded)
        assert all(jax.tree_util.tree_leaves(same))
    assert agent.scenario.to_dict() == paper.to_dict()
    np.testing.assert_array_equal(agent.scenario.obstacles, paper.obstacles)
    assert agent.metadata["seed"] == 3
    assert agent.metadata["format_version"] == FORMAT_VERSION
    assert agent.metadata["networks"]["input_scaling"] == scaling.to_dict()
    assert agent.path == folder
    assert "jax" in agent.metadata["versions"]


@pytest.mark.parametrize("name", ["agent.json", "agent.safetensors"])
def test_load_accepts_either_file(saved, name):
    folder = saved[0]
    agent = load_agent(folder / name)
    assert agent.path == folder


def test_act_and_q_are_batched_numpy_and_match_the_pure_functions(saved):
    agent = load_agent(saved[0])
    observations = np.random.default_rng(0).uniform(0, 14, (7, 4)).astype(np.float32)
    actions = agent.act(observations)
    assert isinstance(actions, np.ndarray) and actions.shape == (7,)
    assert np.all(np.abs(actions) <= np.pi)
    np.testing.assert_allclose(actions, agent.actor_apply(agent.actor_params, observations))
    assert agent.act(observations[0]).shape == ()
    np.testing.assert_allclose(agent.act(observations[0]), actions[0], rtol=1e-6)
    values = agent.q(observations, actions)
    assert values.shape == (7,)
    pure = agent.critic_apply(agent.critic_params, observations, actions)
    np.testing.assert_allclose(values, pure, rtol=1e-6)


def test_pure_functions_trace_with_params_as_arguments(saved):
    agent = load_agent(saved[0])
    compiled = jax.jit(lambda params, obs: agent.actor_apply(params, obs))
    observations = np.ones((3, 4), np.float32)
    np.testing.assert_allclose(compiled(agent.actor_params, observations), agent.act(observations))


def test_tensor_names_follow_the_paper(saved):
    import safetensors.numpy

    tensors = safetensors.numpy.load_file(saved[0] / "agent.safetensors")
    assert "actor/ActorFC1/kernel" in tensors and "critic/fc5/bias" in tensors
    assert sum(t.size for n, t in tensors.items() if n.startswith("actor/")) == 2851
    assert sum(t.size for n, t in tensors.items() if n.startswith("critic/")) == 301


def _error(path) -> str:
    with pytest.raises(AgentFileError) as info:
        load_agent(path)
    message = str(info.value)
    assert "\n" not in message
    assert isinstance(info.value, LyapunavError)
    return message


def test_missing_folder(tmp_path):
    assert "missing" in _error(tmp_path / "nowhere")


def test_truncated_weights(saved):
    weights = saved[0] / "agent.safetensors"
    weights.write_bytes(weights.read_bytes()[:-100])
    message = _error(saved[0])
    assert "agent.safetensors" in message and "sha256" in message


def _rewrite(folder, change):
    path = folder / "agent.json"
    document = json.loads(path.read_text())
    change(document)
    path.write_text(json.dumps(document))


def test_truncated_weights_with_matching_checksum_is_not_a_safetensors_file(saved):
    import hashlib

    weights = saved[0] / "agent.safetensors"
    weights.write_bytes(weights.read_bytes()[:50])
    digest = hashlib.sha256(weights.read_bytes()).hexdigest()
    _rewrite(saved[0], lambda d: d["weights"].update(sha256=digest))
    assert "not a valid safetensors file" in _error(saved[0])


def test_missing_weights(saved):
    (saved[0] / "agent.safetensors").unlink()
    message = _error(saved[0])
    assert "agent.safetensors" in message and "missing" in message


@pytest.mark.parametrize("where", ["absolute", "parent", "symlink"])
def test_weights_file_outside_the_agent_folder_is_refused(saved, where):
    """agent.json names its weights file: it must lie in the agent's folder, whatever the path."""
    folder = saved[0]
    elsewhere = folder.parent / "elsewhere.safetensors"
    elsewhere.write_bytes((folder / "agent.safetensors").read_bytes())
    names = {"absolute": str(elsewhere), "parent": "../elsewhere.safetensors", "symlink": "link"}
    (folder / "link").symlink_to(elsewhere)
    _rewrite(folder, lambda d: d["weights"].update(file=names[where]))
    message = _error(folder)
    assert "agent.json" in message and "key 'weights.file'" in message
    assert "outside" in message


def test_weights_file_of_the_wrong_type_is_refused(saved):
    _rewrite(saved[0], lambda d: d["weights"].update(file=["agent.safetensors"]))
    assert "key 'weights.file'" in _error(saved[0])


def test_truncated_json(saved):
    path = saved[0] / "agent.json"
    path.write_text(path.read_text()[:40])
    message = _error(saved[0])
    assert "agent.json" in message and "not valid JSON" in message


def test_not_an_agent_file(saved, tmp_path):
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"hello": 1}))
    assert "key 'format'" in _error(other)
    pickle_like = tmp_path / "model.pkl"
    pickle_like.write_bytes(b"\x80\x04\x95 not a json file")
    assert "not valid JSON" in _error(pickle_like)


def test_wrong_format_version(saved):
    _rewrite(saved[0], lambda d: d.update(format_version=99))
    message = _error(saved[0])
    assert "format_version" in message and "99" in message


def test_mismatched_tensor_shape(saved, paper):
    # Weights of networks built for another input size: same names, other shapes.
    import hashlib

    import safetensors.numpy

    weights = saved[0] / "agent.safetensors"
    tensors = safetensors.numpy.load_file(weights)
    tensors["critic/fc1/kernel"] = np.zeros((5, 10), np.float32)
    data = safetensors.numpy.save(tensors)
    weights.write_bytes(data)
    _rewrite(saved[0], lambda d: d["weights"].update(sha256=hashlib.sha256(data).hexdigest()))
    message = _error(saved[0])
    assert "critic/fc1/kernel" in message and "(5, 10)" in message


def test_missing_and_unexpected_tensor(saved):
    import hashlib

    import safetensors.numpy

    weights = saved[0] / "agent.safetensors"
    tensors = safetensors.numpy.load_file(weights)
    tensors["actor/ActorFC4/kernel"] = tensors.pop("actor/ActorFC3/kernel")
    data = safetensors.numpy.save(tensors)
    weights.write_bytes(data)
    _rewrite(saved[0], lambda d: d["weights"].update(sha256=hashlib.sha256(data).hexdigest()))
    assert "'actor/ActorFC3/kernel' missing" in _error(saved[0])


def test_bad_scenario_in_metadata(saved):
    _rewrite(saved[0], lambda d: d["scenario"].pop("target"))
    message = _error(saved[0])
    assert "agent.json" in message and "target" in message


def test_save_is_atomic_and_leaves_no_temporary_files(saved):
    folder = saved[0]
    assert sorted(p.name for p in folder.iterdir()) == ["agent.json", "agent.safetensors"]


def test_save_rejects_parameters_of_other_networks(tmp_path, paper):
    actor, critic = Networks().init(jax.random.key(0))
    with pytest.raises(ValueError, match="Tables 1-2"):
        save_agent(tmp_path / "a", critic, actor, {"scenario": paper})
    assert not (tmp_path / "a").exists()


def assert_refused(tmp_path, folder, document) -> None:
    """The agent's tensors under an edited ``agent.json`` do not load."""
    other = tmp_path / "mislabelled"
    other.mkdir()
    (other / "agent.json").write_text(json.dumps(document))
    (other / "agent.safetensors").write_bytes((folder / "agent.safetensors").read_bytes())
    with pytest.raises(AgentFileError):
        load_agent(other)


def test_wider_networks_round_trip(tmp_path, paper):
    wide = Networks(input_scaling(paper, "target"), actor_hidden=32, critic_hidden=64)
    actor, critic = wide.init(jax.random.key(5))
    folder = save_agent(tmp_path / "wide", actor, critic, {"scenario": paper, "networks": wide})
    agent = load_agent(folder)
    assert agent.networks == wide
    assert agent.critic_params["fc1"]["kernel"].shape == (4, 64)
    observation = np.array([[3.0, 4.0, 0.0, 5.0]], np.float32)
    expected = np.asarray(wide.actor_apply(actor, observation))
    np.testing.assert_allclose(agent.act(observation), expected, rtol=1e-6)
    # a file that says 10-unit critic but holds 64-unit tensors is refused
    document = json.loads((folder / "agent.json").read_text())
    document["networks"]["critic"]["observation_path"][0][1] = 10
    assert_refused(tmp_path, folder, document)


def test_direction_agents_round_trip(tmp_path, paper):
    """inputs.action_encoding = "direction" is saved in the agent file (ActorAtan2) and loaded
    back; a file whose actor head says tanh over a 2-output ActorFC3 is refused."""
    networks = Networks(
        input_scaling(paper, "target"), critic_hidden=64, action_encoding="direction"
    )
    actor, critic = networks.init(jax.random.key(7))
    folder = save_agent(tmp_path / "dir", actor, critic, {"scenario": paper, "networks": networks})
    document = json.loads((folder / "agent.json").read_text())
    assert document["networks"]["action_encoding"] == "direction"
    assert document["networks"]["actor"]["layers"][-1] == ["ActorAtan2"]
    agent = load_agent(folder)
    assert agent.networks == networks
    observation = np.array([[3.0, 4.0, 0.0, 5.0], [11.0, 2.0, 1.0, 10.0]], np.float32)
    expected = np.asarray(networks.actor_apply(actor, observation))
    np.testing.assert_allclose(agent.act(observation), expected, rtol=1e-6)
    np.testing.assert_allclose(
        agent.q(observation, np.array([3.1, -3.1], np.float32)),
        np.asarray(networks.critic_apply(critic, observation, np.array([3.1, -3.1]))),
        rtol=1e-6,
    )
    document["networks"]["actor"]["layers"][-1:] = [["ActorTanh"], ["ActorScaling", np.pi]]
    document["networks"]["actor"]["layers"][-3] = ["ActorFC3", 1]
    assert_refused(tmp_path, folder, document)


def test_the_wide_preset_widens_the_critic_only():
    from lyapunav.networks import parameter_count
    from lyapunav.training.ddpg import DDPG
    from lyapunav.training.presets import Preset

    trainer = DDPG(Preset.shipped("wide"), "paper")
    actor, critic = trainer.networks.init(jax.random.key(0))
    assert parameter_count(actor) == 2851  # Table 2
    assert trainer.networks.critic_hidden == 64 and parameter_count(critic) > 301
    assert Preset.shipped("tuned").critic.hidden_units is None  # the paper's 10 units


def _in_networks(path: str, value=None, *, drop: bool = False, append=None):
    """A change of agent.json's ``networks`` spec at a dotted path (``actor.layers.2.1``)."""

    def change(document):
        *parents, last = path.split(".")
        node = document["networks"]
        for part in parents:
            node = node[int(part)] if part.isdigit() else node[part]
        key = int(last) if last.isdigit() else last
        if drop:
            node.pop(key)
        elif append is not None:
            node[key].append(append)
        else:
            node[key] = value

    return change


@pytest.mark.parametrize(
    ("change", "key", "problem"),
    [
        (_in_networks("actor.layers.1", drop=True), "networks.actor.layers", "expected"),
        (_in_networks("actor.layers", append=["ActorFC4", 1]), "networks.actor.layers", "expected"),
        (
            _in_networks("critic.common_path.0", drop=True),
            "networks.critic.common_path",
            "expected",
        ),
        (_in_networks("actor.layers.2.1", 40), "networks.actor.layers[2][1]", "is 40, expected 50"),
        (_in_networks("critic.action_path.0.1", 7), "networks.critic.action_path[0][1]", "is 7"),
        (
            _in_networks("actor.layers.4.0", "ActorSigmoid"),
            "networks.actor.layers[4][0]",
            "is 'Act",
        ),
        (_in_networks("actor.layers.0.1", 0), "networks.actor.layers[0][1]", "at least 1 unit"),
        (_in_networks("actor.layers.0.1", "50"), "networks.actor.layers[0][1]", "at least 1 unit"),
        (_in_networks("critic.observation_path", []), "networks.critic.observation_path[0]", "mis"),
        (_in_networks("actor", drop=True), "networks.actor", "missing"),
        (
            _in_networks("input_scaling.observation_scale.1", 0.0),
            "networks.input_scaling.observation_scale[1]",
            "must be positive",
        ),
        (
            _in_networks("input_scaling.observation_scale.0", -7.0),
            "networks.input_scaling.observation_scale[0]",
            "must be positive",
        ),
        (
            _in_networks("input_scaling.observation_scale", [1.0, 1.0, 1.0]),
            "networks.input_scaling.observation_scale",
            "must list 4 numbers (x, y, theta, rel_pos), got 3 entries",
        ),
        (
            _in_networks("input_scaling.observation_offset.2", "pi"),
            "networks.input_scaling.observation_offset[2]",
            "must be a number",
        ),
        (
            _in_networks("input_scaling.observation_offset.2", 1e39),
            "networks.input_scaling.observation_offset[2]",
            "finite in float32",
        ),
        (
            _in_networks("input_scaling.action_scale", 0),
            "networks.input_scaling.action_scale",
            "pos",
        ),
        (
            _in_networks("input_scaling.action_scale", drop=True),
            "networks.input_scaling.action_scale",
            "mis",
        ),
        (_in_networks("input_scaling", [1, 2]), "networks.input_scaling", "must be a table"),
        (lambda d: d.pop("networks"), "networks", "missing"),
    ],
)
def test_a_network_spec_that_does_not_fit_is_one_line_naming_the_key(saved, change, key, problem):
    _rewrite(saved[0], change)
    message = _error(saved[0])
    assert "agent.json" in message and f"key '{key}'" in message and problem in message
