"""Comparing agents: the table follows the analyses, the conclusion follows the numbers."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from lyapunav import LyapunavError, Scenario
from lyapunav.analysis.analyze import analyze
from lyapunav.analysis.compare import compare, compare_analyses
from lyapunav.analysis.conclusion import where_in_area
from lyapunav.analysis.summary import summary_sentences
from lyapunav.policies import SteerToTarget


@pytest.fixture(scope="module")
def analyses():
    from conftest import paper_data

    data = paper_data()
    data["obstacles"] = {"points": [], "segment": [], "rectangle": []}
    field = Scenario.from_dict(data, source="open-field")
    paper = Scenario.paper()
    stable = analyze(SteerToTarget(field), field, grid_step=1.0, horizon=200)
    unstable = analyze(SteerToTarget(paper), paper, grid_step=1.0, horizon=200)
    # the same map for both, so that they can be compared
    stable_on_paper = analyze(_Still(), paper, grid_step=1.0, horizon=200)
    return stable, unstable, stable_on_paper


class _Still:
    """Circles in place (steers alternately east and west by observation parity): never moves
    far, never reaches the goal; a policy with a known, poor navigation record."""

    def act(self, observation):
        observation = np.asarray(observation)
        return np.where(observation[:, 2] > 1.5, 0.0, np.pi).astype(np.float32)


def test_row_values_come_from_the_analysis(analyses):
    stable, unstable, _ = analyses
    comparison = compare_analyses([unstable], ["steer"])
    row = comparison.rows[0]
    statistics = unstable.statistics
    assert row.verdict == unstable.verdict == "unstable"
    assert row.counted == statistics["counted"]
    assert row.violations == statistics["violating"] == int(unstable.violating.sum())
    assert row.violating_area_m2 == pytest.approx(statistics["violating"] * 1.0)
    assert row.zones == len(unstable.zones)
    assert row.worst_increment == pytest.approx(unstable.zones[0].worst_increment)
    assert row.worst_increment == pytest.approx(
        unstable.lyapunov_increment[unstable.violating].max()
    )
    assert row.min_increment == statistics["lyapunov_increment"]["min"]["value"]
    assert row.max_lyapunov == statistics["lyapunov"]["max"]["value"]
    feasible = ~unstable.infeasible
    for code, name in enumerate(("none", "goal", "exit", "collision")):
        share = (unstable.outcome[feasible] == code).mean()
        assert row.outcomes[name] == pytest.approx(share)
    decreasing = (unstable.lyapunov_increment < 0) & unstable.counted
    assert row.decreasing_share == pytest.approx(decreasing.sum() / unstable.counted.sum())


def test_conclusion_calls_a_stable_agent_stable(analyses):
    stable, _, _ = analyses
    comparison = compare_analyses([stable], ["A"])
    assert comparison.rows[0].verdict == "stable"
    assert comparison.conclusion.startswith("A is stable")
    assert "meets the navigation objectives" in comparison.conclusion
    assert "Stable and meeting the navigation objectives: A." in comparison.conclusion


def test_conclusion_calls_an_unstable_agent_not_stable_and_names_zones(analyses):
    _, unstable, still = analyses
    comparison = compare_analyses([unstable, still], ["J", "K"])
    text = comparison.conclusion
    assert "J is not stable" in text and "J is stable" not in text
    assert "need more training" in text
    zone = unstable.zones[0]
    assert f"Delta L = {zone.worst_increment:.4f}" in text
    assert "No agent is both stable and meeting the navigation objectives" in text


def test_the_summary_is_a_row_per_agent_and_at_most_five_sentences(analyses):
    _, unstable, still = analyses
    comparison = compare_analyses([unstable, still], ["J", "K"])
    header, rows = comparison.summary_table()
    assert header[:3] == ["agent", "verdict (strict)", "violating starts"]
    assert [row[0] for row in rows] == ["J", "K"]
    for row, result in zip(rows, (unstable, still), strict=True):
        cells = dict(zip(header, row, strict=True))
        statistics = result.statistics
        assert cells["verdict (strict)"] == result.verdict
        assert cells["violating starts"] == (
            f"{statistics['violating']:,} of {statistics['counted']:,}"
        )
        goal = (result.outcome[~result.infeasible] == 1).mean()
        assert cells["goal"] == f"{100 * goal:.1f}%"
    sentences = comparison.summary
    assert 1 <= len(sentences) <= 5
    assert sentences[0].startswith("No agent is both stable and meeting")
    fewest = min(comparison.rows, key=lambda row: row.violations)
    assert f"The fewest violating starts: {fewest.name} breaks Eq. 19 from " in sentences[1]
    assert f"{fewest.violations:,} of {fewest.counted:,}" in sentences[1]
    most = max(comparison.rows, key=lambda row: row.outcomes["goal"])
    assert sentences[2].startswith(f"The most goal: {most.name} reaches the goal")
    assert set(comparison.statements()) == {"J", "K"}
    assert comparison.statements()["J"].startswith("J is not stable")
    assert comparison.to_dict()["summary"] == sentences


def test_beside_a_stable_agent_the_fewest_violating_starts_are_among_the_others(analyses):
    """A stable agent has the fewest violating starts (none): the sentence names the best of
    the agents that are not stable as such, not as the fewest of all."""
    _, unstable, still = analyses
    rows = compare_analyses([unstable, still], ["J", "K"]).rows
    stable_k = replace(rows[1], name="K", verdict="stable", violations=0, zones=0, zone_list=[])
    sentences = summary_sentences([rows[0], stable_k], (0.0, 14.0, 0.0, 14.0))
    assert sentences[1].startswith("Of the agents not stable, the fewest violating starts: J ")
    assert not any(sentence.startswith("The fewest") for sentence in sentences)


def test_the_summary_of_a_stable_agent(analyses):
    stable, _, _ = analyses
    sentences = compare_analyses([stable], ["A"]).summary
    assert sentences[0] == "Stable and meeting the navigation objectives: A."
    assert not any("violating starts" in sentence for sentence in sentences)


def test_compare_refuses_different_parameters_or_maps(analyses):
    stable, unstable, _ = analyses
    with pytest.raises(LyapunavError, match="same map"):
        compare_analyses([unstable, stable], ["a", "b"])


def test_compare_two_saved_analyses(analyses, tmp_path):
    _, unstable, still = analyses
    unstable.save(tmp_path / "J")
    still.save(tmp_path / "K")
    comparison, loaded = compare([tmp_path / "J", tmp_path / "K" / "analysis.json"])
    assert [row.name for row in comparison.rows] == [
        f"{tmp_path.name}/J",
        f"{tmp_path.name}/K",
    ]
    assert comparison.rows[0].violations == unstable.statistics["violating"]
    comparison.save(tmp_path / "cmp")
    document = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    assert document["agents"][0]["violations"] == unstable.statistics["violating"]
    assert document["conclusion"] == comparison.conclusion
    markdown = (tmp_path / "cmp" / "comparison.md").read_text()
    assert "| verdict | unstable |" in markdown and comparison.conclusion in markdown


def test_where_in_area():
    area = (0.0, 14.0, 0.0, 14.0)
    assert where_in_area((7, 7), area) == "the centre of the area"
    assert where_in_area((1, 13), area) == "the top-left of the area"
    assert where_in_area((13, 7), area) == "the right of the area"
    assert where_in_area((14, 0), area) == "the bottom-right of the area"


def _cli(argv, capsys) -> tuple[int, str]:
    from lyapunav.cli import main

    status = main(argv)
    return status, capsys.readouterr().err.strip()


CHEAP = ["--grid-step", "2", "--horizon", "20"]


def test_duplicate_names_are_refused(analyses, tmp_path, capsys):
    argv = ["compare", "steer-to-target", "steer-to-target", "--name", "A", "--name", "A"]
    status, error = _cli([*argv, *CHEAP, "--out", str(tmp_path / "out")], capsys)
    assert status == 2 and "--name" in error and "'A'" in error and "twice" in error
    assert len(error.splitlines()) == 1 and not (tmp_path / "out").exists()
    with pytest.raises(LyapunavError, match="given twice"):
        compare_analyses([analyses[2], analyses[2]], ["x", "x"])


def test_colliding_default_names_are_made_distinct(analyses, tmp_path):
    _, unstable, still = analyses
    unstable.save(tmp_path / "a" / "runs" / "J")
    still.save(tmp_path / "b" / "runs" / "J")
    comparison, _ = compare([tmp_path / "a" / "runs" / "J", tmp_path / "b" / "runs" / "J"])
    assert [row.name for row in comparison.rows] == ["runs/J", "runs/J (2)"]


def test_compare_out_refuses_a_folder_it_did_not_write(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "data.csv").write_text("1,2\n")
    status, error = _cli(["compare", "steer-to-target", *CHEAP, "--out", str(out)], capsys)
    assert status == 2 and str(out) in error and len(error.splitlines()) == 1
    assert [path.name for path in out.iterdir()] == ["data.csv"]


def test_compare_out_replaces_an_earlier_comparison_whole(tmp_path, capsys):
    out = tmp_path / "cmp"
    argv = ["compare", "steer-to-target", *CHEAP, "--out", str(out)]
    assert _cli([*argv, "--name", "first"], capsys)[0] == 0
    assert _cli([*argv, "--name", "second"], capsys)[0] == 0
    assert sorted(path.name for path in (out / "agents").iterdir()) == ["second"]
    document = json.loads((out / "comparison.json").read_text())
    assert [agent["name"] for agent in document["agents"]] == ["second"]
    assert sorted(path.name for path in tmp_path.iterdir()) == ["cmp"]


def test_the_summary_says_what_guided_training_changed(analyses):
    """An agent improved from another of the comparison: the summary and the improved agent's
    statement give the violating starts and the goal share, before and after."""
    _, unstable, still = analyses
    comparison = compare_analyses([unstable, still], ["J", "J+"], improved_from=[None, "J"])
    before, after = comparison.rows
    assert after.improved_from == "J" and before.improved_from is None
    goal = f"{100 * before.outcomes['goal']:.1f}% goal"
    expected = (
        f"Guided training took J from {before.violations:,} of {before.counted:,} counted starts "
        f"breaking Eq. 19 and {goal} to {after.violations:,} of {after.counted:,} and "
        f"{100 * after.outcomes['goal']:.1f}% goal (J+, not stable yet)."
    )
    assert (before.violations, before.outcomes["goal"]) != (
        after.violations,
        after.outcomes["goal"],
    )
    assert expected in comparison.summary and len(comparison.summary) <= 5
    assert comparison.statements()["J+"].endswith(expected)
    assert expected not in comparison.statements()["J"]
    assert expected in comparison.conclusion
    same = compare_analyses([unstable, unstable], ["J", "J+"], improved_from=[None, "J"])
    assert any(
        text.startswith("Guided training found no agent better than J (J+: ")
        for text in same.summary
    )
    assert comparison.to_dict()["agents"][1]["improved_from"] == "J"
    for wrong in (["J", None], [None, "K"]):
        with pytest.raises(LyapunavError, match="no other agent of the comparison"):
            compare_analyses([unstable, still], ["J", "J+"], improved_from=wrong)
