"""``lyapunav analyze`` and ``lyapunav simulate``: outputs, the summary, and bad input."""

from __future__ import annotations

import importlib.resources
import json

import jax
import pytest

from lyapunav import Scenario, load_analysis
from lyapunav.agent import save_agent
from lyapunav.cli import main
from lyapunav.networks import Networks, input_scaling

PNG = b"\x89PNG\r\n\x1a\n"


def _paper_toml() -> str:
    return importlib.resources.files("lyapunav").joinpath("scenarios/paper.toml").read_text()


@pytest.fixture
def open_field_file(tmp_path):
    """The paper's TOML without its obstacles (a user's scenario file)."""
    text = _paper_toml()
    head, _, tail = text.partition("[[obstacles.segment]]")
    start = tail[tail.index("[start]") :]
    path = tmp_path / "open.toml"
    path.write_text(head.replace('name = "paper"', 'name = "open"') + start)
    return path


@pytest.fixture
def moved_target_file(tmp_path):
    path = tmp_path / "moved.toml"
    path.write_text(_paper_toml().replace("x = 12.0\ny = 12.0", "x = 11.0\ny = 12.0"))
    return path


@pytest.fixture(scope="module")
def agent_folder(tmp_path_factory):
    """A random agent of the paper's networks, saved like a trained one."""
    paper = Scenario.paper()
    scaling = input_scaling(paper, "area")
    actor, critic = Networks(scaling).init(jax.random.key(7))
    folder = tmp_path_factory.mktemp("agents") / "random"
    return save_agent(folder, actor, critic, {"scenario": paper, "input_scaling": scaling})


def test_analyze_writes_the_result_and_every_figure(tmp_path, capsys, open_field_file):
    out = tmp_path / "analysis"
    argv = ["analyze", "steer-to-target", "--scenario", str(open_field_file)]
    assert main([*argv, "--grid-step", "1", "--horizon", "200", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "stable" in printed and "Lyapunov analysis" in printed and "max L" in printed
    result = load_analysis(out)
    assert result.stable and result.x.size == 15
    assert result.parameters["horizon"] == 200 and result.scenario.name == "open"
    figures = sorted(path.name for path in out.glob("*.png"))
    assert "violations.png" in figures and "trajectories.png" in figures and len(figures) == 9
    assert all(path.read_bytes()[:8] == PNG for path in out.glob("*.png"))


def test_analyze_an_agent_with_reward_and_critic(tmp_path, capsys, agent_folder):
    for value in ("reward", "critic"):
        out = tmp_path / value
        argv = ["analyze", str(agent_folder), "--grid-step", "2", "--horizon", "30"]
        assert main([*argv, "--value", value, "--format", "svg", "--out", str(out)]) == 0
        result = load_analysis(out)
        assert result.parameters["value"] == value
        assert result.policy["path"] == str(agent_folder)
        assert (out / "lyapunov_surface.svg").exists()
    printed = capsys.readouterr().out
    assert "critic" in printed and "verdict" in printed


def test_simulate_draws_the_trajectories(tmp_path, capsys, agent_folder):
    out, values = tmp_path / "paths.png", tmp_path / "values.png"
    argv = ["simulate", str(agent_folder), "--start", "2,12,0", "--start", "3,3"]
    assert main([*argv, "--steps", "50", "--out", str(out), "--values", str(values)]) == 0
    assert out.read_bytes()[:8] == PNG and values.read_bytes()[:8] == PNG
    printed = capsys.readouterr().out
    assert "(2, 12, 0)" in printed and "(3, 3, 0)" in printed


def test_simulate_the_reference_policy(tmp_path, capsys):
    out = tmp_path / "paths.svg"
    assert main(["simulate", "steer-to-target", "--start", "3,3,0", "-o", str(out)]) == 0
    assert "<svg" in out.read_text()[:1000]
    assert "collision" in capsys.readouterr().out


def _fails(argv, capsys) -> str:
    assert main(argv) == 2
    error = capsys.readouterr().err.strip()
    assert error and "Traceback" not in error
    return error


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--grid-step", "0"], "(--grid-step) must be > 0"),
        (["--grid-step", "-1"], "(--grid-step) must be > 0"),
        (["--grid-step", "15"], "larger than the area"),
        (["--horizon", "0"], "horizon"),
        (["--value", "q"], "(--value) must be one of"),
        (["--value", "critic"], "needs a critic"),
        (["--start", "1,2,x"], "X,Y,THETA"),
        (["--format", "jpg"], "png, svg, pdf"),
    ],
)
def test_analyze_bad_options(tmp_path, capsys, options, message):
    out = tmp_path / "out"
    error = _fails(["analyze", "steer-to-target", *options, "--out", str(out)], capsys)
    assert message in error and len(error.splitlines()) <= 3
    assert not out.exists()


