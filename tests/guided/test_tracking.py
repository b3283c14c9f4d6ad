"""Stability tracking during training (lyapunav.guided.tracking), the best-stable agent, and
continuing an agent with focused starts (runs.train_from, ``lyapunav train --from --focus``)."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from helpers import (
    CHUNK,
    SEEDS,
    SMALL,
    TRACKING,
    BrokenInBand,
    analysis_of,
    event_scalars,
    preset,
    same_weights,
    small_data,
    undertrained,
)
from lyapunav import Scenario, load_agent, load_analysis
from lyapunav.analysis.rows import NAVIGATION_THRESHOLD
from lyapunav.cli import main
from lyapunav.errors import PresetError
from lyapunav.guided import runs
from lyapunav.guided.focus import capacity_for, focus_mask
from lyapunav.guided.tracking import (
    COLUMNS,
    StabilityMetrics,
    TrackingSpec,
    best_stable,
    better,
    required_navigating,
)
from lyapunav.training.checkpoints import checkpoint_folder
from lyapunav.training.run import TrainingInterrupted

#: The module's fixtures are expensive: its tests run on one worker (conftest.py).
pytestmark = pytest.mark.shared_setup(cost=40, group="undertrained")


def table(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def without_wall_time(path: Path) -> list[list[str]]:
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    wall = rows[0].index("wall_time")
    return [row[:wall] + row[wall + 1 :] for row in rows]


def tracked_rows(path: Path) -> list[dict[str, str]]:
    return [row for row in table(path) if row["violating_share"] != ""]


def assert_row_matches(row: dict[str, str], metrics: StabilityMetrics) -> None:
    """The logged cells of a tracked row are the metrics of an analysis (6 significant digits)."""
    values = metrics.values()
    for name in ("violating_share", "goal_share", "exit_share", "collision_share"):
        assert row[name] == f"{values[name]:.6g}", name
    assert float(row["worst_delta_l"]) == pytest.approx(values["worst_delta_l"], rel=1e-5)


# -- tracking in a run from scratch ---------------------------------------------------------


#: Seeds whose best-stable snapshot is not simply the last one (measured: seed 2 has two snapshots
#: with the fewest violating starts, the earlier with more goal-or-exit starts; seed 12 is best
#: at its second snapshot of four).
TRACKED_SEEDS = [2, 12]


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    out = tmp_path_factory.mktemp("tracked") / "run"
    result = runs.train(
        preset(4000),
        SMALL,
        out=out,
        seeds=TRACKED_SEEDS,
        chunk_steps=CHUNK,
        checkpoint_every=0,
        tracking=TRACKING,
        tensorboard=True,
    )
    return result, out


def test_progress_csv_has_the_tracking_columns(tracked):
    result, out = tracked
    for status in result.agents:
        rows = table(out / f"seed-{status.seed}" / "progress.csv")
        assert tuple(rows[0].keys()) == runs.PROGRESS_COLUMNS
        assert runs.PROGRESS_COLUMNS[-len(COLUMNS) :] == COLUMNS
        assert [int(row["episode"]) for row in rows] == list(range(1, status.episodes + 1))
        tracked = [row for row in rows if row["violating_share"] != ""]
        # one snapshot per chunk at most; the first at the end of episode `every`
        assert 3 <= len(tracked) <= 4
        assert int(tracked[0]["episode"]) == TRACKING.every
        episodes = [int(row["episode"]) for row in tracked]
        assert all(b - a >= TRACKING.every for a, b in zip(episodes, episodes[1:], strict=False))
        for row in rows:
            cells = [row[name] for name in COLUMNS]
            assert all(cells) if row in tracked else not any(cells)
        for row in tracked:
            shares = [float(row[name]) for name in COLUMNS if name != "worst_delta_l"]
            assert all(0.0 <= share <= 1.0 for share in shares)
            assert sum(shares[1:]) <= 1.0 + 1e-5  # goal, exit, collision of the feasible starts


def test_best_stable_agent_matches_a_separate_analysis(tracked):
    result, out = tracked
    for status in result.agents:
        folder = out / f"seed-{status.seed}" / "best-stable"
        agent = load_agent(folder)
        stability = agent.metadata["stability"]
        assert agent.metadata["kind"] == "best-stable"
        # the counters of the snapshot, not of the end of training
        assert agent.metadata["episodes"] == stability["episode"] <= status.episodes
        assert agent.metadata["steps"] == stability["total_steps"] <= status.total_steps
        assert {key: stability[key] for key in ("every", "grid_step", "horizon")} == {
            "every": 5,
            "grid_step": 0.5,
            "horizon": 60,
        }
        separate = StabilityMetrics.of(analysis_of(folder), 0, 0)
        for name in ("counted", "violating", "feasible", "goal", "exit", "collision"):
            assert stability[name] == getattr(separate, name), name
        assert stability["worst_delta_l"] == pytest.approx(separate.worst_delta_l, rel=1e-6)
        assert stability["violating_share"] == separate.violating_share
        (row,) = [
            row
            for row in table(out / f"seed-{status.seed}" / "progress.csv")
            if int(row["episode"]) == stability["episode"]
        ]
        assert int(row["total_steps"]) == stability["total_steps"]
        assert_row_matches(row, separate)
        assert (
            best_stable(status) is not None and best_stable(status).episode == stability["episode"]
        )


def test_best_stable_is_the_tracked_row_first_in_the_best_stable_order(tracked):
    result, out = tracked
    for status in result.agents:
        folder = out / f"seed-{status.seed}"
        stability = load_agent(folder / "best-stable").metadata["stability"]
        counted, feasible = stability["counted"], stability["feasible"]  # the same grid each time
        ranked = []
        for row in tracked_rows(folder / "progress.csv"):
            violating = float(row["violating_share"]) * counted
            navigating = (float(row["goal_share"]) + float(row["exit_share"])) * feasible
            assert abs(violating - round(violating)) < 1e-3
            assert abs(navigating - round(navigating)) < 1e-3
            # meeting the objectives, then fewest violating, most goal-or-exit, the earliest
            meets = round(navigating) / feasible >= NAVIGATION_THRESHOLD
            ranked.append((not meets, round(violating), -round(navigating), int(row["episode"])))
        assert min(ranked)[3] == stability["episode"]
        assert min(ranked)[1] == stability["violating"]
        assert -min(ranked)[2] == stability["navigating"]


def test_the_best_stable_order():
    """Meeting the navigation objectives first, then fewer violating starts, then more
    goal-or-exit starts; a full tie keeps the earlier."""
    violating = np.array([3, 6, 5, 5, 5])
    navigating = np.array([0, 99, 9, 10, 11])
    # no snapshot meets the objectives (100 needed) or all of them do (none needed)
    for required in (100, 0):
        expected = [True, False, False, False, True]
        assert better(violating, navigating, 5, 10, required).tolist() == expected
    # 50 needed: the best so far (10) does not meet them, the one with 99 does, despite 6
    assert better(violating, navigating, 5, 10, 50).tolist() == [True, True, False, False, True]
    # the best so far meets them: nothing that does not can replace it, even with 0 violating
    # (and among those that do, fewer violating wins)
    assert better(np.array([0, 3, 5]), np.array([40, 50, 60]), 4, 50, 50).tolist() == [
        False,
        True,
        False,
    ]


@pytest.mark.parametrize("feasible", [1, 7, 9, 10, 11, 19, 20, 97, 100, 154, 716, 16422])
def test_the_required_navigating_count_is_the_comparisons_share(feasible):
    required = required_navigating(feasible)
    assert required / feasible >= NAVIGATION_THRESHOLD > (required - 1) / feasible


def test_tensorboard_holds_the_stability_scalars(tracked):
    result, out = tracked
    for status in result.agents:
        folder = out / f"seed-{status.seed}"
        scalars = event_scalars(folder / "tensorboard")
        rows = tracked_rows(folder / "progress.csv")
        for name in COLUMNS:
            logged = scalars[f"stability/{name}"]
            assert [step for step, _ in logged] == [int(row["total_steps"]) for row in rows]
            expected = [float(row[name]) for row in rows]
            assert [value for _, value in logged] == pytest.approx(expected, rel=1e-5)


def test_tracking_off_fills_no_column_and_keeps_no_best_stable(tmp_path):
    out = tmp_path / "untracked"
    result = runs.train(
        preset(2000),
        SMALL,
        out=out,
        seeds=SEEDS,
        chunk_steps=CHUNK,
        checkpoint_every=0,
        tracking=TrackingSpec(every=0),
        tensorboard=False,
    )
    assert json.loads((out / "run.json").read_text())["tracking"]["every"] == 0
    for status in result.agents:
        assert best_stable(status) is None
        folder = out / f"seed-{status.seed}"
        rows = table(folder / "progress.csv")
        assert len(rows) == status.episodes > TRACKING.every
        assert not any(row[name] for row in rows for name in COLUMNS)
        assert not (folder / "best-stable").exists()
        assert (folder / "last" / "agent.json").exists()


def test_bad_tracking_options():
    for options, option in (
        ({"every": -1}, "--track-every"),
        ({"grid_step": 0.0}, "--track-grid-step"),
        ({"horizon": 0}, "--track-horizon"),
        ({"grid_step": float("nan")}, "--track-grid-step"),
        ({"grid_step": float("inf")}, "--track-grid-step"),
        ({"grid_step": "0.5"}, "--track-grid-step"),
        ({"horizon": 10**7}, "--track-horizon: must be at most 100,000"),
    ):
        with pytest.raises(PresetError, match=option):
            TrackingSpec(**options)


def test_a_snapshot_whose_actor_returns_nan_is_skipped_with_a_warning(paper):
    """A diverged snapshot has no outcome to count: no metrics, a warning, training goes on."""
    from lyapunav.guided.tracking import _snapshot_analysis

    spec = TrackingSpec(5, 1.0, 40)
    with pytest.warns(RuntimeWarning, match="skipped the snapshot of episode 7: .*non-finite"):
        assert _snapshot_analysis(BrokenInBand(paper, float("nan")), paper, spec, 7) is None
    healthy = _snapshot_analysis(BrokenInBand(paper, 0.0), paper, spec, 7)
    assert healthy is not None and healthy.statistics["counted"] > 0


# -- continuing an agent, with focused starts -----------------------------------------------


def continue_focused(agent: Path, focus: Path, out: Path, steps: int = 2000, **options):
    return runs.train_from(
        agent,
        out=out,
        focus=focus,
        focus_share=0.5,
        overrides={"training.max_total_steps": steps},
        seeds=SEEDS,
        chunk_steps=CHUNK,
        checkpoint_every=0,
        tracking=TRACKING,
        **{"tensorboard": False, **options},
    )


@pytest.fixture(scope="module")
def start(tmp_path_factory):
    return undertrained(tmp_path_factory)


@pytest.fixture(scope="module")
def continued(start, tmp_path_factory):
    agent, focus = start
    out = tmp_path_factory.mktemp("continued") / "run"
    return continue_focused(agent, focus, out), out


def test_continued_run_logs_the_start_agent_at_episode_0(start, continued):
    agent, focus = start
    result, out = continued
    expected = StabilityMetrics.of(load_analysis(focus), 0, 0)
    for status in result.agents:
        rows = table(out / f"seed-{status.seed}" / "progress.csv")
        first = rows[0]
        assert (first["episode"], first["total_steps"], first["outcome"]) == ("0", "0", "")
        assert_row_matches(first, expected)
        assert [int(row["episode"]) for row in rows] == list(range(status.episodes + 1))
        # best-stable is never worse than the agent the run continued
        assert best_stable(status) is not None
        assert best_stable(status).violating <= expected.violating


def test_continued_run_records_its_origin(start, continued):
    agent, focus = start
    result, out = continued
    config = json.loads((out / "run.json").read_text())
    start_agent = load_agent(agent)
    assert config["initial_agent"]["path"] == str(start_agent.path)
    assert config["initial_agent"]["sha256"] == start_agent.metadata["weights"]["sha256"]
    assert config["initial_agent"]["steps"] == start_agent.metadata["steps"] == 1000
    assert config["initial_agent"]["seed"] == 0
    count = int(focus_mask(load_analysis(focus)).sum())
    assert count > 0
    assert config["focus"] == {
        "analysis": str(focus),
        "share": 0.5,
        "requested_share": 0.5,
        "starts": count,
        "extra_starts": 0,
        "capacity": capacity_for(count),
        "grid_step": 0.5,
    }
    assert config["preset"]["training"]["max_total_steps"] == 2000
    assert config["scenario"] == SMALL.to_dict()
    last = load_agent(out / "seed-1" / "last").metadata
    assert last["initial_agent"] == config["initial_agent"] and last["focus"] == config["focus"]
    assert [status.total_steps for status in result.agents] == [2000, 2000]


def test_a_continued_run_starts_from_the_agents_weights(start, tmp_path):
    agent, focus = start
    # 16 steps: fewer transitions than a mini-batch (32), so no gradient step is ever taken
    result = continue_focused(agent, focus, tmp_path / "run", steps=16)
    for status in result.agents:
        folder = tmp_path / "run" / f"seed-{status.seed}"
        assert load_agent(folder / "last").metadata["gradient_steps"] == 0
        assert same_weights(folder / "last", agent)
        assert same_weights(folder / "best-stable", agent)  # the snapshot at episode 0
        assert load_agent(folder / "best-stable").metadata["stability"]["episode"] == 0


def test_a_focus_on_another_scenario_is_refused(start, tmp_path):
    agent, focus = start
    data = small_data()
    data["name"], data["target"] = "moved", {"x": 4.0, "y": 5.0, "theta": 0.0}
    other = dataclasses.replace(load_analysis(focus), scenario=Scenario.from_dict(data))
    with pytest.raises(PresetError, match="scenario 'moved'.*not the agent's scenario 'small'"):
        continue_focused(agent, other, tmp_path / "refused")
    with pytest.raises(PresetError, match="--focus-share"):
        runs.train_from(agent, out=tmp_path / "refused", focus=focus, focus_share=1.5)
    assert not (tmp_path / "refused").exists()


def test_an_interrupted_focused_run_resumes_to_the_same_result(start, continued, tmp_path):
    agent, focus = start
    _, reference = continued
    out = tmp_path / "interrupted"
    reports = []

    def interrupt_after_the_first_chunk(report):
        reports.append(report)
        if len(reports) == 2:  # the first report comes before any chunk
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(TrainingInterrupted):
        continue_focused(agent, focus, out, progress=interrupt_after_the_first_chunk)
    state = json.loads((checkpoint_folder(out) / "state.json").read_text())
    assert state["total_steps"] == [CHUNK, CHUNK]
    result = runs.resume(out, tensorboard=False)
    assert [status.total_steps for status in result.agents] == [2000, 2000]
    config = json.loads((out / "run.json").read_text())
    assert config["focus"] == json.loads((reference / "run.json").read_text())["focus"]
    for seed in (0, 1):
        for kind in runs.AGENT_KINDS:
            assert same_weights(out / f"seed-{seed}" / kind, reference / f"seed-{seed}" / kind)
        assert without_wall_time(out / f"seed-{seed}" / "progress.csv") == without_wall_time(
            reference / f"seed-{seed}" / "progress.csv"
        )


# -- the command line -----------------------------------------------------------------------


@pytest.fixture
def _keep_xla_flags(monkeypatch):
    """The command sets XLA_FLAGS when unset; keep the test process's environment as it was."""
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lyapunav: error: ")
    return err[0]


