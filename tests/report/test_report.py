"""The report: every file of a study, rebuilt from saved results, and the HTML in a browser."""

from __future__ import annotations

import base64
import dataclasses
import gzip
import io
import json
import os
import re
import shutil

import numpy as np
import pytest
from PIL import Image
from plotly.offline import get_plotlyjs

from helpers import CHROMIUM, report_in_browser
from lyapunav import Scenario
from lyapunav.analysis.analyze import analyze
from lyapunav.policies import MLPPolicy, SteerToTarget
from lyapunav.report.build import write_report
from lyapunav.report.figures import progress_axis, tracked, training_curves_figure
from lyapunav.report.study import (
    ReportError,
    StudyAgent,
    StudySection,
    compare_agents,
    load_agents,
    load_trajectories,
    read_progress,
    read_sections,
    read_study,
    save_study,
    save_trajectories,
    write_study,
)
from lyapunav.trajectories import simulate

#: The module's fixtures are expensive: its tests run on one worker (conftest.py).
pytestmark = pytest.mark.shared_setup(cost=20)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    folder = tmp_path_factory.mktemp("study")
    scenario = Scenario.paper()
    starts = np.array([[x, y, 0.0] for x in (1, 6, 9) for y in (2, 8)], np.float32)
    agents = []
    for name, policy in (("steer", SteerToTarget(scenario)), ("random", MLPPolicy.random(3))):
        analyze(policy, scenario, grid_step=0.5, horizon=120).save(folder / "agents" / name)
        path = folder / "agents" / name / "trajectories.npz"
        save_trajectories(simulate(policy, starts, 120, scenario), path)
        progress = folder / "agents" / name / "progress.csv"
        episodes = np.arange(1, 61)
        rows = ["episode,episode_return,average_return,violating_share,goal_share,exit_share"]
        for e in episodes:  # the stability tracked every 10 episodes, for "steer" only
            is_tracked = name == "steer" and e % 10 == 0
            cells = f"{1 / e},{0.5},{0.1}" if is_tracked else ",,"
            rows.append(f"{e},{np.sin(e)},{e / 10},{cells}")
        progress.write_text("\n".join(rows) + "\n")
        agents.append(
            StudyAgent(
                name,
                f"agents/{name}",
                f"agents/{name}/trajectories.npz",
                f"agents/{name}/progress.csv",
            )
        )
    write_study(folder, agents, {"seeds": [0, 1]})
    write_report(folder)
    return folder


def test_the_stability_tracked_in_training_is_plotted(study):
    assert (study / "figures" / "stability_curves.png").stat().st_size > 10_000
    markdown = (study / "report.md").read_text()
    assert "![stability during training](figures/stability_curves.png)" in markdown
    rows = tracked(read_progress(study / "agents" / "steer" / "progress.csv"))
    assert rows is not None and rows.sum() == 6
    assert tracked(read_progress(study / "agents" / "random" / "progress.csv")) is None


def test_training_curves_are_against_the_environment_steps():
    episodes = np.arange(1.0, 11.0)
    progress = {"episode": episodes, "total_steps": 60 * episodes, "return": episodes}
    steps, label = progress_axis(progress)
    assert label == "environment steps" and steps[-1] == 600
    figure = training_curves_figure({"a": progress, "b": {**progress, "total_steps": episodes}})
    assert figure.axes[0].get_xlabel() == "environment steps"
    np.testing.assert_array_equal(figure.axes[0].lines[0].get_xdata(), 60 * episodes)
    assert progress_axis({"episode": episodes})[1] == "episode"  # a foreign progress.csv
    mixed = training_curves_figure({"a": progress, "b": {"episode": episodes, "return": episodes}})
    assert mixed.axes[0].get_xlabel() == "episode"  # one axis for all: the episodes
    np.testing.assert_array_equal(mixed.axes[0].lines[0].get_xdata(), episodes)


