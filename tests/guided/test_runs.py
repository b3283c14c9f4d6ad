"""Training runs as the package offers them (lyapunav.guided.runs): the README's names, the
tracking's columns and settings in the run folder, and a resume that rebuilds the tracking."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest
import safetensors.numpy

import lyapunav
import lyapunav.training
from helpers import SMALL_RUN
from lyapunav.guided import runs
from lyapunav.guided.tracking import TrackingSpec, best_stable
from lyapunav.training.logs import RunWarning
from lyapunav.training.presets import Preset

#: Snapshots every 2 episodes on a coarse grid, so that the few episodes of a small run track some.
TRACKING = TrackingSpec(every=2, grid_step=1.0, horizon=40)


def rows(path) -> list[list[str]]:
    with path.open(newline="") as handle:
        table = list(csv.reader(handle))
    wall = table[0].index("wall_time")
    return [row[:wall] + row[wall + 1 :] for row in table]


def same_weights(one, other) -> bool:
    ours = safetensors.numpy.load_file(one / "agent.safetensors")
    theirs = safetensors.numpy.load_file(other / "agent.safetensors")
    return ours.keys() == theirs.keys() and all(np.array_equal(ours[k], theirs[k]) for k in ours)


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "tracked"
    preset = Preset.shipped("tuned").with_overrides(SMALL_RUN)
    options = {"seeds": 2, "chunk_steps": 100, "checkpoint_every": 0, "tensorboard": False}
    return runs.train(preset, "paper", out=out, tracking=TRACKING, **options), out


def test_the_readme_names_are_these_forms():
    assert lyapunav.train is runs.train
    assert lyapunav.training.train_from is runs.train_from
    assert lyapunav.training.resume is runs.resume


def test_a_run_holds_the_tracking(tracked):
    result, out = tracked
    assert json.loads((out / "run.json").read_text())["tracking"] == TRACKING.to_dict()
    for status in result.agents:
        folder = out / f"seed-{status.seed}"
        with (folder / "progress.csv").open(newline="") as handle:
            assert tuple(next(csv.reader(handle))) == runs.PROGRESS_COLUMNS
        assert best_stable(status) is not None
        assert {kind: (folder / kind).is_dir() for kind in runs.AGENT_KINDS} == dict.fromkeys(
            runs.AGENT_KINDS, True
        )


def test_resume_of_a_run_stopped_before_its_first_checkpoint_tracks_it_again(tmp_path, tracked):
    _, reference = tracked
    out = tmp_path / "early"
    out.mkdir()
    for name in ("run.json", "seed-0", "seed-1"):
        copy = shutil.copytree if (reference / name).is_dir() else shutil.copy2
        copy(reference / name, out / name)
    with pytest.warns(RunWarning, match="before its first checkpoint.*starts afresh"):
        result = runs.resume(out, tensorboard=False)
    assert [status.total_steps for status in result.agents] == [400, 400]
    assert json.loads((out / "run.json").read_text())["tracking"] == TRACKING.to_dict()
    for seed in (0, 1):
        for kind in runs.AGENT_KINDS:
            assert same_weights(out / f"seed-{seed}" / kind, reference / f"seed-{seed}" / kind)
        assert rows(out / f"seed-{seed}" / "progress.csv") == rows(
            reference / f"seed-{seed}" / "progress.csv"
        )
