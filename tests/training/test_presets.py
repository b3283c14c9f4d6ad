"""Training presets: the shipped ones, overrides, and clear errors for bad files and values."""

from __future__ import annotations

import warnings

import pytest

from lyapunav.errors import LyapunavError, PresetError
from lyapunav.training.presets import Preset, PresetWarning, parse_override


def test_paper_preset_is_tables_1_to_4_verbatim():
    preset = Preset.shipped("paper")
    agent, training = preset.agent, preset.training
    assert agent.sample_time == 0.1
    assert agent.target_smooth_factor == 1e-3
    assert agent.discount_factor == 0.995
    assert agent.mini_batch_size == 128
    assert agent.experience_buffer_length == 1_000_000
    assert agent.noise.variance == 0.1 and agent.noise.variance_decay_rate == 1e-5
    assert agent.noise.mean_attraction_constant == 0.15 and agent.noise.variance_min == 0
    for network in (preset.actor, preset.critic):
        assert network.learn_rate == 1
        assert network.gradient_threshold == 1
        assert network.l2_regularization_factor == 0.01
    assert training.max_episodes == 20_000 and training.max_steps_per_episode == 1000
    assert training.score_averaging_window_length == 50
    assert training.stop_training_criteria == "AverageReward"
    assert training.stop_training_value == 200
    assert agent.reward_scale == 1 and agent.reward_clip == 0
    assert preset.inputs.observation_scaling == "none"


def test_paper_preset_warns_that_its_learn_rate_is_the_printed_value():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        Preset.shipped("paper").warn()
    messages = [str(w.message) for w in caught if issubclass(w.category, PresetWarning)]
    assert len(messages) == 2 and all("printed in the paper" in m for m in messages)
    assert Preset.shipped("tuned").warnings() == []


def test_tuned_preset_keeps_the_papers_structure():
    tuned, paper = Preset.shipped("tuned"), Preset.shipped("paper")
    assert tuned.agent.mini_batch_size == paper.agent.mini_batch_size
    assert tuned.agent.noise.mean_attraction_constant == 0.15
    assert tuned.training.max_steps_per_episode == 1000
    assert tuned.actor.learn_rate < 0.1 and tuned.critic.learn_rate < 0.1


def test_direction_preset_is_wide_with_the_direction_encoding_and_shorter_episodes():
    direction, wide = Preset.shipped("direction"), Preset.shipped("wide")
    assert direction.inputs.action_encoding == "direction"
    assert wide.inputs.action_encoding == "angle"  # the paper's, as every other shipped preset
    assert direction.training.max_steps_per_episode == 250  # the judging horizon plus 50
    same = wide.with_overrides(
        {"inputs.action_encoding": "direction", "training.max_steps_per_episode": 250}
    ).to_dict()
    assert {
        key: v for key, v in direction.to_dict().items() if key not in ("name", "description")
    } == {key: v for key, v in same.items() if key not in ("name", "description")}


#: What td3 changes in direction (the measured departures of its file).
TD3_DEPARTURES = {
    "agent.twin_critics": True,
    "agent.target_policy_noise": 0.2,
    "agent.target_noise_clip": 0.5,
    "agent.policy_delay": 2,
    "agent.discount_factor": 0.995,
    "agent.noise.episode_start": "stationary",
    "training.starts": "area",
    "training.max_total_steps": 300_000,
    "inputs.heading": "ignored",
    "training.tracked_focus": 0.9,
}


def test_td3_preset_is_direction_with_its_measured_departures():
    td3, direction = Preset.shipped("td3"), Preset.shipped("direction")
    same = direction.with_overrides(TD3_DEPARTURES).to_dict()
    ours = {key: v for key, v in td3.to_dict().items() if key not in ("name", "description")}
    assert ours == {key: v for key, v in same.items() if key not in ("name", "description")}
    assert td3.agent.discount_factor == Preset.shipped("paper").agent.discount_factor  # Table 3
    assert td3.training.max_total_steps <= 300_000  # issue 16's budget
    assert td3.warnings() == []