def test_every_file_is_written(study):
    for name in (
        "report.html",
        "report.md",
        "comparison.json",
        "comparison.md",
        "figures/scenario.png",
        "figures/training_curves.png",
        "figures/comparison_sign_maps.png",
        "figures/comparison_outcome_maps.png",
    ):
        assert (study / name).stat().st_size > 0, name
    for agent in ("steer", "random"):
        for name in ("trajectories.png", "increment_regions.png", "outcomes.png"):
            assert (study / "figures" / "agents" / agent / name).is_file()


def test_report_is_self_contained(study):
    page = (study / "report.html").read_text()
    # nothing loaded from elsewhere (plotly.js itself mentions its CDN for unused geo maps)
    assert "<script src=" not in page and "<link" not in page
    assert page.count("data:image/webp;base64,") >= 8 and "data:image/png" not in page
    assert "Plotly.newPlot" in page
    packed = re.search(r"<script id='plotlyjs' type='application/gzip;base64'>([^<]+)<", page)
    assert gzip.decompress(base64.b64decode(packed.group(1))).decode() == get_plotlyjs()
    assert len(page) < len(get_plotlyjs())  # plotly.js once, compressed
    figures = dict(
        re.findall(r'<img alt="([^"]*)" src="data:image/webp;base64,([A-Za-z0-9+/=]+)"', page)
    )
    assert len(figures) >= 8
    for data in figures.values():  # no figure is blank
        pixels = np.asarray(Image.open(io.BytesIO(base64.b64decode(data))).convert("L"), float)
        assert pixels.std() > 5
    for agent in ("steer", "random"):  # Figures 9 and 8 of each agent, the PNG's pixels exactly
        for stem, alt in (
            ("trajectories", f"trajectories of {agent}"),
            ("trajectory_values", f"reward and L along the trajectories of {agent}"),
        ):
            inlined = Image.open(io.BytesIO(base64.b64decode(figures[alt])))
            png = Image.open(study / "figures" / "agents" / agent / f"{stem}.png")
            assert inlined.format == "WEBP"
            np.testing.assert_array_equal(np.asarray(inlined.convert("RGB")),
                                          np.asarray(png.convert("RGB")))  # fmt: skip


def test_markdown_has_the_tables_and_links_to_existing_figures(study):
    markdown = (study / "report.md").read_text()
    comparison = json.loads((study / "comparison.json").read_text())
    summary = markdown[: markdown.index("## Scenario")]
    assert "| agent | verdict (strict) | violating starts |" in summary
    assert 1 <= len(comparison["summary"]) <= 5
    for sentence in comparison["summary"]:
        assert sentence in summary
    assert "| verdict |" in markdown  # the full comparison table
    assert comparison["conclusion"] not in markdown  # its per-agent prose is in their parts
    for name in ("steer", "random"):
        part = markdown[markdown.index(f"## {name}: ") :]
        assert f"{name} is not stable" in part.split("\n## ")[0]
    for line in markdown.splitlines():
        if line.startswith("!["):
            target = line[line.index("](") + 2 : -1]
            assert (study / target).is_file(), target


