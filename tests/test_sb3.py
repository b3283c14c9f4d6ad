"""Stable-Baselines3 agents read without unpickling: the actor of a saved zip acts as SB3's own
``predict(deterministic=True)`` does, compiled, for TD3, DDPG, SAC and PPO, on the plain and on
the normalized action space; its critic gives SB3's Q(s, pi(s)) (PPO: V(s)) for the critic value;
bad zips and files with anything but tensors are refused in one line; SB3 trains on the vector
env through the VecEnv adapter. Skipped without stable-baselines3."""

from __future__ import annotations

import io
import json
import math
import tempfile
import warnings
import zipfile

import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

import gymnasium as gym  # noqa: E402
from gymnasium.vector import AutoresetMode  # noqa: E402
from stable_baselines3.common.logger import Logger  # noqa: E402
from stable_baselines3.common.vec_env import VecEnv  # noqa: E402

import lyapunav  # noqa: E402,F401  (registers lyapunav/Navigation-v0)
from lyapunav import Scenario, analyze, dynamics  # noqa: E402
from lyapunav.analysis.evaluate import state_value  # noqa: E402
from lyapunav.cli import analyze as cli_analyze  # noqa: E402
from lyapunav.cli import main  # noqa: E402
from lyapunav.env.sb3_vec import sb3_vec_env  # noqa: E402
from lyapunav.policies import has_critic, is_compiled, load_policy, sb3_policy  # noqa: E402
from lyapunav.sb3 import SB3Error, read_sb3  # noqa: E402

OBSERVATIONS = (
    np.random.default_rng(0)
    .uniform([0.0, 0.0, -3.1, 0.0], [14.0, 14.0, 6.2, 17.0], (2000, 4))
    .astype(np.float32)
)


