"""Training runs: folder layout, logs, agents, checkpoints, Ctrl-C and resume equivalence."""

from __future__ import annotations

import csv
import json
import os
import signal

import numpy as np
import pytest
import safetensors.numpy

import lyapunav
from lyapunav import training
from lyapunav.errors import CheckpointError, PresetError
from lyapunav.presets import Preset

#: Shared by every test here (and test_train_cli.py), so that the trainer compiles once.
SMALL = {
    "agent.experience_buffer_length": 1000,
    "agent.mini_batch_size": 16,
    "training.max_steps_per_episode": 60,
    "training.max_total_steps": 400,
}


def small(**extra) -> Preset:
    return Preset.shipped("tuned").with_overrides({**SMALL, **extra})


def run(out, **options):
    options = {"seeds": 2, "chunk_steps": 100, "checkpoint_every": 0, **options}
    return training.train(small(), "paper", out=out, **options)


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
    assert {p.name for p in (out / "checkpoint").iterdir()} == {"state.json", "state.safetensors"}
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


def test_progress_csv_has_a_row_per_episode(finished):
    result, out = finished
    table = rows(out / "seed-0" / "progress.csv")
    assert tuple(table[0]) == tuple(c for c in training.PROGRESS_COLUMNS if c != "wall_time")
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

    with pytest.raises(training.TrainingInterrupted):
        run(out, tensorboard=False, progress=interrupt_after_two_chunks)
    state = json.loads((out / "checkpoint" / "state.json").read_text())
    assert state["chunks"] == 2 and state["total_steps"] == [200, 200]
    assert lyapunav.load_agent(out / "seed-0" / "last").metadata["steps"] == 200
    result = training.resume(out, tensorboard=False)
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
    training.train(
        small(**{"training.max_total_steps": 200}),
        "paper",
        out=out,
        seeds=2,
        chunk_steps=100,
        tensorboard=False,
    )
    result = training.resume(out, overrides={"training.max_total_steps": 300}, tensorboard=False)
    assert [agent.total_steps for agent in result.agents] == [300, 300]
    config = json.loads((out / "run.json").read_text())
    assert config["preset"]["training"]["max_total_steps"] == 300


def test_resume_refuses_to_change_the_algorithm(finished):
    _, out = finished
    with pytest.raises(PresetError, match="actor.learn_rate.*cannot change"):
        training.resume(out, overrides={"actor.learn_rate": 0.5})


def test_resume_of_a_damaged_checkpoint(tmp_path, finished):
    import shutil

    _, reference = finished
    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    tensors = out / "checkpoint" / "state.safetensors"
    tensors.write_bytes(tensors.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="state.safetensors.*sha256"):
        training.resume(out)
    (out / "checkpoint" / "state.json").unlink()
    with pytest.raises(CheckpointError, match="state.json.*missing"):
        training.resume(out)
    with pytest.raises(CheckpointError, match="run.json.*missing"):
        training.resume(tmp_path / "nowhere")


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
    from lyapunav.presets import PresetWarning

    used = tmp_path / "used"
    used.mkdir()
    (used / "notes.txt").write_text("mine")
    with pytest.warns(PresetWarning, match="printed in the paper"), pytest.raises(PresetError):
        training.train("paper", "paper", out=used)
