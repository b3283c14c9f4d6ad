"""``lyapunav reproduce`` end to end at a tiny budget on a small scenario."""

from __future__ import annotations

import json

import numpy as np
import pytest

from helpers import small_data
from lyapunav import LyapunavError, Scenario
from lyapunav.analysis.result import load_analysis
from lyapunav.cli import main
from lyapunav.report.study import read_study
from lyapunav.reproduce import reproduce

#: The module's fixtures are expensive: its tests run on one worker (conftest.py).
pytestmark = pytest.mark.shared_setup(cost=60)

TINY = {
    "training.max_total_steps": 600,
    "agent.experience_buffer_length": 2000,
    "agent.mini_batch_size": 32,
}
#: Every analysis beyond the grid, at small budgets (the defaults take 20,000 and 10,000).
BEYOND = {"horizon_profile": True, "random_starts": 500, "counterexamples": 256}


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> tuple[Scenario, str]:
    data = small_data()
    path = tmp_path_factory.mktemp("scenario") / "small.toml"
    from test_scenario import _toml

    path.write_text(_toml(data))
    return Scenario.from_toml(path), str(path)


@pytest.fixture(scope="module")
def reproduction(small, tmp_path_factory):
    scenario, _ = small
    out = tmp_path_factory.mktemp("repro") / "study"
    return reproduce(
        out,
        scenario=scenario,
        seeds=(3, 4),
        overrides=TINY,
        beyond_the_grid=BEYOND,
        grid_step=0.5,
        horizon=60,
    )


def test_every_file_is_produced(reproduction):
    folder = reproduction.folder
    for name in (
        "report.html",
        "report.md",
        "comparison.json",
        "comparison.md",
        "study.json",
        "reproduce.json",
        "figures/training_curves.png",
        "figures/comparison_sign_maps.png",
        "figures/comparison_outcome_maps.png",
        "training/run.json",
    ):
        assert (folder / name).is_file(), name
    for seed in (3, 4):
        assert (folder / "training" / f"seed-{seed}" / "last" / "agent.json").is_file()
        assert (folder / "training" / f"seed-{seed}" / "progress.csv").is_file()
        agent = folder / "agents" / f"seed-{seed}"
        for name in ("analysis.json", "analysis.npz", "trajectories.npz"):
            assert (agent / name).is_file(), name
        document = json.loads((agent / "analysis.json").read_text())
        assert document["certificate"]["trials"] == BEYOND["random_starts"]
        assert document["certificate"]["seed"] == seed
        assert document["horizon_profile"] is not None and "counterexamples" in document
        assert (folder / "figures" / "agents" / f"seed-{seed}" / "trajectories.png").is_file()
    assert reproduction.names == ["seed-3", "seed-4"]
    analysis = json.loads((folder / "reproduce.json").read_text())["analysis"]
    assert {name: analysis[name] for name in BEYOND} == BEYOND


def test_the_agents_are_trained_not_fresh(reproduction):
    folder = reproduction.folder
    for seed in (3, 4):
        metadata = json.loads(
            (folder / "training" / f"seed-{seed}" / "last" / "agent.json").read_text()
        )
        assert metadata["seed"] == seed
        assert metadata["steps"] >= 600 - 1


def test_comparison_matches_the_analyses(reproduction):
    folder = reproduction.folder
    comparison = json.loads((folder / "comparison.json").read_text())
    entries, parameters = read_study(folder)
    assert parameters["seeds"] == [3, 4]
    assert parameters["analysis"]["conventions"] == "strict"
    for entry, row in zip(entries, comparison["agents"], strict=True):
        result = load_analysis(folder / entry.analysis)
        assert row["name"] == entry.name
        assert row["verdict"] == result.verdict
        assert row["violations"] == result.statistics["violating"]
        assert row["counted"] == result.statistics["counted"]
        assert row["min_increment"] == pytest.approx(
            result.statistics["lyapunov_increment"]["min"]["value"]
        )
        assert result.parameters["horizon"] == 60 and result.parameters["grid_step"] == 0.5
        assert result.conventions == "strict"


def test_both_verdicts_side_by_side(reproduction):
    """Each agent's grid is also judged under the paper's conventions (Figure 4 literally),
    and the comparison, its conclusion and the report show both."""
    folder = reproduction.folder
    comparison = json.loads((folder / "comparison.json").read_text())
    entries, parameters = read_study(folder)
    assert parameters["analysis"]["cross_check"] == "paper"
    for entry, row in zip(entries, comparison["agents"], strict=True):
        assert entry.cross_check == f"{entry.analysis}/paper"
        strict, paper = (
            load_analysis(folder / entry.analysis),
            load_analysis(folder / entry.cross_check),
        )
        assert paper.conventions == "paper" and paper.parameters["grid_step"] == 0.5
        np.testing.assert_array_equal(paper.outcome, strict.outcome)
        check = row["cross_check"]
        assert check["conventions"] == "paper" and check["verdict"] == paper.verdict
        assert check["violations"] == paper.statistics["violating"]
        assert check["counted"] == paper.statistics["counted"] > strict.statistics["counted"]
        passes = paper.counted & ~paper.infeasible & (paper.lyapunov_increment < 0)
        assert check["passed_colliding"] == int((passes & (strict.outcome == 3)).sum())
        if paper.stable != strict.stable or check["passed_colliding"]:
            assert "the paper's check" in comparison["conclusion"]
    report = (folder / "report.md").read_text()
    assert "verdict under the other conventions" in report
    assert "passed by the paper's check, colliding" in report


def test_report_command_rebuilds_from_saved_results(reproduction, capsys):
    folder = reproduction.folder
    (folder / "report.html").unlink()
    assert main(["report", str(folder)]) == 0
    assert (folder / "report.html").stat().st_size > 100_000


def test_refuses_a_folder_that_is_not_empty(tmp_path):
    (tmp_path / "something").write_text("x")
    with pytest.raises(LyapunavError, match="not empty"):
        reproduce(tmp_path, overrides=TINY)


def test_cli_bad_seeds(tmp_path, capsys):
    assert main(["reproduce", "--seeds", "1,1", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
