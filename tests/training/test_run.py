"""Training runs of the training layer (no hook, the scenario's starts): folder layout, logs,
agents, checkpoints, Ctrl-C and resume equivalence."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import safetensors.numpy

import lyapunav
from helpers import SMALL_RUN, event_scalars
from lyapunav.errors import CheckpointError, PresetError
from lyapunav.training import launch
from lyapunav.training.checkpoints import checkpoint_folder
from lyapunav.training.logs import PROGRESS_COLUMNS, ProgressLogs, RunWarning
from lyapunav.training.presets import Preset
from lyapunav.training.run import TrainingInterrupted

#: The module's fixtures are expensive: its tests run on one worker (conftest.py).
pytestmark = pytest.mark.shared_setup(cost=15)

#: Shared by every test here (and the other tests of runs), so that the trainer compiles once.
SMALL = SMALL_RUN


def small(**extra) -> Preset:
    return Preset.shipped("tuned").with_overrides({**SMALL, **extra})


def run(out, **options):
    options = {"seeds": 2, "chunk_steps": 100, "checkpoint_every": 0, **options}
    return launch.train(small(), "paper", out=out, **options)


def weights(folder) -> dict[str, np.ndarray]:
    return safetensors.numpy.load_file(folder / "agent.safetensors")


def rows(path) -> list[list[str]]:
    with path.open() as handle:
        table = list(csv.reader(handle))
    wall = table[0].index("wall_time")
    return [row[:wall] + row[wall + 1 :] for row in table]  # without wall_time


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "x"
    return run(out, tensorboard=True), out


def test_run_folder_layout(finished):
    result, out = finished
    assert (out / "run.json").exists()
    current = checkpoint_folder(out)
    assert current.parent == out / "checkpoint"
    assert {p.name for p in (out / "checkpoint").iterdir()} == {"current", current.name}
    assert {p.name for p in current.iterdir()} == {"state.json", "state.safetensors"}
    for seed in (0, 1):
        folder = out / f"seed-{seed}"
        for kind in ("last", "best"):
            assert sorted(p.name for p in (folder / kind).iterdir()) == [
                "agent.json",
                "agent.safetensors",
            ]
        assert list((folder / "tensorboard").glob("events.out.tfevents.*"))
    assert [agent.stop_reason for agent in result.agents] == ["step limit", "step limit"]
    assert [agent.total_steps for agent in result.agents] == [400, 400]


def test_tensorboard_has_the_scalars_of_stable_baselines3(finished):
    result, out = finished
    window = small().training.score_averaging_window_length
    for seed in (0, 1):
        with (out / f"seed-{seed}" / "progress.csv").open() as handle:
            table = list(csv.DictReader(handle))
        scalars = event_scalars(out / f"seed-{seed}" / "tensorboard")
        lengths = [int(row["episode_steps"]) for row in table]
        expected = [np.mean(lengths[max(0, i + 1 - window) : i + 1]) for i in range(len(table))]
        assert [step for step, _ in scalars["rollout/ep_len_mean"]] == [
            int(row["total_steps"]) for row in table
        ]
        np.testing.assert_allclose([v for _, v in scalars["rollout/ep_len_mean"]], expected)
        np.testing.assert_allclose(
            [v for _, v in scalars["rollout/ep_rew_mean"]],
            [float(row["average_return"]) for row in table],
            rtol=1e-5,
        )
        fps = scalars["time/fps"]
        assert fps and all(value > 0 for _, value in fps) and fps[-1][0] == 400


def test_progress_csv_has_a_row_per_episode(finished):
    result, out = finished
    table = rows(out / "seed-0" / "progress.csv")
    assert tuple(table[0]) == tuple(c for c in PROGRESS_COLUMNS if c != "wall_time")
    body = table[1:]
    assert len(body) == result.agents[0].episodes
    assert [int(row[0]) for row in body] == list(range(1, len(body) + 1))
    assert all(row[6] in ("collision", "exit", "truncated") for row in body)
    steps = [int(row[1]) for row in body]
    assert steps == sorted(steps) and steps[-1] <= 400
    assert sum(int(row[2]) for row in body) == steps[-1]


def test_saved_agents_load_with_their_metadata(finished):
    result, out = finished
    agent = lyapunav.load_agent(out / "seed-1" / "last")
    meta = agent.metadata
    assert meta["seed"] == 1 and meta["kind"] == "last"
    assert meta["steps"] == 400 and meta["episodes"] == result.agents[1].episodes
    assert meta["preset"]["name"] == "tuned"
    assert meta["preset"]["agent"]["mini_batch_size"] == 16
    assert meta["networks"]["input_scaling"]["observation_scale"][0] == 7.0
    assert "final_average_return" in meta and "versions" in meta
    assert agent.scenario.name == "paper"
    assert agent.act(np.zeros((3, 4), np.float32)).shape == (3,)
    best = lyapunav.load_agent(out / "seed-1" / "best")
    assert best.metadata["kind"] == "best"


def test_run_json_holds_the_resolved_configuration(finished):
    _, out = finished
    config = json.loads((out / "run.json").read_text())
    assert config["seeds"] == [0, 1] and config["chunk_steps"] == 100
    assert config["preset"]["training"]["max_total_steps"] == 400
    assert config["scenario"]["name"] == "paper"


def test_interrupt_then_resume_ends_with_the_same_weights(tmp_path, finished):
    _, reference = finished
    out = tmp_path / "interrupted"
    chunks = []

    def interrupt_after_two_chunks(report):
        chunks.append(report)
        if len(chunks) == 3:  # the first report comes before any chunk
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(TrainingInterrupted):
        run(out, tensorboard=False, progress=interrupt_after_two_chunks)
    state = json.loads((checkpoint_folder(out) / "state.json").read_text())
    assert state["chunks"] == 2 and state["total_steps"] == [200, 200]
    assert lyapunav.load_agent(out / "seed-0" / "last").metadata["steps"] == 200
    result = launch.resume(out, tensorboard=False)
    assert [agent.total_steps for agent in result.agents] == [400, 400]
    for seed in (0, 1):
        for kind in ("last", "best"):
            ours = weights(out / f"seed-{seed}" / kind)
            theirs = weights(reference / f"seed-{seed}" / kind)
            assert ours.keys() == theirs.keys()
            assert all(np.array_equal(ours[name], theirs[name]) for name in ours)
        assert rows(out / f"seed-{seed}" / "progress.csv") == rows(
            reference / f"seed-{seed}" / "progress.csv"
        )


def test_resume_with_a_higher_step_limit_continues(tmp_path):
    out = tmp_path / "short"
    launch.train(
        small(**{"training.max_total_steps": 200}),
        "paper",
        out=out,
        seeds=2,
        chunk_steps=100,
        tensorboard=False,
    )
    result = launch.resume(out, overrides={"training.max_total_steps": 300}, tensorboard=False)
    assert [agent.total_steps for agent in result.agents] == [300, 300]
    config = json.loads((out / "run.json").read_text())
    assert config["preset"]["training"]["max_total_steps"] == 300


def test_resume_refuses_to_change_the_algorithm(finished):
    _, out = finished
    with pytest.raises(PresetError, match="actor.learn_rate.*cannot change"):
        launch.resume(out, overrides={"actor.learn_rate": 0.5})


def test_resume_of_a_damaged_checkpoint(tmp_path, finished):
    import shutil

    _, reference = finished
    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    folder = checkpoint_folder(out)
    tensors = folder / "state.safetensors"
    tensors.write_bytes(tensors.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="state.safetensors.*sha256"):
        launch.resume(out)
    (folder / "state.json").unlink()
    with pytest.raises(CheckpointError, match="state.json.*missing"):
        launch.resume(out)
    (out / "checkpoint" / "current").write_text("../elsewhere\n")
    with pytest.raises(CheckpointError, match="current: names no checkpoint folder"):
        launch.resume(out)
    with pytest.raises(CheckpointError, match="run.json.*missing"):
        launch.resume(tmp_path / "nowhere")


def test_a_non_empty_out_folder_is_refused_before_anything_is_written(tmp_path):
    out = tmp_path / "used"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(PresetError, match="not empty"):
        run(out)
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"seeds": 0}, "--seeds"),
        ({"chunk_steps": 0}, "--chunk-steps"),
        ({"checkpoint_every": -1}, "--checkpoint-every"),
    ],
)
def test_bad_options(tmp_path, options, message):
    with pytest.raises(PresetError, match=message):
        run(tmp_path / "bad", **options)
    assert not (tmp_path / "bad").exists()


def test_training_with_the_papers_learn_rate_warns(tmp_path):
    from lyapunav.training.presets import PresetWarning

    used = tmp_path / "used"
    used.mkdir()
    (used / "notes.txt").write_text("mine")
    with pytest.warns(PresetWarning, match="printed in the paper"), pytest.raises(PresetError):
        launch.train("paper", "paper", out=used)


# -- faults: crashes, legacy layout, damaged logs, runs stopped before their first checkpoint --


class Crash(BaseException):
    """The process dies: this and every later file operation fail, cleanups included."""


class CrashAt:
    """Counts the file operations of a write and crashes at the ``k``-th (a torn write: the
    file gets half of its data first); ``k = 0``: no crash, just count."""

    OPERATIONS = ("replace", "fsync", "mkdir", "rmdir", "unlink", "chmod")

    def __init__(self, monkeypatch, k: int):
        self.k, self.count, self.crashed = k, 0, False
        for name in self.OPERATIONS:
            monkeypatch.setattr(os, name, self._wrap(getattr(os, name)))
        for name in ("write_bytes", "write_text"):
            monkeypatch.setattr(Path, name, self._wrap_write(getattr(Path, name)))

    def _tick(self) -> bool:
        self.count += 1
        self.crashed = self.crashed or self.count == self.k
        return self.crashed

    def _wrap(self, operation):
        def wrapped(*args, **kwargs):
            if self._tick():
                raise Crash
            return operation(*args, **kwargs)

        return wrapped

    def _wrap_write(self, write):
        def wrapped(path, data, *args, **kwargs):
            if self._tick():
                write(path, data[: len(data) // 2], *args, **kwargs)
                raise Crash
            return write(path, data, *args, **kwargs)

        return wrapped


def loaded_chunks(out) -> int:
    """The chunks of the checkpoint a resume would load (checksum and shapes verified)."""
    run = launch.open_run(out, None)
    run.load_checkpoint()
    return run.chunks


def copy_run(source, target, *names):
    import shutil

    target.mkdir()
    for name in names:
        copy = shutil.copytree if (source / name).is_dir() else shutil.copy2
        copy(source / name, target / name)
    return target


def test_a_crash_at_any_instant_of_a_checkpoint_write_leaves_a_whole_checkpoint(
    tmp_path, finished, monkeypatch
):
    _, reference = finished
    before = loaded_chunks(reference)
    outcomes = set()
    for k in range(1, 100):
        out = copy_run(reference, tmp_path / f"crash-{k}", "run.json", "checkpoint")
        run = launch.open_run(out, None)
        run.load_checkpoint()
        run.chunks = before + 1  # marks the new checkpoint
        with monkeypatch.context() as patch:
            crash = CrashAt(patch, k)
            with contextlib.suppress(Crash):
                run.save_checkpoint()
        assert loaded_chunks(out) in (before, before + 1), f"crash at operation {k}"
        outcomes.add(loaded_chunks(out))
        run.save_checkpoint()  # the next checkpoint after the crash clears what it left
        assert loaded_chunks(out) == before + 1
        assert len(list((out / "checkpoint").iterdir())) == 2  # the pointer and one folder
        if not crash.crashed:  # k is past the last operation: every instant was tried
            break
    assert k > 10 and outcomes == {before, before + 1}
    assert launch.resume(out, tensorboard=False).agents[0].total_steps == 400


def test_a_checkpoint_of_the_one_folder_layout_resumes(tmp_path, finished):
    _, reference = finished
    out = copy_run(reference, tmp_path / "old", "run.json", "checkpoint", "seed-0", "seed-1")
    folder = checkpoint_folder(out)
    for name in ("state.json", "state.safetensors"):
        (folder / name).rename(out / "checkpoint" / name)
    folder.rmdir()
    (out / "checkpoint" / "current").unlink()
    assert checkpoint_folder(out) == out / "checkpoint"
    assert launch.resume(out, tensorboard=False).agents[1].total_steps == 400
    assert checkpoint_folder(out) != out / "checkpoint"  # the new layout, the old gone
    assert len(list((out / "checkpoint").iterdir())) == 2


@pytest.mark.parametrize(
    "damage",
    ["\r\n", "garbage\r\n", "3,120,60,-1.5\r\n", "x,1,2,3,4,5,6,7,8,9,10,11,12,13,14,15\r\n"],
    ids=["blank", "garbage", "cut-short", "not-a-number"],
)
def test_resume_repairs_a_damaged_progress_csv(tmp_path, finished, damage):
    _, reference = finished
    out = copy_run(reference, tmp_path / "damaged", "run.json", "checkpoint", "seed-0", "seed-1")
    path = out / "seed-0" / "progress.csv"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join([*lines[:3], damage, *lines[3:]]))
    with pytest.warns(RunWarning, match=r"progress.csv: repaired: dropped line 4 "):
        launch.resume(out, tensorboard=False)
    assert rows(path) == rows(reference / "seed-0" / "progress.csv")


def test_resume_of_a_run_stopped_before_its_first_checkpoint_starts_it_afresh(tmp_path, finished):
    _, reference = finished
    out = copy_run(reference, tmp_path / "early", "run.json", "seed-0", "seed-1")
    with pytest.warns(RunWarning, match="before its first checkpoint.*starts afresh"):
        result = launch.resume(out, tensorboard=False)
    assert [agent.total_steps for agent in result.agents] == [400, 400]
    for seed in (0, 1):
        ours, theirs = (
            weights(out / f"seed-{seed}" / "last"),
            weights(reference / f"seed-{seed}" / "last"),
        )
        assert all(np.array_equal(ours[name], theirs[name]) for name in ours)
        assert rows(out / f"seed-{seed}" / "progress.csv") == rows(
            reference / f"seed-{seed}" / "progress.csv"
        )


def test_train_into_a_run_whose_setup_was_cut_short_starts_it_afresh(tmp_path, finished):
    _, reference = finished
    out = copy_run(reference, tmp_path / "setup", "checkpoint")  # killed before run.json
    with pytest.raises(CheckpointError, match="run.json: missing.*train into it again"):
        launch.resume(out)
    with pytest.warns(RunWarning, match="starts afresh"):
        result = run(out, tensorboard=False, checkpoint_every=1)
    assert [agent.total_steps for agent in result.agents] == [400, 400]
    assert (out / "run.json").exists() and len(list((out / "checkpoint").iterdir())) == 2
    with pytest.raises(PresetError, match="holds a training run; continue it with --resume"):
        run(out)


def test_a_population_beyond_the_memory_is_refused_with_the_estimate():
    preset = Preset.resolve("tuned")  # 1,000,000 transitions of 11 float32 per agent
    launch.check_memory(10, preset, memory=2**31)  # 0.4 GiB of buffers, 1.2 GiB held
    with pytest.raises(PresetError, match=r"--seeds: 20 agents .* about 2\.5 GiB \(0\.8 GiB"):
        launch.check_memory(20, preset, memory=2**31)


# -- seeds of one run that differ in their member settings (run.json members) ----------------

ANCHORED = {"agent.anchor_weight": 5.0, "agent.noise.episode_start": "stationary"}


def continued(out, agent_dir, **options):
    """Seeds 0 and 1 continue an agent in one run, seed 1 within a trust region of its own."""
    options = {"seeds": 2, "chunk_steps": 100, "checkpoint_every": 0, **options}
    return launch.train_from(agent_dir, out=out, members={1: ANCHORED}, **options)


def test_seeds_of_one_run_train_with_their_own_member_settings(tmp_path, finished):
    _, reference = finished
    start = reference / "seed-0" / "last"
    whole = continued(tmp_path / "whole", start, tensorboard=False)
    config = json.loads((whole.run_dir / "run.json").read_text())
    assert config["members"] == {"1": ANCHORED}
    assert config["preset"]["agent"]["anchor_weight"] == 0.0
    presets = [whole.load(seed).metadata["preset"]["agent"] for seed in (0, 1)]
    assert [preset["anchor_weight"] for preset in presets] == [0.0, 5.0]
    assert [preset["noise"]["episode_start"] for preset in presets] == ["mean", "stationary"]
    # interrupted after two chunks and resumed: the same weights as the whole run
    out, chunks = tmp_path / "interrupted", []

    def interrupt_after_two_chunks(report):
        chunks.append(report)
        if len(chunks) == 3:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(TrainingInterrupted):
        continued(out, start, tensorboard=False, progress=interrupt_after_two_chunks)
    launch.resume(out, tensorboard=False)
    for seed in (0, 1):
        ours, theirs = weights(out / f"seed-{seed}" / "last"), weights(whole.agent_dir(seed))
        assert all(np.array_equal(ours[name], theirs[name]) for name in ours)


@pytest.mark.parametrize(
    ("members", "message"),
    [
        (
            {1: {"agent.discount_factor": 0.9}},
            "only agent.anchor_weight, agent.noise.episode_start",
        ),
        ({7: ANCHORED}, "seed 7 is not one of the run's seeds"),
        ({1: {"agent.noise.episode_start": "never"}}, "episode_start"),
    ],
)
def test_member_settings_other_than_the_data_fields_are_refused(
    tmp_path, finished, members, message
):
    _, reference = finished
    with pytest.raises(PresetError, match=message) as error:
        launch.train_from(
            reference / "seed-0" / "last", out=tmp_path / "x", seeds=2, members=members
        )
    assert "\n" not in str(error.value) and not (tmp_path / "x").exists()


def test_a_checkpoint_without_member_settings_resumes_with_the_run_json_ones(tmp_path, finished):
    """Checkpoints of earlier versions hold no member tensors: the run sets them from run.json."""
    import hashlib

    _, reference = finished
    out = copy_run(reference, tmp_path / "old", "run.json", "checkpoint", "seed-0", "seed-1")
    folder = checkpoint_folder(out)
    tensors = safetensors.numpy.load_file(folder / "state.safetensors")
    assert {name for name in tensors if name.startswith("member/")} == {
        "member/anchor_weight", "member/stationary_noise_start"}  # fmt: skip
    data = safetensors.numpy.save(
        {name: array for name, array in tensors.items() if not name.startswith("member/")}
    )
    (folder / "state.safetensors").write_bytes(data)
    document = json.loads((folder / "state.json").read_text())
    document["tensors"]["sha256"] = hashlib.sha256(data).hexdigest()
    (folder / "state.json").write_text(json.dumps(document))
    result = launch.resume(out, overrides={"training.max_total_steps": 500}, tensorboard=False)
    assert [agent.total_steps for agent in result.agents] == [500, 500]


def chunk_logs(lengths: list[int], episodes_before: int = 0) -> dict[str, np.ndarray]:
    """The host logs of a chunk of one agent whose episodes have these lengths."""
    steps = sum(lengths)
    ends = np.cumsum(lengths) - 1
    done = np.zeros((steps, 1), bool)
    done[ends, 0] = True
    episode_steps = np.zeros((steps, 1), np.int32)
    episode_steps[ends, 0] = lengths
    zeros = np.zeros((steps, 1), np.float32)
    return {
        "active": np.ones((steps, 1), bool),
        "episode_done": done,
        "episodes": episodes_before + np.cumsum(done, axis=0),
        "episode_steps": episode_steps,
        "episode_return": zeros,
        "average_return": zeros,
        "sigma": zeros,
        "outcome": np.zeros((steps, 1), np.int32),
        "reached_goal": np.zeros((steps, 1), bool),
        "learned": np.zeros((steps, 1), bool),
    }


def test_ep_len_mean_is_over_the_window_and_goes_on_after_a_resume(tmp_path):
    logs = ProgressLogs(tmp_path, [0], tensorboard=True, window=3)
    logs.open()
    logs.write(chunk_logs([10, 20, 30, 40]), np.array([0]), 1.0)
    logs.close()
    time.sleep(1.1)  # the event file's name has the second it was opened in
    resumed = ProgressLogs(tmp_path, [0], True, resume_steps=[100], episodes=[4], window=3)
    resumed.open()
    resumed.write(chunk_logs([50], episodes_before=4), np.array([100]), 2.0)
    resumed.close()
    scalars = dict(event_scalars(tmp_path / "seed-0" / "tensorboard")["rollout/ep_len_mean"])
    assert scalars == {10: 10, 30: 15, 60: 20, 100: 30, 150: 40}  # (30 + 40 + 50) / 3 at 150
