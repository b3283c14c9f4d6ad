"""Figures: every figure of the analysis renders, as PNG and SVG, from a result."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure

from lyapunav import Scenario, analyze, simulate
from lyapunav.plots import (
    ANALYSIS_FIGURES,
    MapRenderer,
    increment_regions_figure,
    outcome_figure,
    save_figure,
    scenario_figure,
    surface_figure,
    trajectories_figure,
    trajectory_values_figure,
    violations_figure,
    write_analysis_figures,
)
from lyapunav.plots.analysis import worst_violations
from lyapunav.plots.comparison import sign_codes
from lyapunav.plots.grids import interest_range
from lyapunav.policies import SteerToTarget

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def unstable():
    return analyze(SteerToTarget(), Scenario.paper(), grid_step=1.0, horizon=60)


@pytest.fixture(scope="module")
def trajectories():
    starts = [[2.0, 12.0, 0.0], [3.0, 3.0, 0.0], [13.0, 2.0, 0.0]]
    return simulate(SteerToTarget(), starts, 120)


def test_every_analysis_figure_is_written(unstable, trajectories, tmp_path):
    written = write_analysis_figures(unstable, tmp_path, trajectories)
    names = sorted(path.stem for path in written)
    assert names == sorted([*ANALYSIS_FIGURES, "trajectories", "trajectory_values"])
    for path in written:
        assert path.read_bytes()[:8] == PNG, path


def test_svg_on_request(unstable, tmp_path):
    path = save_figure(violations_figure(unstable), tmp_path / "violations.svg")
    assert "<svg" in path.read_text()[:1000]
    with pytest.raises(ValueError, match="format"):
        write_analysis_figures(unstable, tmp_path, suffix=".jpg")


@pytest.mark.parametrize("quantity", ["lyapunov", "increment"])
@pytest.mark.parametrize("clip_peak", [False, True])
def test_surfaces(unstable, quantity, clip_peak):
    figure = surface_figure(unstable, quantity, clip_peak=clip_peak)
    assert isinstance(figure, Figure)
    if clip_peak:
        low, high = figure.axes[0].get_zlim()
        assert low >= -1.1 * unstable.max_reward
        assert high >= np.nanmax(np.where(unstable.counted, unstable.lyapunov_increment, -np.inf))
    with pytest.raises(ValueError, match="quantity"):
        surface_figure(unstable, "reward")


def test_region_outcome_and_trajectory_figures(unstable, trajectories):
    for figure in (
        increment_regions_figure(unstable),
        outcome_figure(unstable),
        trajectories_figure(trajectories),
        trajectory_values_figure(trajectories),
    ):
        assert isinstance(figure, Figure)
    legend = trajectories_figure(trajectories).axes[0].get_legend().get_texts()
    labels = " ".join(text.get_text() for text in legend)
    assert "collision (1)" in labels and "reached the goal (2)" in labels


def test_violations_are_labelled_worst_first_and_apart(unstable):
    picked = worst_violations(unstable, 5)
    values = [unstable.lyapunov_increment[row, column] for row, column in picked]
    assert values == sorted(values, reverse=True)
    assert values[0] == pytest.approx(unstable.zones[0].worst_increment)
    points = np.array([(unstable.x[c], unstable.y[r]) for r, c in picked])
    gaps = np.linalg.norm(points[:, None] - points[None], axis=-1)[np.triu_indices(len(points), 1)]
    assert np.all(gaps >= 0.12 * 14 - 1e-9)
    labels = [text.get_text() for text in violations_figure(unstable, labels=3).axes[0].texts]
    assert sum(label.startswith("#") for label in labels) == 3
    assert any(f"Z {values[0]:.4g}" in label for label in labels)


def test_a_stable_result_has_an_empty_violation_figure(open_field):
    stable = analyze(SteerToTarget(open_field), open_field, grid_step=2.0, horizon=200)
    assert stable.stable
    figure = violations_figure(stable)
    assert "No counted start" in figure.axes[0].get_title()


def test_interest_range_floors_delta_l_at_minus_max_reward():
    values = np.array([-1e12, -50.0, -1.0, 2.0])
    counted = np.ones(4, bool)
    low, high = interest_range(values, counted, floor=-100.0)
    assert -110.0 < low < -95.0 and high > 2.0
    assert interest_range(values, np.zeros(4, bool)) == (-1.0, 1.0)


def test_map_figures_still_work(paper, tmp_path):
    assert save_figure(scenario_figure(paper), tmp_path / "map.png").read_bytes()[:8] == PNG
    renderer = MapRenderer(paper)
    frame = renderer.frame(np.array([[1.0, 1.0, 0.0], [2.0, 2.0, 0.0]]), np.array([2.0, 2, 0]))
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8


def test_the_sign_map_shows_the_counted_infeasible_starts_under_paper(paper):
    strict = analyze(SteerToTarget(paper), paper, grid_step=2.0, horizon=20)
    counted = analyze(SteerToTarget(paper), paper, grid_step=2.0, horizon=20, conventions="paper")
    assert (sign_codes(strict)[strict.infeasible] == 3).all()
    codes = sign_codes(counted)
    assert not (codes == 3).any()
    np.testing.assert_array_equal(codes == 1, counted.violating)