def test_overrides_with_dotted_keys():
    preset = Preset.shipped("paper").with_overrides(
        {"actor.learn_rate": 1e-3, "inputs.observation_scaling": "area"}
    )
    assert preset.actor.learn_rate == 1e-3 and preset.critic.learn_rate == 1
    assert preset.inputs.observation_scaling == "area"
    assert Preset.shipped("paper").actor.learn_rate == 1  # unchanged


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("actor.learn_rate=1e-3", ("actor.learn_rate", 1e-3)),
        ("training.max_episodes = 10", ("training.max_episodes", 10)),
        ("inputs.observation_scaling=area", ("inputs.observation_scaling", "area")),
        ('name="mine"', ("name", "mine")),
    ],
)
def test_parse_override(text, expected):
    assert parse_override(text) == expected


@pytest.mark.parametrize(
    ("overrides", "fragment"),
    [
        ({"actor.learnrate": 1e-3}, "key 'actor.learnrate': unknown key"),
        ({"actors.learn_rate": 1e-3}, "key 'actors': unknown section"),
        ({"actor": 1}, "key 'actor': unknown key"),
        ({"actor.learn_rate": -1.0}, "key 'actor.learn_rate': Input should be greater than 0"),
        ({"training.max_episodes": "many"}, "key 'training.max_episodes'"),
        ({"inputs.observation_scaling": "big"}, "key 'inputs.observation_scaling'"),
    ],
)
def test_bad_overrides_name_the_key(overrides, fragment):
    with pytest.raises(PresetError) as info:
        Preset.shipped("tuned").with_overrides(overrides)
    assert fragment in str(info.value) and str(info.value).startswith("--set")


def test_bad_override_syntax():
    with pytest.raises(PresetError, match="expected KEY=VALUE"):
        parse_override("actor.learn_rate")


def write(tmp_path, text: str):
    path = tmp_path / "mine.toml"
    path.write_text(text)
    return path


MINIMAL = """
name = "mine"
[actor]
learn_rate = 1e-3
[critic]
learn_rate = 1e-3
"""


def test_a_minimal_preset_file_takes_the_papers_defaults(tmp_path):
    preset = Preset.resolve(write(tmp_path, MINIMAL))
    assert preset.name == "mine" and preset.agent.discount_factor == 0.995
    assert preset.training.stop_training_value == 200


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("name = ", "not valid TOML"),
        (MINIMAL + "[agent]\nmini_batch_size = 0\n", "key 'agent.mini_batch_size'"),
        (MINIMAL + "[agent]\ndiscount_factor = 1.5\n", "key 'agent.discount_factor'"),
        (MINIMAL + "[agent.noise]\nvariance = -0.1\n", "key 'agent.noise.variance'"),
        (MINIMAL + "[training]\nstop_training_criteria = 'Reward'\n", "stop_training_criteria"),
        ("typo = 1\n" + MINIMAL, "key 'typo': unknown key"),
        (MINIMAL + "typo = 1\n", "key 'critic.typo': unknown key"),
        (MINIMAL.replace("[critic]\nlearn_rate = 1e-3\n", ""), "key 'critic': missing"),
        (MINIMAL + "[agent]\nexperience_buffer_length = 1.5\n", "experience_buffer_length"),
    ],
)
def test_bad_preset_files_name_file_and_key(tmp_path, text, fragment):
    path = write(tmp_path, text)
    with pytest.raises(PresetError) as info:
        Preset.resolve(path)
    message = str(info.value)
    assert message.startswith(str(path)) and fragment in message and "\n" not in message
    assert isinstance(info.value, LyapunavError)


def test_missing_preset_file(tmp_path):
    with pytest.raises(PresetError, match="no such preset file"):
        Preset.resolve(tmp_path / "nope.toml")
    with pytest.raises(PresetError, match="no such preset"):
        Preset.shipped("fast")


def test_a_folder_named_as_a_shipped_preset_does_not_hide_it(tmp_path, monkeypatch):
    """`lyapunav train --out td3` leaves a folder `td3`; `--preset td3` is still the preset."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "td3").mkdir()
    assert Preset.resolve("td3") == Preset.shipped("td3")
    (tmp_path / "tuned").write_text(MINIMAL)  # a file of that name comes first
    assert Preset.resolve("tuned").name == "mine"
