"""Saved analyses: the round trip, the sha256 of the grids, damaged folders refused clearly."""

from __future__ import annotations

import json

import numpy as np
import pytest
from rich.console import Console

from lyapunav import analyze, load_analysis
from lyapunav.analysis.compare import compare_analyses
from lyapunav.analysis.result import LyapunovAnalysis
from lyapunav.analysis.store import GRIDS_NAME, JSON_NAME
from lyapunav.cli.analyze import summary_table
from lyapunav.errors import AnalysisError, LyapunavError
from lyapunav.policies import SteerToTarget
from lyapunav.rollout import GOAL


def test_save_and_load_round_trip(paper_coarse, tmp_path):
    folder = paper_coarse.save(tmp_path / "result")
    assert sorted(path.name for path in folder.iterdir()) == [JSON_NAME, GRIDS_NAME]
    loaded = load_analysis(folder)
    for name, array in paper_coarse.grids().items():
        np.testing.assert_array_equal(loaded.grids()[name], array, err_msg=name)
    assert loaded.statistics == paper_coarse.statistics
    assert loaded.zones == paper_coarse.zones
    assert loaded.parameters == paper_coarse.parameters
    assert loaded.scenario.to_dict() == paper_coarse.scenario.to_dict()
    assert loaded.verdict == paper_coarse.verdict
    document = json.loads((folder / JSON_NAME).read_text())
    assert document["verdict"] == "unstable" and document["parameters"]["horizon"] == 50
    assert document["zones"][0]["worst_increment"] == paper_coarse.zones[0].worst_increment
    assert LyapunovAnalysis.load(folder / JSON_NAME).verdict == paper_coarse.verdict


def _tamper_json(folder, change):
    path = folder / JSON_NAME
    document = json.loads(path.read_text())
    change(document)
    path.write_text(json.dumps(document))


def _old_grids(folder, data: bytes = b"", **arrays):
    """Replace analysis.npz by ``data`` or ``arrays`` in a file without the sha256 (as written
    before analysis.json recorded it), so that the checks of the grids themselves are reached."""
    if arrays:
        np.savez(folder / GRIDS_NAME, **arrays)
    else:
        (folder / GRIDS_NAME).write_bytes(data)
    _tamper_json(folder, lambda document: document.pop("grids_sha256"))


@pytest.mark.parametrize(
    ("damage", "match"),
    [
        (lambda f: (f / JSON_NAME).unlink(), "missing"),
        (lambda f: (f / GRIDS_NAME).unlink(), "missing"),
        (lambda f: (f / JSON_NAME).write_text("{"), "not valid JSON"),
        (lambda f: _tamper_json(f, lambda d: d.update(format="other")), "format"),
        (lambda f: _tamper_json(f, lambda d: d.update(format_version=9)), "version"),
        (lambda f: _tamper_json(f, lambda d: d.pop("scenario")), "scenario"),
        (lambda f: _tamper_json(f, lambda d: d["statistics"].update(counted=1)), "belong"),
        (lambda f: (f / GRIDS_NAME).write_bytes(b"PK\x03\x04 truncated"), "npz.*sha256"),
        (lambda f: _old_grids(f, b"PK\x03\x04 truncated"), "npz"),
        (lambda f: _old_grids(f, x=np.arange(3.0)), "missing"),
        (lambda f: _old_grids(f, x=np.array([object()])), "npz"),
        (lambda f: _tamper_json(f, lambda d: d.update(grids_sha256=3)), "grids_sha256"),
    ],
)
def test_damaged_analysis_folders_give_clear_errors(paper_coarse, tmp_path, damage, match):
    folder = paper_coarse.save(tmp_path / "result")
    damage(folder)
    with pytest.raises(AnalysisError, match=match) as error:
        load_analysis(folder)
    assert "\n" not in str(error.value)


