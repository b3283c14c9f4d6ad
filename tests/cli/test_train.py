"""``lyapunav train``: a small run, resume, warnings, and one-line errors with exit status 2."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import safetensors.numpy

import lyapunav
from helpers import SMALL_TRAINING
from lyapunav.cli import main
from lyapunav.cli.common import Display
from lyapunav.guided.runs import PROGRESS_COLUMNS
from lyapunav.training.checkpoints import checkpoint_folder

SMALL = SMALL_TRAINING


@pytest.fixture(autouse=True)
def _keep_xla_flags(monkeypatch):
    """The command sets XLA_FLAGS when unset; keep the test process's environment as it was."""
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))


def train(*args: str) -> int:
    return main(["train", *args])


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("lyapunav: error: ")
    return err[-1]


def test_train_then_resume(tmp_path, capsys):
    out = tmp_path / "x"
    status = train("--preset", "tuned", "--scenario", "paper", "--seeds", "2", "--steps", "200",
                   *SMALL, "--out", str(out), "--quiet", "--no-tensorboard")  # fmt: skip
    assert status == 0
    printed = capsys.readouterr().out
    assert "step limit" in printed and "seed-<k>/last" in printed
    for seed in (0, 1):
        agent = lyapunav.load_agent(out / f"seed-{seed}" / "last")
        assert agent.metadata["steps"] == 200 and agent.metadata["seed"] == seed
        assert (out / f"seed-{seed}" / "best" / "agent.json").exists()
        assert (out / f"seed-{seed}" / "progress.csv").exists()
    assert train("--resume", str(out), "--steps", "300", "--quiet", "--no-tensorboard") == 0
    assert lyapunav.load_agent(out / "seed-1" / "last").metadata["steps"] == 300
    config = json.loads((out / "run.json").read_text())
    assert config["preset"]["training"]["max_total_steps"] == 300


def test_progress_display_and_tensorboard(tmp_path, capsys):
    out = tmp_path / "shown"
    status = train("--seeds", "2", "--seed", "4", "--steps", "100", *SMALL, "--out", str(out))
    assert status == 0
    shown = capsys.readouterr().err
    assert "seed" in shown and "steps/s" in shown and "ETA" in shown and "sigma" in shown
    assert list((out / "seed-4" / "tensorboard").glob("events.out.tfevents.*"))


def test_paper_preset_warns_about_its_learn_rate(tmp_path, capsys):
    used = tmp_path / "used"
    used.mkdir()
    (used / "file").write_text("x")
    assert train("--preset", "paper", "--out", str(used)) == 2
    err = capsys.readouterr().err
    assert "warning: actor.learn_rate = 1 is the value printed in the paper" in err
    assert "already exists and is not empty" in err
    assert [p.name for p in used.iterdir()] == ["file"]


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--set", "actor.learn_rate=-1"], "--set: key 'actor.learn_rate'"),
        (["--set", "actor.lr=1"], "--set: key 'actor.lr': unknown key"),
        (["--set", "nonsense"], "expected KEY=VALUE"),
        (["--max-episodes", "0"], "--max-episodes: must be at least 1 (got 0)"),
        (["--max-steps-per-episode", "0"], "--max-steps-per-episode: must be at least 1"),
        (["--steps", "0"], "--steps: must be at least 1 (got 0)"),
        (["--steps", "-5"], "--steps: must be at least 1 (got -5)"),
        (["--seeds", "0"], "--seeds: must be at least 1"),
        (["--preset", "nowhere.toml"], "nowhere.toml: no such preset file"),
        (["--scenario", "nowhere.toml"], "nowhere.toml"),
        (["--chunk-steps", "0"], "--chunk-steps"),
        (["--seeds", "100000"], "--seeds: 100,000 agents with agent.experience_buffer_length"),
    ],
)
def test_bad_options_exit_2_with_one_line(tmp_path, capsys, args, fragment):
    out = tmp_path / "never"
    assert train(*args, "--out", str(out), "--quiet") == 2
    assert fragment in one_line_error(capsys)
    assert not out.exists()


def test_bad_preset_file(tmp_path, capsys):
    preset = tmp_path / "bad.toml"
    preset.write_text('name = "bad"\n[actor]\nlearn_rate = "fast"\n[critic]\nlearn_rate = 1e-3\n')
    assert train("--preset", str(preset), "--out", str(tmp_path / "never")) == 2
    line = one_line_error(capsys)
    assert str(preset) in line and "key 'actor.learn_rate'" in line


def test_resume_errors(tmp_path, capsys):
    assert train("--resume", str(tmp_path / "nowhere")) == 2
    assert "run.json: missing" in one_line_error(capsys)
    assert train("--resume", str(tmp_path), "--out", str(tmp_path / "y")) == 2
    assert "--out" in one_line_error(capsys)


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--preset", "wide"], "--preset: not with --resume"),
        (["--max-steps-per-episode", "10"], "--max-steps-per-episode: cannot change when resuming"),
        (["--stop-value", "10"], "--stop-value: cannot change when resuming"),
        (["--set", "actor.learn_rate=1e-3"], "--set: key 'actor.learn_rate': cannot change"),
        (["--steps", "0"], "--steps: must be at least 1"),
        (["--seeds", "1"], "--seeds: not with --resume"),
        (["--seed", "3"], "--seed: not with --resume"),
        (["--scenario", "paper"], "--scenario: not with --resume"),
        (["--chunk-steps", "100"], "--chunk-steps: not with --resume"),
        (["--checkpoint-every", "5"], "--checkpoint-every: not with --resume"),
        (["--track-grid-step", "0.5"], "--track-grid-step: not with --resume"),
    ],
)
def test_resume_errors_name_the_option_given(tmp_path, capsys, args, fragment):
    assert train("--resume", str(tmp_path / "nowhere"), *args) == 2
    assert fragment in one_line_error(capsys)


