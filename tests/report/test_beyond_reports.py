"""Beyond the grid at the command line, in the comparison and in the report."""

from __future__ import annotations

import json

import pytest

from lyapunav import Scenario, analyze, load_analysis
from lyapunav.analysis.compare import compare_analyses
from lyapunav.cli import main
from lyapunav.policies import MLPPolicy, SteerToTarget
from lyapunav.report.build import write_report
from lyapunav.report.study import save_study

#: The module's fixtures are expensive: its tests run on one worker (conftest.py).
pytestmark = pytest.mark.shared_setup(cost=80)

PNG = b"\x89PNG\r\n\x1a\n"
BEYOND = {
    "headings": 2,
    "horizon_profile": True,
    "random_starts": 200,
    "counterexamples": 64,
}


def test_analyze_with_every_option_beyond_the_grid(tmp_path, capsys):
    out = tmp_path / "analysis"
    argv = ["analyze", "steer-to-target", "--grid-step", "2", "--horizon", "30", "--out", str(out)]
    argv += ["--headings", "0,1.5", "--horizon-profile", "--random-starts", "150"]
    argv += ["--confidence", "0.95", "--random-headings", "--counterexamples", "64", "--seed", "2"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "With 95% confidence" in printed and "headings (2)" in printed
    assert "horizon profile" in printed and "counterexamples" in printed
    document = json.loads((out / "analysis.json").read_text())
    assert document["headings"]["theta"] == [0.0, 1.5]
    assert document["certificate"]["trials"] == 150 and document["certificate"]["over_headings"]
    assert document["certificate"]["seed"] == 2
    assert len(document["horizon_profile"]["share"]) == 30
    assert document["counterexamples"]["parameters"]["theta"] is None  # over headings
    result = load_analysis(out)
    assert result.headings.count == 2 and result.profile is not None
    for stem in ("heading_worst", "heading_maps", "stable_horizon", "holding_share", "certificate"):
        assert (out / f"{stem}.png").read_bytes()[:8] == PNG, stem
    if result.counterexamples.found:
        assert (out / "counterexamples.png").is_file()


def test_heading_count_at_the_command_line(tmp_path):
    out = tmp_path / "analysis"
    argv = ["analyze", "steer-to-target", "--grid-step", "2", "--horizon", "10"]
    assert main([*argv, "--headings", "3", "--theta0", "0.5", "--out", str(out)]) == 0
    theta = json.loads((out / "analysis.json").read_text())["headings"]["theta"]
    assert theta == pytest.approx([0.5, 0.5 + 2.0943951, 0.5 + 4.1887902])


def _fails(argv, capsys) -> str:
    assert main(argv) == 2
    error = capsys.readouterr().err.strip()
    assert error and "Traceback" not in error and len(error.splitlines()) == 1
    return error


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--random-starts", "0"], "--random-starts: N must be > 0"),
        (["--random-starts", "-3"], "--random-starts: N must be > 0"),
        (["--random-starts", "10", "--confidence", "1"], "--confidence: confidence must be in"),
        (["--random-starts", "10", "--confidence", "0"], "--confidence: confidence must be in"),
        (["--random-starts", "10", "--confidence", "1.5"], "--confidence: confidence must be in"),
        (["--confidence", "0.9"], "--confidence: needs --random-starts N"),
        (["--random-headings"], "--random-headings: needs --random-starts N"),
        (["--headings", "0"], "--headings: K must be a positive whole number"),
        (["--headings", "-2"], "--headings: K must be a positive whole number"),
        (["--headings", "a,b"], "--headings: 'a,b' is neither a count K nor a list"),
        (["--headings", "1,,x"], "--headings: '1,,x' is neither"),
        (["--headings", "1.0,1.0"], "--headings: 1 is listed twice"),
        (["--headings", "0,inf"], "--headings: inf is not a finite angle"),
        (["--counterexamples", "5"], "--counterexamples: budget must be at least 32"),
    ],
)
def test_bad_options_beyond_the_grid(tmp_path, capsys, options, message):
    out = tmp_path / "out"
    error = _fails(["analyze", "steer-to-target", *options, "--out", str(out)], capsys)
    assert message in error
    assert not out.exists()


def test_falsify_checks_its_budget_first(capsys):
    error = _fails(["falsify", "steer-to-target", "--budget", "0"], capsys)
    assert "--budget" in error


@pytest.fixture(scope="module")
def two_agents():
    scenario = Scenario.paper()
    options = {"grid_step": 1.0, "horizon": 40, **BEYOND}
    return {
        "steer": analyze(SteerToTarget(scenario), scenario, **options),
        "random": analyze(MLPPolicy.random(3), scenario, **options),
    }


def test_comparison_rows_and_conclusion_beyond_the_grid(two_agents):
    comparison = compare_analyses(list(two_agents.values()), list(two_agents))
    table = dict(comparison.table())
    for label in (
        "violating share (certificate)",
        "start headings",
        "worst heading",
        "stable from horizon",
        "counterexamples found",
    ):
        assert label in table and all(cell != "-" for cell in table[label]), label
    steer = comparison.rows[0]
    assert steer.certificate_bound == two_agents["steer"].certificate.certificate.upper_bound
    assert steer.headings == 2 and steer.profile
    assert steer.mean_steps_to_goal is not None and table["mean steps to goal"][0] != "-"
    assert steer.mean_steps_to_goal == pytest.approx(two_agents["steer"].mean_steps_to_goal())
    text = comparison.conclusion
    assert two_agents["steer"].certificate.statement() in text
    assert "counterexample search found" in text
    document = comparison.to_dict()
    assert document["parameters"]["headings"] == [0.0, 3.141592653589793]
    assert document["agents"][0]["certificate_bound"] == steer.certificate_bound


def test_rows_beyond_the_grid_only_with_their_sections():
    plain = analyze(SteerToTarget(), grid_step=2.0, horizon=20)
    labels = [label for label, _ in compare_analyses([plain], ["plain"]).table()]
    assert "stable from horizon" not in labels and "worst heading" not in labels
    assert compare_analyses([plain], ["plain"]).rows[0].mean_steps_to_goal is not None


def test_report_sections_beyond_the_grid(two_agents, tmp_path):
    save_study(tmp_path, two_agents, {"command": "test"})
    html_path, md_path = write_report(tmp_path)
    page = html_path.read_text()
    for title in ("Statistical certificate", "Heading sweep", "Horizon profile", "Counterexamples"):
        assert f">{title}</h3>" in page, title
    assert two_agents["steer"].certificate.statement() in page
    assert (tmp_path / "figures" / "comparison_profiles.png").is_file()
    markdown = md_path.read_text()
    assert "### Horizon profile" in markdown and "### Heading sweep" in markdown
    for line in markdown.splitlines():
        if line.startswith("!["):
            assert (tmp_path / line[line.index("](") + 2 : -1]).is_file(), line
    assert "heading_maps of steer" in markdown