def test_analysis_json_records_the_sha256_of_the_grids(paper_coarse, tmp_path):
    import hashlib

    folder = paper_coarse.save(tmp_path / "result")
    digest = json.loads((folder / JSON_NAME).read_text())["grids_sha256"]
    assert digest == hashlib.sha256((folder / GRIDS_NAME).read_bytes()).hexdigest()


def test_swapped_grids_of_two_analyses_are_refused(paper_coarse, tmp_path):
    """The sha256 refuses a pair of files that do not belong together, before any count."""
    first = paper_coarse.save(tmp_path / "first")
    second = analyze(SteerToTarget(), grid_step=1.0, horizon=50, theta0=0.5).save(
        tmp_path / "second"
    )
    grids = {
        name: (folder / GRIDS_NAME).read_bytes() for name, folder in [("a", first), ("b", second)]
    }
    (first / GRIDS_NAME).write_bytes(grids["b"])
    (second / GRIDS_NAME).write_bytes(grids["a"])
    for folder in (first, second):
        with pytest.raises(AnalysisError, match="sha256") as error:
            load_analysis(folder)
        message = str(error.value)
        assert str(folder / GRIDS_NAME) in message and "\n" not in message


def test_an_analysis_without_the_sha256_still_loads(paper_coarse, tmp_path):
    folder = paper_coarse.save(tmp_path / "result")
    _tamper_json(folder, lambda document: document.pop("grids_sha256"))
    assert load_analysis(folder).statistics == paper_coarse.statistics


def test_shape_mismatch_in_the_grids_is_reported(paper_coarse, tmp_path):
    folder = paper_coarse.save(tmp_path / "result")
    grids = dict(paper_coarse.grids())
    grids["lyapunov"] = grids["lyapunov"][:-1]
    _old_grids(folder, **grids)
    with pytest.raises(AnalysisError, match="lyapunov.*shape"):
        load_analysis(folder)


def _as_version_2(folder) -> None:
    """Rewrite a saved analysis as format version 2 wrote it: no conventions, no outcome rule,
    no ``reached`` (and no sha256, since the grids change)."""
    path = folder / JSON_NAME
    document = json.loads(path.read_text())
    document["format_version"] = 2
    for key in ("conventions", "outcome_rule", "grids_sha256"):
        document.pop(key)
    for key in ("conventions", "outcome_rule"):
        document["parameters"].pop(key)
    for key in ("reached", "reached_share_of_feasible"):
        document["statistics"].pop(key)
    path.write_text(json.dumps(document))
    grids = dict(np.load(folder / GRIDS_NAME))
    grids.pop("reached"), grids.pop("heading_reached")
    np.savez(folder / GRIDS_NAME, **grids)


def test_a_version_2_analysis_loads_and_says_it_uses_the_old_rule(tmp_path):
    swept = analyze(SteerToTarget(), grid_step=2.0, horizon=20, headings=2)
    folder = swept.save(tmp_path / "old")
    _as_version_2(folder)
    loaded = load_analysis(folder)
    assert loaded.parameters["conventions"] == "strict" and loaded.conventions == "strict"
    assert loaded.parameters["outcome_rule"] == "goal-first" == loaded.outcome_rule
    np.testing.assert_array_equal(loaded.reached_goal, loaded.outcome == GOAL)
    np.testing.assert_array_equal(loaded.headings.reached, loaded.headings.outcome == GOAL)
    assert loaded.statistics["counted"] == swept.statistics["counted"]
    assert loaded.summary()["outcome_rule"]["name"] == "goal-first"
    console = Console(width=200, record=True)
    console.print(summary_table(loaded))
    assert "goal-first: goal if it came within the goal radius" in console.export_text()
    with pytest.raises(LyapunavError, match="outcome rule is 'ended' but old's is 'goal-first'"):
        compare_analyses([loaded, swept], ["old", "new"])
    # saved again, it is a version 3 file that keeps saying so
    again = load_analysis(loaded.save(tmp_path / "again"))
    assert again.outcome_rule == "goal-first" and again.conventions == "strict"
