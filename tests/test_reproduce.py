"""``lyapunav reproduce`` end to end at a tiny budget on a small scenario."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from helpers import small_data
from lyapunav import LyapunavError, Scenario
from lyapunav.analysis.result import load_analysis
from lyapunav.cli import main
from lyapunav.cli.compare import summary_table
from lyapunav.guided.tracking import TrackingSpec
from lyapunav.report.study import compare_agents, load_agents, read_study
from lyapunav.reproduce import reproduce
from lyapunav.reproduce.stages import PRIOR_RATES, Stage, Stages, format_duration

#: The module's fixtures are expensive: its tests run on one worker (conftest.py).
pytestmark = pytest.mark.shared_setup(cost=60)

TINY = {
    "training.max_total_steps": 600,
    "agent.experience_buffer_length": 2000,
    "agent.mini_batch_size": 32,
    "training.max_steps_per_episode": 60,
}
#: Every analysis beyond the grid, at small budgets (the defaults take 20,000 and 10,000).
BEYOND = {"horizon_profile": True, "random_starts": 500, "counterexamples": 256}
NAMES = ["td3-3/best-stable", "td3-3/last", "td3-3/improved"]


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> tuple[Scenario, str]:
    data = small_data()
    path = tmp_path_factory.mktemp("scenario") / "small.toml"
    from test_scenario import _toml

    path.write_text(_toml(data))
    return Scenario.from_toml(path), str(path)


@pytest.fixture(scope="module")
def lines() -> list[str]:
    return []


@pytest.fixture(scope="module")
def reproduction(small, lines, tmp_path_factory):
    scenario, _ = small
    out = tmp_path_factory.mktemp("repro") / "study"
    return reproduce(
        out,
        presets=("td3",),
        scenario=scenario,
        seeds=(3,),
        overrides=TINY,
        tracking=TrackingSpec(every=5, grid_step=0.5, horizon=60),
        beyond_the_grid=BEYOND,
        grid_step=0.5,
        horizon=60,
        improve_rounds=1,
        improve_steps=600,
        log=lines.append,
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
        "training/td3/run.json",
        "improve/improve.json",
        "improve/best/agent.json",
    ):
        assert (folder / name).is_file(), name
    run = folder / "training" / "td3" / "seed-3"
    for kind in ("best-stable", "last"):
        assert (run / kind / "agent.json").is_file()
    assert reproduction.names == NAMES and reproduction.improved == "td3-3/improved"
    entries, _ = read_study(folder)
    assert [entry.agent for entry in entries] == [
        "training/td3/seed-3/best-stable",
        "training/td3/seed-3/last",
        "improve/best",
    ]
    for entry in entries:
        agent = folder / entry.analysis
        for name in ("analysis.json", "analysis.npz", "trajectories.npz"):
            assert (agent / name).is_file(), name
        document = json.loads((agent / "analysis.json").read_text())
        assert document["certificate"]["trials"] == BEYOND["random_starts"]
        assert document["certificate"]["seed"] == 3
        assert document["horizon_profile"] is not None and "counterexamples" in document
        figures = folder / "figures" / "agents" / Path(entry.analysis).name
        assert (figures / "trajectories.png").is_file()
    assert [entry.progress is not None for entry in entries] == [True, True, False]
    analysis = json.loads((folder / "reproduce.json").read_text())["analysis"]
    assert {name: analysis[name] for name in BEYOND} == BEYOND


def test_the_agents_are_trained_not_fresh(reproduction):
    folder = reproduction.folder
    for kind in ("best-stable", "last"):
        metadata = json.loads(
            (folder / "training" / "td3" / "seed-3" / kind / "agent.json").read_text()
        )
        assert metadata["seed"] == 3 and metadata["kind"] == kind
        assert metadata["steps"] >= (600 - 1 if kind == "last" else 1)


def test_the_best_agent_is_improved_and_the_summary_says_what_changed(reproduction):
    """improve continues the best trained agent (the best-stable order), the improved agent is
    judged as the others, and the summary gives its violating starts and goal, before and after."""
    folder = reproduction.folder
    comparison = json.loads((folder / "comparison.json").read_text())
    rows = {row["name"]: row for row in comparison["agents"]}
    trained = [rows[name] for name in NAMES[:2]]
    best = min(
        trained,
        key=lambda row: (not row["navigates"], row["violations"], -row["navigation_share"]),
    )
    guided = json.loads((folder / "reproduce.json").read_text())["improve"]
    assert guided["from"] == best["name"] and guided["agent"] == "td3-3/improved"
    assert guided["rounds"] == 1 and guided["environment_steps"] == 2 * 600
    improved = json.loads((folder / "improve" / "improve.json").read_text())
    assert improved["rounds"][0]["continued"] == "start"
    after = rows["td3-3/improved"]
    assert after["improved_from"] == best["name"]
    assert after["violations"] == improved["best"]["violating"]  # the same agent, judged again
    assert after["counted"] == improved["best"]["counted"]
    goal = f"{100 * best['outcomes']['goal']:.1f}% goal"
    sentence = next(text for text in comparison["summary"] if text.startswith("Guided training"))
    assert len(comparison["summary"]) <= 5
    if (after["violations"], after["outcomes"]["goal"]) != (
        best["violations"],
        best["outcomes"]["goal"],
    ):
        assert sentence.startswith(
            f"Guided training took {best['name']} from {best['violations']:,} of "
            f"{best['counted']:,} counted starts breaking Eq. 19 and {goal} to "
            f"{after['violations']:,} of {after['counted']:,} and "
            f"{100 * after['outcomes']['goal']:.1f}% goal (td3-3/improved, "
        )
    else:
        assert sentence.startswith(f"Guided training found no agent better than {best['name']}")
    report = (folder / "report.md").read_text()
    assert "## Guided training" in report and f"improve continued {best['name']}" in report
    assert f"| start | - | - | {best['name']} | {best['violations']} of " in report
    assert sentence in report


def test_progress_names_each_stage_and_the_time_left(lines):
    stages = [line for line in lines if line.startswith("stage ")]
    assert [line.split(":")[0] for line in stages] == [f"stage {k} of 5" for k in range(1, 6)]
    # the prior estimate of this tiny run: 600 training steps, 2 + 1 agents judged, one
    # round of improve (of the full run's 40 minutes, only what its 1 round of 4 x 600 steps
    # takes), the report of 3 agents
    train, analyze, report = (PRIOR_RATES[kind] for kind in ("train", "analyze", "report"))
    prior = 600 * train + 3 * analyze + 4 * 600 * train * 2 + 3 * report
    assert stages[0] == f"stage 1 of 5: training td3 (about {format_duration(prior)} left in all)"
    assert all(line.endswith(" left in all)") for line in stages)
    assert "guided training" in stages[2] and "writing the report" in stages[4]
    assert any(line.startswith("  judging td3-3/last on the 0.5 m grid") for line in lines)


def test_comparison_matches_the_analyses(reproduction):
    folder = reproduction.folder
    comparison = json.loads((folder / "comparison.json").read_text())
    entries, parameters = read_study(folder)
    assert parameters["seeds"] == [3] and parameters["presets"] == ["td3"]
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


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"kinds": ("best-stable", "newest")}, "agents must be distinct kinds"),
        ({"kinds": ("last", "last")}, "agents must be distinct kinds"),
        ({"presets": ("td3", "td3")}, "presets must have distinct names"),
        ({"presets": ("nonesuch",)}, "no such preset"),
        ({"presets": ()}, "at least one"),
        ({"seeds": (1, -1)}, "seeds must be distinct"),
        ({"improve_rounds": -1}, "improve_rounds must be a whole number >= 0"),
        ({"improve_steps": 0}, "improve_steps must be a whole number >= 1"),
        ({"improve_minutes": 0}, "--minutes"),
        ({"grid_step": -1.0}, "grid_step"),
    ],
)
def test_every_option_is_checked_before_anything_is_written(tmp_path, options, message):
    out = tmp_path / "study"
    with pytest.raises(LyapunavError, match=message):
        reproduce(out, **options)
    assert not out.exists()


def test_the_stages_estimate_what_is_left_from_what_they_measured():
    """The time left starts from the prior rates and follows what each kind of stage took."""
    now = [0.0]
    logged: list[str] = []
    stages = Stages(
        [Stage("a", "train", 100_000), Stage("b", "train", 200_000), Stage("c", "report", 2)],
        logged.append,
        clock=lambda: now[0],
    )
    assert stages.left_s() == pytest.approx(
        300_000 * PRIOR_RATES["train"] + 2 * PRIOR_RATES["report"]
    )

    def work(seconds: float) -> str:
        now[0] += seconds
        return "done"

    assert stages.run("a_s", lambda: work(50.0)) == "done"
    assert stages.rates["train"] == pytest.approx(50.0 / 100_000)
    assert stages.left_s() == pytest.approx(100.0 + 2 * PRIOR_RATES["report"])
    stages.run("b_s", lambda: work(90.0))
    stages.run("c_s", lambda: work(3.0))
    assert stages.timings == {"a_s": 50.0, "b_s": 90.0, "c_s": 3.0}
    left = format_duration(100.0 + 2 * PRIOR_RATES["report"])
    assert logged[1] == f"stage 2 of 3: b (about {left} left in all)"
    assert [format_duration(s) for s in (0.2, 42, 95, 3600 + 5 * 60)] == [
        "1 s",
        "42 s",
        "2 min",
        "1 h 05 min",
    ]


def test_cli_reproduce_options(tmp_path):
    assert main(["reproduce", "--agents", "best-stable,oldest", "--out", str(tmp_path / "x")]) == 2
    assert main(["reproduce", "--presets", "td3,nonesuch", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()


def test_the_terminal_summary_fits_80_columns_with_whole_names(reproduction):
    agents, _ = load_agents(reproduction.folder)
    comparison = compare_agents(agents)
    console = Console(width=80, record=True)
    console.print(summary_table(comparison))
    text = console.export_text()
    assert all(len(line) <= 80 for line in text.splitlines())
    for row in comparison.rows:
        line = next(line for line in text.splitlines() if line.strip().startswith(row.name))
        cells = line.split()
        assert cells[:3] == [row.name, row.verdict, row.cross_check.verdict]
        assert (
            cells[3] == f"{row.violations:,}" and cells[4] == f"{100 * row.outcomes['goal']:.1f}%"
        )