def test_help_lists_the_options(capsys):
    assert main(["train", "--help"]) == 0
    shown = capsys.readouterr().out
    for option in ("--preset", "--seeds", "--resume", "--set", "--stop-value", "--steps"):
        assert option in shown
    assert "'lyapunav[cuda]'" in " ".join(shown.split()).replace("│ ", "")  # not eaten as markup


def test_ctrl_c_writes_a_checkpoint_and_exits_130(tmp_path, capsys, monkeypatch):
    show, reports = Display.__call__, []

    def show_then_interrupt(self, report):
        show(self, report)
        reports.append(report)
        if len(reports) == 2:  # after the first chunk
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(Display, "__call__", show_then_interrupt)
    out = tmp_path / "stopped"
    assert train("--steps", "100000", *SMALL, "--out", str(out), "--quiet") == 130
    assert f"lyapunav train --resume {out}" in capsys.readouterr().err
    state = json.loads((checkpoint_folder(out) / "state.json").read_text())
    assert state["total_steps"] == [100]
    assert lyapunav.load_agent(out / "seed-0" / "last").metadata["steps"] == 100


def test_no_click_import_in_the_package():
    """click is not a dependency (typer vendors it): importing it would fail on a fresh install."""
    sources = Path(lyapunav.__file__).parent.rglob("*.py")
    assert not [path for path in sources if "import click" in path.read_text("utf-8")]


def start_training(out: Path, *args: str) -> subprocess.Popen:
    """``python -m lyapunav train`` on this package, until it is stopped (a large --steps)."""
    env = {**os.environ, "PYTHONPATH": str(Path(lyapunav.__file__).parents[1])}
    command = [sys.executable, "-m", "lyapunav", "train", "--steps", "100000", *SMALL]
    command += ["--out", str(out), "--quiet", "--no-tensorboard", *args]
    return subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def wait_for(process: subprocess.Popen, ready, timeout: float = 300.0) -> None:
    deadline = time.monotonic() + timeout
    while not ready():
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            raise AssertionError(f"training ended early: {process.communicate()[1].decode()}")
        time.sleep(0.2)


def progress_rows(out: Path) -> list[int]:
    path = out / "seed-0" / "progress.csv"
    lines = path.read_text().splitlines()[1:] if path.exists() else []
    cells = [line.split(",") for line in lines]  # a row being written is left out
    return [int(row[0]) for row in cells if len(row) == len(PROGRESS_COLUMNS)]


def checkpoint_steps(out: Path) -> int:
    state = json.loads((checkpoint_folder(out) / "state.json").read_text())
    return state["total_steps"][0]


def test_sigterm_checkpoints_exits_143_and_resume_finishes(tmp_path, capsys):
    out = tmp_path / "preempted"
    process = start_training(out, "--checkpoint-every", "0")
    wait_for(process, lambda: progress_rows(out))  # a chunk is done: the loop is running
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 143
    assert "interrupted (SIGTERM)" in err.decode()
    assert f"lyapunav train --resume {out}" in err.decode()
    steps = checkpoint_steps(out)
    assert steps >= 100 and steps % 100 == 0
    assert train("--resume", str(out), "--steps", str(steps + 100), "--quiet") == 0
    assert lyapunav.load_agent(out / "seed-0" / "last").metadata["steps"] == steps + 100
    episodes = progress_rows(out)
    assert episodes == list(range(1, len(episodes) + 1))


def test_kill_9_then_resume_gives_the_weights_of_an_uninterrupted_run(tmp_path, capsys):
    out, reference = tmp_path / "killed", tmp_path / "reference"
    process = start_training(out, "--checkpoint-every", "1")
    wait_for(process, lambda: len(progress_rows(out)) >= 3)
    process.kill()
    process.communicate(timeout=60)
    steps = checkpoint_steps(out) + 200
    assert train("--resume", str(out), "--steps", str(steps), "--quiet", "--no-tensorboard") == 0
    assert train("--steps", str(steps), *SMALL, "--checkpoint-every", "1", "--out",
                 str(reference), "--quiet", "--no-tensorboard") == 0  # fmt: skip
    for kind in ("last", "best"):
        ours = safetensors.numpy.load_file(out / "seed-0" / kind / "agent.safetensors")
        theirs = safetensors.numpy.load_file(reference / "seed-0" / kind / "agent.safetensors")
        assert all(np.array_equal(ours[name], theirs[name]) for name in theirs)


def test_improve_help_gives_the_tracking_default_it_uses(capsys):
    from lyapunav.guided.improve import TRACK_EVERY

    assert main(["improve", "--help"]) == 0
    shown = " ".join(capsys.readouterr().out.replace("│", " ").split())
    assert f"0: off; default {TRACK_EVERY}, with --headings K {TRACK_EVERY} K / 2" in shown