def quiet_learn(model, steps):
    """``model.learn`` with a logger that writes nowhere (SB3's default makes a folder
    ``SB3-<date>`` in the temporary folder at every ``learn``)."""
    model.set_logger(Logger(folder=None, output_formats=[]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(steps)
    return model


def trained(algorithm, path, steps=64, env=None, **options):
    """An SB3 agent trained for a few steps on the environment (its weights no longer the
    initial ones), saved as SB3 saves it."""
    env = env or gym.make("lyapunav/Navigation-v0")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = algorithm("MlpPolicy", env, seed=0, verbose=0, **options)
    quiet_learn(model, steps)
    model.save(path)
    return model


@pytest.fixture(scope="module")
def zips(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sb3")

    def small():  # SB3 adds its own keys to policy_kwargs: a fresh dict per agent
        return {"policy_kwargs": {"net_arch": [32, 24]}}

    def normalized():
        return gym.make("lyapunav/Navigation-v0", normalized_actions=True)

    off_policy = {"learning_starts": 16, "batch_size": 16}
    on_policy = {"n_steps": 32, "batch_size": 16}
    made = {
        "td3": trained(sb3.TD3, folder / "td3.zip", **off_policy, **small()),
        "ddpg": trained(sb3.DDPG, folder / "ddpg.zip", **off_policy, **small()),
        "sac": trained(sb3.SAC, folder / "sac.zip", **off_policy, **small()),
        "ppo": trained(sb3.PPO, folder / "ppo.zip", **on_policy, **small()),
        "td3-normalized": trained(
            sb3.TD3, folder / "td3-normalized.zip", env=normalized(), **off_policy, **small()
        ),
        "ppo-normalized": trained(
            sb3.PPO, folder / "ppo-normalized.zip", env=normalized(), **on_policy, **small()
        ),
    }
    return folder, made


def sb3_value(model, observations):
    """SB3's own critic value at the deterministic action: Q(s, pi(s)) of the first Q-network
    (``model.critic(obs, action)[0]``, the action as SB3's actor gives it, in [-1, 1]), or
    PPO's V(s)."""
    obs = torch.as_tensor(observations)
    with torch.no_grad():
        if isinstance(model, sb3.PPO):
            return model.policy.predict_values(obs)[:, 0].numpy()
        options = {"deterministic": True} if isinstance(model, sb3.SAC) else {}
        return model.critic(obs, model.actor(obs, **options))[0][:, 0].numpy()


@pytest.mark.parametrize("name", ["td3", "ddpg", "sac", "ppo"])
def test_the_actor_acts_as_sb3_predicts(zips, name):
    folder, made = zips
    policy = load_policy(folder / f"{name}.zip")
    assert is_compiled(policy)
    expected, _ = made[name].predict(OBSERVATIONS, deterministic=True)
    np.testing.assert_allclose(policy.act(OBSERVATIONS), expected[:, 0], atol=1e-5)
    actor = read_sb3(folder / f"{name}.zip")
    assert [kernel.shape for kernel, _ in actor.layers] == [(4, 32), (32, 24), (24, 1)]
    assert actor.activation == ("tanh" if name == "ppo" else "relu")
    assert actor.bound == pytest.approx(np.pi)


@pytest.mark.parametrize("name", ["td3-normalized", "ppo-normalized"])
def test_a_normalized_action_space_is_scaled_to_radians(zips, name):
    folder, made = zips
    assert made[name].action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    expected, _ = made[name].predict(OBSERVATIONS, deterministic=True)
    policy = sb3_policy(folder / f"{name}.zip")  # the bounds read from the zip's data
    np.testing.assert_allclose(policy.act(OBSERVATIONS), math.pi * expected[:, 0], atol=1e-5)
    assert read_sb3(folder / f"{name}.zip").bound == pytest.approx(math.pi)
    given = sb3_policy(folder / f"{name}.zip", action_scale=2.0)  # an override
    np.testing.assert_allclose(given.act(OBSERVATIONS), 2.0 * expected[:, 0], atol=1e-5)


@pytest.mark.parametrize("name", ["td3", "ddpg", "sac", "ppo", "td3-normalized"])
def test_the_critic_value_is_sb3s(zips, name):
    """Q(s, pi(s)) as the analysis computes it (clipped action, from the state) is SB3's."""
    folder, made = zips
    policy = load_policy(folder / f"{name}.zip")
    assert has_critic(policy)
    expected = sb3_value(made[name], OBSERVATIONS)
    actions = policy.act(OBSERVATIONS)
    values = policy.critic_apply(policy.critic_params, OBSERVATIONS, actions)
    np.testing.assert_allclose(values, expected, atol=1e-5, rtol=1e-5)
    scenario = Scenario.paper()
    states = OBSERVATIONS[:200, :3]  # RelPos (Eq. 6) is the state's, as the analysis observes it
    by_analysis = state_value(
        scenario, policy.actor_apply, policy.critic_apply, policy.actor_params,
        policy.critic_params, states,
    )  # fmt: skip
    observed = np.array(dynamics.observe(scenario, states))
    np.testing.assert_allclose(by_analysis, sb3_value(made[name], observed), atol=1e-5, rtol=1e-5)


def test_analyze_with_the_critic_value(zips, tmp_path, monkeypatch):
    folder, _ = zips
    monkeypatch.setattr(cli_analyze, "write_analysis_figures", lambda *args: [])  # tested apart
    out = tmp_path / "critic"
    args = ["analyze", str(folder / "td3.zip"), "--grid-step", "1", "--horizon", "10"]
    assert main([*args, "--value", "critic", "--out", str(out)]) == 0
    saved = json.loads((out / "analysis.json").read_text())
    assert saved["parameters"]["value"] == "critic"
    direct = analyze(load_policy(folder / "td3.zip"), grid_step=1.0, horizon=10, value="critic")
    assert saved["statistics"]["violating"] == direct.statistics["violating"]


def test_sb3_trains_on_the_vector_env_and_learn_leaves_no_folder(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where SB3's logger would write
    vector = gym.make_vec(
        "lyapunav/Navigation-v0", num_envs=4, autoreset_mode=AutoresetMode.SAME_STEP
    )
    env = sb3_vec_env(vector)
    assert isinstance(env, VecEnv) and env.num_envs == 4
    small = {"learning_starts": 32, "batch_size": 16, "policy_kwargs": {"net_arch": [16]}}
    model = trained(sb3.TD3, tmp_path / "td3.zip", steps=96, env=env, **small)
    assert model.num_timesteps == 96 and model.replay_buffer.pos == 24  # 4 transitions a step
    assert sorted(path.name for path in tmp_path.iterdir()) == ["td3.zip"]
    with pytest.raises(ValueError, match="SAME_STEP"):
        sb3_vec_env(gym.make_vec("lyapunav/Navigation-v0", num_envs=2))


def test_a_custom_activation_is_assumed_with_a_warning_and_can_be_given(tmp_path):
    path = tmp_path / "tanh.zip"
    kwargs = {"net_arch": [16, 16], "activation_fn": torch.nn.Tanh}
    model = trained(sb3.TD3, path, learning_starts=16, batch_size=16, policy_kwargs=kwargs)
    expected, _ = model.predict(OBSERVATIONS, deterministic=True)
    with pytest.warns(UserWarning, match="policy_kwargs is stored pickled.*assuming.*relu"):
        assumed = sb3_policy(path)
    assert np.abs(assumed.act(OBSERVATIONS) - expected[:, 0]).max() > 1e-3
    given = sb3_policy(path, activation="tanh")
    np.testing.assert_allclose(given.act(OBSERVATIONS), expected[:, 0], atol=1e-5)


def test_analyze_takes_the_zip_at_the_command_line(zips, tmp_path, capsys):
    folder, _ = zips
    out = tmp_path / "analysis"
    args = ["analyze", str(folder / "td3.zip"), "--grid-step", "1", "--horizon", "20"]
    assert main([*args, "--out", str(out)]) == 0
    saved = json.loads((out / "analysis.json").read_text())
    assert saved["policy"]["path"] == str(folder / "td3.zip")
    direct = analyze(load_policy(folder / "td3.zip"), grid_step=1.0, horizon=20)
    assert saved["statistics"]["violating"] == direct.statistics["violating"]


class Planted:
    """An object whose unpickling would run code: a file holding it must be refused unread."""

    ran = False

    def __reduce__(self):
        return (Planted._run, ())

    @staticmethod
    def _run():
        Planted.ran = True
        return Planted()


def test_a_policy_file_with_anything_but_tensors_is_refused_unread(zips, tmp_path):
    folder, _ = zips
    hostile = tmp_path / "hostile.zip"
    with zipfile.ZipFile(folder / "td3.zip") as source, zipfile.ZipFile(hostile, "w") as target:
        for item in source.namelist():
            if item != "policy.pth":
                target.writestr(item, source.read(item))
        buffer = io.BytesIO()
        torch.save({"actor.mu.0.weight": Planted()}, buffer)
        target.writestr("policy.pth", buffer.getvalue())
    with pytest.raises(
        SB3Error, match="policy.pth.*not a file of tensors only.*nothing unpickled"
    ) as error:
        read_sb3(hostile)
    assert "\n" not in str(error.value) and not Planted.ran


@pytest.mark.parametrize(
    ("change", "problem"),
    [
        (lambda data: data.pop("action_space"), "data.action_space': must be a gymnasium Box"),
        (lambda data: data["observation_space"].update(_shape=[5]), "shape \\(5,\\)"),
        (lambda data: data["action_space"].update(low="[-1.]"), "must be symmetric"),
    ],
)
def test_spaces_that_are_not_this_tasks_are_one_line(zips, tmp_path, change, problem):
    folder, _ = zips
    changed = tmp_path / "changed.zip"
    with zipfile.ZipFile(folder / "td3.zip") as source, zipfile.ZipFile(changed, "w") as target:
        for item in source.namelist():
            content = source.read(item)
            if item == "data":
                data = json.loads(content)
                change(data)
                content = json.dumps(data).encode()
            target.writestr(item, content)
    with pytest.raises(SB3Error, match=problem) as error:
        read_sb3(changed)
    assert str(changed) in str(error.value) and "\n" not in str(error.value)


def test_a_zip_that_is_not_an_sb3_agent(tmp_path, capsys):
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as archive:
        archive.writestr("readme.txt", "hello")
    with pytest.raises(SB3Error, match="not a Stable-Baselines3 zip"):
        read_sb3(other)
    assert main(["analyze", str(other), "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(other) in err[0]
    assert not (tmp_path / "a").exists()