def test_analyze_rejects_what_is_not_an_agent(tmp_path, capsys):
    notes = tmp_path / "notes.json"
    notes.write_text('{"hello": 1}')
    out = tmp_path / "out"
    error = _fails(["analyze", str(notes), "--out", str(out)], capsys)
    assert "notes.json" in error and "not a lyapunav-agent file" in error
    assert len(error.splitlines()) == 1 and not out.exists()
    error = _fails(["analyze", str(tmp_path / "nowhere"), "--out", str(out)], capsys)
    assert "missing" in error and not out.exists()


def test_analyze_rejects_a_scenario_with_another_target(
    tmp_path, capsys, agent_folder, moved_target_file
):
    out = tmp_path / "out"
    argv = ["analyze", str(agent_folder), "--scenario", str(moved_target_file), "--out", str(out)]
    error = _fails(argv, capsys)
    assert "moved.toml" in error and "does not match the observation" in error
    assert len(error.splitlines()) == 1 and not out.exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["simulate", "steer-to-target"], "at least one start"),
        (["simulate", "steer-to-target", "--start", "1,2", "--steps", "0"], "steps"),
        (["simulate", "steer-to-target", "--start", "1", "-o", "x.png"], "X,Y,THETA"),
        (["simulate", "steer-to-target", "--start", "1,2", "-o", "x.gif"], "must end in"),
    ],
)
def test_simulate_bad_input(capsys, argv, message):
    assert message in _fails(argv, capsys)


def test_the_summary_json_is_plain_data(tmp_path, open_field_file):
    out = tmp_path / "analysis"
    argv = ["analyze", "steer-to-target", "-s", str(open_field_file), "--grid-step", "2"]
    assert main([*argv, "--horizon", "20", "--out", str(out)]) == 0
    document = json.loads((out / "analysis.json").read_text())
    assert document["format"] == "lyapunav-analysis" and document["grid"]["nx"] == 8
    assert document["parameters"]["grid_step"] == 2.0
    assert set(document["statistics"]["outcomes"]) == {"goal", "exit", "collision", "none"}


def _steer(out, *options) -> list[str]:
    return [
        "analyze",
        "steer-to-target",
        "--grid-step",
        "2",
        "--horizon",
        "20",
        *options,
        "-o",
        out,
    ]


def test_analyze_refuses_a_folder_that_is_not_an_earlier_analysis(tmp_path, capsys):
    out = tmp_path / "notes"
    out.mkdir()
    (out / "thesis.tex").write_text("mine")
    error = _fails(_steer(str(out)), capsys)
    assert str(out) in error and "--out" in error and len(error.splitlines()) == 1
    assert [path.name for path in out.iterdir()] == ["thesis.tex"]
    assert sorted(path.name for path in tmp_path.iterdir()) == ["notes"]


def test_analyze_replaces_an_earlier_analysis_whole(tmp_path, capsys):
    out = tmp_path / "analysis"
    assert main(_steer(str(out), "--format", "svg")) == 0
    assert list(out.glob("*.svg"))
    assert main(_steer(str(out), "--theta0", "0.5")) == 0
    assert not list(out.glob("*.svg")), "figures of the earlier analysis remain"
    assert list(out.glob("*.png")) and load_analysis(out).parameters["theta0"] == 0.5
    assert sorted(path.name for path in tmp_path.iterdir()) == ["analysis"]


def test_analyze_writes_into_an_empty_folder(tmp_path, capsys):
    out = tmp_path / "empty"
    out.mkdir()
    assert main(_steer(str(out))) == 0
    assert load_analysis(out).x.size == 8


def test_analyze_under_the_papers_conventions_states_them(tmp_path, capsys):
    out = tmp_path / "paper"
    assert main(_steer(str(out), "--conventions", "paper")) == 0
    printed = " ".join(capsys.readouterr().out.split())
    assert "conventions" in printed and "paper: Figure 4 literally" in printed
    assert "infeasible (counted)" in printed and "passed the goal radius" in printed
    document = json.loads((out / "analysis.json").read_text())
    assert document["parameters"]["conventions"] == "paper"
    assert document["conventions"]["name"] == "paper" and document["outcome_rule"]["name"]
    result = load_analysis(out)
    assert result.conventions == "paper" and result.counted[result.infeasible].all()


def test_analyze_refuses_unknown_conventions(tmp_path, capsys):
    error = _fails(_steer(str(tmp_path / "x"), "--conventions", "matlab"), capsys)
    assert "--conventions" in error and "strict, paper" in error and len(error.splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_compare_under_both_conventions(tmp_path, capsys):
    argv = ["compare", "steer-to-target", "--grid-step", "2", "--horizon", "20"]
    assert main([*argv, "--conventions", "paper"]) == 0
    printed = " ".join(capsys.readouterr().out.split())  # the words, whatever rich wraps
    assert "(paper conventions)" in printed and "under the paper conventions" in printed
    strict = tmp_path / "strict"
    assert main(_steer(str(strict))) == 0
    capsys.readouterr()
    error = _fails([*argv, "--conventions", "paper", str(strict)], capsys)
    assert "conventions" in error and "'strict'" in error and "'paper'" in error