@pytest.mark.usefixtures("_keep_xla_flags")
def test_cli_train_from_an_agent_with_focus(start, tmp_path, capsys):
    agent, focus = start
    out = tmp_path / "cli"
    status = main(
        ["train", "--from", str(agent), "--focus", str(focus), "--steps", "2000",
         "--seeds", "2", "--track-every", "5", "--track-horizon", "60", "--out", str(out),
         "--quiet", "--no-tensorboard"]
    )  # fmt: skip
    assert status == 0
    assert "best-stable" in capsys.readouterr().out
    config = json.loads((out / "run.json").read_text())
    assert config["focus"]["analysis"] == str(focus) and config["focus"]["share"] == 0.5
    assert config["initial_agent"]["path"] == str(load_agent(agent).path)
    assert config["preset"]["training"]["max_total_steps"] == 2000
    for seed in (0, 1):
        for kind in runs.AGENT_KINDS:
            assert (out / f"seed-{seed}" / kind / "agent.json").is_file()
        assert table(out / f"seed-{seed}" / "progress.csv")[0]["episode"] == "0"


@pytest.mark.usefixtures("_keep_xla_flags")
def test_cli_focus_needs_from(start, tmp_path, capsys):
    _, focus = start
    out = tmp_path / "never"
    assert main(["train", "--focus", str(focus), "--out", str(out), "--quiet"]) == 2
    line = one_line_error(capsys)
    assert "--focus" in line and "--from" in line
    assert not out.exists()


@pytest.mark.usefixtures("_keep_xla_flags")
def test_cli_bad_focus_share(start, tmp_path, capsys):
    agent, focus = start
    out = tmp_path / "never"
    args = ["train", "--from", str(agent), "--focus", str(focus), "--focus-share", "2"]
    assert main([*args, "--out", str(out), "--quiet"]) == 2
    assert "--focus-share" in one_line_error(capsys)
    assert not out.exists()
