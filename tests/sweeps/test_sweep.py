"""``lyapunav sweep``: sweep files, their trials, a sweep run one trial after another and on a
local Ray, resumed after a trial was cut short, a failed trial that leaves the others, and the
sweep's report."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from lyapunav.cli import main
from lyapunav.errors import PresetError
from lyapunav.report.study import read_sections, read_study
from lyapunav.sweeps.report import write_sweep_report
from lyapunav.sweeps.spec import load_sweep, trials
from lyapunav.sweeps.sweep import rows, run_sweep

#: The module's fixtures are expensive: its tests run on one worker (conftest.py).
pytestmark = pytest.mark.shared_setup(cost=60)

#: Two trials of tiny runs (the small run of the other training tests).
TINY = """
name = "tiny"
presets = ["tuned"]
seeds = [0, 1]
steps = 400

[overrides]
"agent.experience_buffer_length" = 1000
"training.max_steps_per_episode" = 60

[space]
"agent.mini_batch_size" = [16, 32]

[analysis]
grid_step = 1.0
horizon = 30
"""


#: The module's sweep: the two trials, and a third that fails (a batch size that is no number).
SWEEP = TINY.replace("[16, 32]", '[16, 32, "sixteen"]')


def sweep_file(folder: Path, text: str = SWEEP) -> Path:
    path = folder / "sweep.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sweep")
    out = folder / "out"
    return run_sweep(sweep_file(folder), out, serial=True), out, folder


def test_a_grid_expands_to_every_combination_and_a_random_search_to_its_draws(tmp_path):
    text = TINY.replace('presets = ["tuned"]', 'presets = ["tuned", "td3"]')
    text = text.replace("[16, 32]", '[16, 32, 64]\n"agent.discount_factor" = [0.99, 0.995]')
    grid = trials(load_sweep(sweep_file(tmp_path, text)))
    assert len(grid) == 2 * 3 * 2 and len({json.dumps(t.to_dict()) for t in grid}) == 12
    assert [trial.name for trial in grid[:2]] == ["trial-000", "trial-001"]
    assert all(trial.overrides["agent.experience_buffer_length"] == 1000 for trial in grid)
    random = text.replace(
        'name = "tiny"', 'name = "tiny"\nsearch = "random"\nsamples = 5\nseed = 3'
    )
    drawn = trials(load_sweep(sweep_file(tmp_path, random)))
    assert len(drawn) == 5 and drawn == trials(load_sweep(sweep_file(tmp_path, random)))
    assert {trial.preset for trial in drawn} <= {"tuned", "td3"}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (('name = "tiny"', 'name = "tiny"\nbogus = 1'), "bogus.*unknown key"),
        (('name = "tiny"', 'name = "tiny"\nsearch = "random"'), "a random search needs samples"),
        (("[16, 32]", "[]"), "'agent.mini_batch_size' has no values"),
        (("seeds = [0, 1]", "seeds = [1, 1]"), "seeds must be distinct"),
        (("grid_step = 1.0", "grid_step = -1.0"), "grid_step"),
    ],
)
def test_a_bad_sweep_file_is_one_line_naming_the_key(tmp_path, change, message, capsys):
    path = sweep_file(tmp_path, TINY.replace(*change))
    with pytest.raises(PresetError, match=message) as error:
        load_sweep(path)
    assert str(path) in str(error.value) and "\n" not in str(error.value)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--serial"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_every_trial_is_trained_judged_and_listed(serial):
    document, out, _ = serial
    statuses = [entry["status"] for entry in document["trials"]]
    assert statuses == ["finished", "finished", "failed"]  # the failure stopped nothing
    assert "mini_batch_size" in document["trials"][2]["error"]
    for entry in document["trials"][:2]:
        result = entry["result"]
        assert result["seeds"] == [0, 1] and len(result["agents"]) == 2
        run = json.loads((out / "trials" / result["name"] / "run" / "run.json").read_text())
        assert run["seeds"] == [0, 1]  # one population, one program
        size = entry["trial"]["overrides"]["agent.mini_batch_size"]
        assert run["preset"]["agent"]["mini_batch_size"] == size
        names = [agent["name"] for agent in result["agents"]]
        assert result["best"]["name"] in names
        for agent in result["agents"]:  # each judged on the sweep's grid
            judged = out / "trials" / result["name"] / "judged" / agent["name"].split("/")[1]
            analysis = json.loads((judged / "analysis.json").read_text())
            assert analysis["parameters"]["grid_step"] == 1.0
            assert analysis["parameters"]["horizon"] == 30
    table = rows(document)
    assert [row["trial"] for row in table][2] == "trial-002"  # the failed one last
    assert {row["trial"] for row in table[:2]} == {"trial-000", "trial-001"}
    assert all(set(row["overrides"]) == {"agent.mini_batch_size"} for row in table)
    assert json.loads((out / "sweep.json").read_text())["trials"] == document["trials"]


def test_resume_keeps_finished_trials_and_finishes_a_cut_short_one(serial, tmp_path):
    document, out, folder = serial
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    kept = copy / "trials" / "trial-000" / "trial.json"
    kept_time = os.stat(kept).st_mtime_ns
    cut = copy / "trials" / "trial-001"
    (cut / "trial.json").unlink()  # killed after its training, before its judging was written
    shutil.rmtree(cut / "judged")
    again = run_sweep(sweep_file(folder), copy, resume=True, serial=True)
    assert os.stat(kept).st_mtime_ns == kept_time
    before, after = document["trials"][1]["result"], again["trials"][1]["result"]
    assert after["best"]["violating"] == before["best"]["violating"]
    assert after["agents"] == [
        {**agent, "path": agent["path"].replace(str(out), str(copy))} for agent in before["agents"]
    ]
    # a sweep file that expands otherwise is refused, and a used folder without --resume
    other = sweep_file(tmp_path, TINY.replace("[16, 32]", "[16, 64]"))
    with pytest.raises(PresetError, match="expands to other trials"):
        run_sweep(other, copy, resume=True, serial=True)
    with pytest.raises(PresetError, match="not empty"):
        run_sweep(sweep_file(folder), copy, serial=True)


def test_the_report_lists_every_trial_and_compares_the_best(serial, tmp_path):
    document, out, _ = serial
    table = rows(document)
    agents, parameters = read_study(out)
    best = [row["agent"] for row in table if row["status"] == "finished"]
    assert [agent.name for agent in agents] == best  # compare = 4: every finished trial
    assert parameters["command"] == "sweep"
    for agent in agents:  # the trials' own analyses and curves, not copies
        assert agent.analysis.startswith("trials/") and agent.progress.endswith("progress.csv")
    comparison = json.loads((out / "comparison.json").read_text())
    assert [row["name"] for row in comparison["agents"]] == best
    (section,) = read_sections(out)
    assert [row[0] for row in section.rows] == [row["trial"] for row in table]
    assert section.header[2] == "agent.mini_batch_size"
    report = (out / "report.md").read_text()
    for row in table:
        assert row["trial"] in report
    assert report.index("## Sweep") < report.index("## Training")
    html = (out / "report.html").read_text()
    assert "href='#sweep'" in html and "failed: " in html
    assert str(out) not in html  # no path of this machine
    # compare = 1: the best trial alone
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    one = json.loads((copy / "sweep.json").read_text())
    html_path = write_sweep_report(copy, one, rows(one), compare=1)
    assert html_path == copy / "report.html"
    assert [agent.name for agent in read_study(copy)[0]] == best[:1]


def test_the_same_sweep_on_a_local_ray_gives_the_same_figures(serial, tmp_path, capsys):
    ray = pytest.importorskip("ray")
    document, _, folder = serial
    out = tmp_path / "ray"
    try:
        assert main(["sweep", str(sweep_file(folder)), "--out", str(out), "--quiet"]) == 0
    finally:
        ray.shutdown()
    on_ray = json.loads((out / "sweep.json").read_text())
    statuses = [entry["status"] for entry in on_ray["trials"]]
    assert statuses == ["finished", "finished", "failed"]
    assert "mini_batch_size" in on_ray["trials"][2]["error"]
    for ours, theirs in zip(on_ray["trials"][:2], document["trials"][:2], strict=True):
        assert ours["result"]["best"]["violating"] == theirs["result"]["best"]["violating"]
        assert ours["result"]["best"]["goal_share"] == theirs["result"]["best"]["goal_share"]
    printed = capsys.readouterr().out.replace("\n", "")
    assert f"wrote {out / 'sweep.json'}" in printed and (out / "report.html").is_file()