def test_rebuilding_gives_the_same_comparison(study, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(study, copy)
    (copy / "report.html").unlink()
    write_report(copy)
    before = json.loads((study / "comparison.json").read_text())
    after = json.loads((copy / "comparison.json").read_text())
    assert before == after
    assert (copy / "report.html").is_file()


def test_trajectories_round_trip(study):
    scenario = Scenario.paper()
    loaded = load_trajectories(study / "agents" / "steer" / "trajectories.npz", scenario)
    again = simulate(SteerToTarget(scenario), loaded.starts, 120, scenario)
    np.testing.assert_array_equal(loaded.states, again.states)
    np.testing.assert_array_equal(loaded.outcome, again.outcome)


def test_a_study_s_own_sections_come_before_the_training(study, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(study, copy)
    agents, parameters = read_study(copy)
    section = StudySection(
        "sweep", "Sweep <b>", ("Two trials & <i>one</i> failed.",), ("trial", "goal"),
        (("trial-000", 0.25), ("trial-001", None)),
    )  # fmt: skip
    write_study(copy, agents, parameters, [section])
    assert read_sections(copy) == [section]
    write_report(copy)
    page = (copy / "report.html").read_text()
    assert "<h2 id='sweep'>Sweep &lt;b&gt;</h2>" in page and "<i>one</i>" not in page
    assert page.index("id='sweep'") < page.index("id='training'")
    assert "<td>trial-001</td><td>-</td>" in page  # None is '-'
    markdown = (copy / "report.md").read_text()
    assert "## Sweep \\<b\\>" in markdown
    assert markdown.index("## Sweep") < markdown.index("## Training")
    assert "| trial-000 | 0.25 |" in markdown
    document = json.loads((copy / "study.json").read_text())
    document["sections"][0]["rows"][0] = ["trial-000"]
    (copy / "study.json").write_text(json.dumps(document))
    with pytest.raises(ReportError, match=r"sections\[0\]\.rows\[0\]': must be a list of 2"):
        read_sections(copy)


def test_an_improved_agent_names_the_agent_it_was_improved_from(study, tmp_path):
    """study.json's improved_from: another agent of the study, by name; the comparison then says
    what guided training changed."""
    copy = tmp_path / "copy"
    shutil.copytree(study, copy)
    agents, parameters = read_study(copy)
    improved = [agents[0], dataclasses.replace(agents[1], improved_from="steer")]
    write_study(copy, improved, parameters)
    assert read_study(copy)[0][1].improved_from == "steer"
    comparison = compare_agents(load_agents(copy)[0])
    assert comparison.rows[1].improved_from == "steer"
    assert any(text.startswith("Guided training took steer from ") for text in comparison.summary)
    for wrong in ("nobody", "random"):
        document = json.loads((copy / "study.json").read_text())
        document["agents"][1]["improved_from"] = wrong
        (copy / "study.json").write_text(json.dumps(document))
        with pytest.raises(ReportError, match=r"agents\[1\]\.improved_from': .* not the name of"):
            read_study(copy)


def test_bad_study_folder(tmp_path):
    with pytest.raises(ReportError, match="not a study folder"):
        read_study(tmp_path)
    (tmp_path / "study.json").write_text('{"format": "other"}')
    with pytest.raises(ReportError, match="format"):
        read_study(tmp_path)


def _browser_or_skip():
    playwright = pytest.importorskip("playwright.sync_api")
    if not os.path.exists(CHROMIUM):
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed (.ci/run installs it)")
        pytest.skip("chromium is not installed")
    return playwright


def test_html_report_in_a_real_browser_offline(study, tmp_path):
    _browser_or_skip()
    shot = tmp_path / "report.png"
    seen = report_in_browser(study / "report.html", "#surface-lyapunov-0 canvas", shot)
    assert seen["errors"] == [] and seen["requests"] == []
    assert seen["surfaces"] == seen["plots"] == 4
    summary = seen["summary"]
    assert "verdict (strict)" in summary and "steer" in summary and "random" in summary
    assert 1 <= seen["conclusion"] <= 5
    table = seen["comparison"]
    assert "violation zones" in table and "steer" in table and "random" in table
    assert seen["nav"] == "fixed"
    assert len(seen["images"]) >= 8
    for natural, shown, alt in seen["images"]:  # every figure loaded, at the page's full width
        assert natural > 0 and shown >= 0.85 * seen["width"], alt
    assert seen["enlarged"] == 1
    pixels = np.asarray(Image.open(shot).convert("L"), float)
    assert pixels.std() > 10, "the surface screenshot is blank"


HOSTILE = ("<img src=x onerror=alert(1)>", "<script>window.pwned = 1</script>|[x](y)")


@pytest.fixture(scope="module")
def hostile_study(tmp_path_factory):
    """A study whose agents are named with markup, as a user's --name or folder name may be."""
    folder = tmp_path_factory.mktemp("hostile")
    scenario = Scenario.paper()
    result = analyze(SteerToTarget(scenario), scenario, grid_step=2.0, horizon=20)
    save_study(folder, dict.fromkeys(HOSTILE, result), {"command": "test"})
    write_report(folder)
    return folder


def test_names_are_escaped_in_both_reports(hostile_study):
    page = (hostile_study / "report.html").read_text()
    for name in HOSTILE:
        assert name not in page
    assert "&lt;img src=x onerror=alert(1)&gt;" in page
    assert "&lt;script&gt;window.pwned = 1&lt;/script&gt;" in page
    markdown = (hostile_study / "report.md").read_text()
    assert "\\<img src=x onerror=alert(1)\\>" in markdown
    assert re.search(r"(?<!\\)<(img|script)", markdown) is None  # every < is escaped
    assert "\\<script\\>" in markdown and "\\|\\[x\\](y)" in markdown
    header = next(line for line in markdown.splitlines() if line.startswith("| quantity |"))
    assert header.count(" | ") == 2  # one column per agent: the | in a name does not split


def test_names_do_not_run_in_a_browser(hostile_study):
    playwright = _browser_or_skip()
    with playwright.sync_playwright() as driver:
        browser = driver.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_context(offline=True).new_page()
        dialogs = []
        page.on("dialog", lambda dialog: (dialogs.append(dialog.message), dialog.dismiss()))
        page.goto((hostile_study / "report.html").as_uri())
        for surface in ("lyapunov-0", "increment-0", "lyapunov-1", "increment-1"):  # all drawn
            page.locator(f"#surface-{surface}").scroll_into_view_if_needed()
            page.wait_for_selector(f"#surface-{surface} canvas", timeout=30_000)
        assert dialogs == []
        assert page.evaluate("typeof window.pwned") == "undefined"
        assert page.locator("img[src='x']").count() == 0
        assert page.locator("nav a").nth(4).inner_text() == HOSTILE[0]
        browser.close()


def _study_with(tmp_path, study, change):
    copy = tmp_path / "copy"
    shutil.copytree(study, copy)
    document = json.loads((copy / "study.json").read_text())
    change(document["agents"])
    (copy / "study.json").write_text(json.dumps(document))
    return copy


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("analysis", "../elsewhere"),
        ("analysis", "/tmp"),
        ("trajectories", "agents/../../x.npz"),
        ("progress", "link/progress.csv"),
        ("analysis", 3),
    ],
)
def test_study_paths_must_lie_inside_the_study(study, tmp_path, key, value):
    elsewhere = tmp_path / "elsewhere"
    shutil.copytree(study / "agents" / "steer", elsewhere)
    copy = _study_with(tmp_path, study, lambda agents: agents[0].update({key: value}))
    (copy / "link").symlink_to(elsewhere)
    shutil.rmtree(copy / "figures")
    with pytest.raises(ReportError) as error:
        write_report(copy)
    message = str(error.value)
    assert "study.json" in message and f"key 'agents[0].{key}'" in message
    assert "\n" not in message
    assert not (copy / "figures").exists() and sorted(
        p.name for p in elsewhere.iterdir()
    ) == sorted(p.name for p in (study / "agents" / "steer").iterdir())


def test_duplicate_names_in_a_study_are_refused(study, tmp_path):
    copy = _study_with(tmp_path, study, lambda agents: agents[1].update(name=agents[0]["name"]))
    with pytest.raises(ReportError, match=r"agents\[1\]\.name.*distinct"):
        read_study(copy)


def test_the_figures_are_replaced_whole(study, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(study, copy)
    (copy / "figures" / "agents" / "gone").mkdir()
    (copy / "figures" / "stale.png").write_bytes(b"old")
    write_report(copy)
    assert not (copy / "figures" / "stale.png").exists()
    assert not (copy / "figures" / "agents" / "gone").exists()
    assert sorted(path.name for path in copy.iterdir() if path.name.startswith(".")) == []


def test_report_command_refuses_a_folder_that_is_not_a_study(tmp_path, capsys):
    from lyapunav.cli import main

    assert main(["report", str(tmp_path)]) == 2
    error = capsys.readouterr().err.strip()
    assert "not a study folder" in error and len(error.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []
