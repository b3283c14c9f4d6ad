"""Readable figures (issue 17): bounded height axes where L and Delta L reach 1e11 near the
target, colour scales centred on 0 for Delta L, labels that do not overlap, distinct colours,
deduplicated counterexamples and a horizon profile readable at n = 1, N/4, N/2 and N."""

from __future__ import annotations

import dataclasses
import itertools

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib import colors

from lyapunav import Scenario, analyze, simulate
from lyapunav.plots.analysis import (
    ZONE_LABELS,
    increment_regions_figure,
    surface_figure,
    violations_figure,
)
from lyapunav.plots.beyond import (
    counterexamples_figure,
    distinct_counterexamples,
    holding_share_figure,
    key_horizons,
    stable_horizon_figure,
)
from lyapunav.plots.grids import (
    DIVERGING,
    SEQUENTIAL,
    SymLog,
    cell_size,
    colour_style,
    label_box,
    place_label,
)
from lyapunav.plots.trajectories import distinct_colours, trajectory_values_figure
from lyapunav.policies import SteerToTarget
from lyapunav.report.figures import plotly_colours, surface_html


@pytest.fixture(scope="module")
def result():
    """A grid through the target (L = -5e12 there) with the horizon profile and a
    counterexample search (which returns near-identical starts)."""
    return analyze(
        SteerToTarget(),
        Scenario.paper(),
        grid_step=1.0,
        horizon=60,
        horizon_profile=True,
        counterexamples=64,
    )


@pytest.fixture(scope="module")
def many_zones(result):
    """The result with isolated violating starts every other row and column: many zones."""
    rows, columns = np.indices(result.value_start.shape)
    spots = (rows % 2 == 0) & (columns % 2 == 0) & result.counted
    rise = np.where(spots, 0.1 + (rows * 7 + columns * 3) % 11 / 10, -1.0)
    return dataclasses.replace(result, value_end=result.value_start - rise)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _boxes(figure):
    figure.draw_without_rendering()
    renderer = figure.canvas.get_renderer()
    return [label_box(text, renderer) for text in figure.axes[0].texts]


def test_the_whole_area_increment_surface_has_a_bounded_symlog_axis(result):
    feasible = result.lyapunov_increment[~result.infeasible]
    assert np.nanmin(feasible) < -1e9  # s_n near the target: 1 / dist_target^2
    saved = result.lyapunov_increment.copy()
    axes = surface_figure(result, "increment").axes[0]
    low, high = axes.get_zlim()
    assert -20 < low < 0 < high < 20
    assert "symlog" in axes.get_zlabel()
    labels = [label.get_text() for label in axes.get_zticklabels()]
    assert "0" in labels and any(label.startswith("-1e") for label in labels)
    np.testing.assert_array_equal(result.lyapunov_increment, saved)


def test_the_whole_area_lyapunov_surface_is_clipped_at_minus_max_reward(result):
    assert np.nanmin(result.lyapunov[~result.infeasible]) < -1e9  # the start on the target
    axes = surface_figure(result, "lyapunov").axes[0]
    low, high = axes.get_zlim()
    assert low >= -1.05 * result.max_reward and high <= 1.05 * result.max_reward
    assert "clipped to [-100," in axes.get_zlabel()


def test_symlog_is_linear_near_zero_and_logarithmic_beyond():
    scale = SymLog(1.0)
    np.testing.assert_allclose(
        scale.forward([-1e11, -10.0, -0.5, 0.0, 0.5, 1e4]), [-12, -2, -0.5, 0, 0.5, 5]
    )
    positions, labels = scale.ticks(-3e11, 9e4)
    assert "0" in labels and labels[0] == "-1e11" and labels[-1] == "1e4"
    assert np.all(np.diff(positions) >= 1.0)  # no two ticks crowd
    assert SymLog.of(np.array([0.3, -2.0, 1.5, np.nan, -1e11])).linthresh == 1.0


@pytest.mark.parametrize("clip_peak", [False, True])
def test_increment_surfaces_are_diverging_and_centred_on_zero(result, clip_peak):
    surface = surface_figure(result, "increment", clip_peak=clip_peak).axes[0].collections[0]
    assert surface.cmap.name == DIVERGING
    assert surface.norm(0.0) == pytest.approx(0.5)


def test_increment_maps_are_centred_on_zero(result, many_zones):
    images = [*increment_regions_figure(result).axes[0].images]
    images += increment_regions_figure(result).axes[1].images
    images += violations_figure(many_zones).axes[0].images
    for image in images:
        assert image.cmap.name == DIVERGING
        assert image.norm(0.0) == pytest.approx(0.5)


@pytest.mark.parametrize("low, high", [(-105.0, 1.3), (0.0, 1.3), (-5.0, -1.0), (-100.0, 99.0)])
def test_signed_colour_scales_are_diverging_and_centred_on_zero(low, high):
    for quantity in ("increment", "lyapunov") if low < 0 < high else ("increment",):
        style = colour_style(quantity, low, high)
        assert style["cmap"] == DIVERGING and style["norm"](0.0) == pytest.approx(0.5)
        if low < 0:  # each sign scaled to its own end
            assert style["norm"](low) == pytest.approx(0.0)
        if high > 0:
            assert style["norm"](high) == pytest.approx(1.0)
    assert colour_style("lyapunov", 1.0, 99.0)["cmap"] == SEQUENTIAL  # L > 0: one-signed


def test_the_plotly_increment_surface_is_white_at_zero_and_says_it_is_clipped(result):
    scale = plotly_colours("increment", -105.0, 1.3)
    centre = colors.to_hex(plt.get_cmap(DIVERGING)(0.5))
    at_zero = [colour for position, colour in scale["colorscale"] if position == 105.0 / 106.3]
    assert at_zero == [centre]
    assert scale["colorscale"][0][1] == colors.to_hex(plt.get_cmap(DIVERGING)(0.0))
    assert scale["colorscale"][-1][1] == colors.to_hex(plt.get_cmap(DIVERGING)(1.0))
    html = surface_html(result, "increment", "surface")
    assert centre in html and "Delta L (clipped to [" in html


def test_no_two_violation_labels_overlap_with_many_zones(many_zones):
    assert len(many_zones.zones) > 30
    figure = violations_figure(many_zones)
    boxes = _boxes(figure)
    assert not any(a.overlaps(b) for a, b in itertools.combinations(boxes, 2))
    texts = [text.get_text() for text in figure.axes[0].texts]
    zone_labels = [text for text in texts if text.startswith("zone ")]
    assert 0 < len(zone_labels) <= ZONE_LABELS
    listed = [text for text in texts if text.startswith("zones boxed, not labelled")]
    assert len(listed) == 1 and "smaller zones not boxed" in listed[0]
    assert "each" in listed[0]  # a run of same-sized zones as one range: "6-20: 1 cell each"


def test_a_label_that_fits_nowhere_is_dropped():
    figure, axes = plt.subplots(figsize=(3, 3))
    axes.set_xlim(0, 1)
    axes.set_ylim(0, 1)
    figure.draw_without_rendering()
    taken = []
    placed = [
        place_label(axes, "a long label\nof two lines", [(0.5, 0.5)], taken) for _ in range(12)
    ]
    assert placed[0] is not None and placed[-1] is None
    assert len(taken) == sum(label is not None for label in placed)
    assert not any(a.overlaps(b) for a, b in itertools.combinations(taken, 2))
    plt.close(figure)


def test_trajectories_have_distinct_colours_and_a_clipped_l_axis():
    starts = [[x, y, 0.0] for x in (2.0, 6.0, 10.0) for y in (2.0, 7.0, 11.5, 13.0)]
    figure = trajectory_values_figure(simulate(SteerToTarget(), starts, 120))
    reward_axes, lyapunov_axes = figure.axes
    lines = [line for line in lyapunov_axes.get_lines() if len(line.get_xdata()) > 2]
    assert len(lines) == 12
    assert len({colors.to_hex(line.get_color()) for line in lines}) == 12
    assert lyapunov_axes.get_ylim()[0] >= -1.05 * 100
    assert lyapunov_axes.get_yticklabels()[0].get_text() == "<= -100"
    for count in (5, 15, 40):
        assert len({colors.to_hex(colour) for colour in distinct_colours(count)}) == count


def test_the_counterexamples_drawn_are_a_grid_cell_apart(result):
    found = result.counterexamples
    picked = distinct_counterexamples(result)
    assert 0 < len(picked) < len(found.counterexamples)  # near-identical starts left out
    axes = counterexamples_figure(result).axes[0]
    starts = np.array(
        [line.get_xydata()[0] for line in axes.get_lines() if line.get_markersize() == 3]
    )
    assert len(starts) == len(picked)
    gaps = np.linalg.norm(starts[:, None] - starts[None], axis=-1)[np.triu_indices(len(starts), 1)]
    assert np.all(gaps >= cell_size(result) - 1e-9)
    legend = [text.get_text() for text in axes.get_legend().get_texts()]
    assert len(legend) == len(set(legend)) and "path from its start" in legend
    assert all(
        label == "path from its start" or label.startswith(("end: ", "path that"))
        for label in legend
    )


def test_the_horizon_profile_is_marked_at_the_horizons_that_matter(result):
    assert key_horizons(200) == [1, 50, 100, 200] and key_horizons(1) == [1]
    axes = holding_share_figure(result).axes[0]
    assert axes.get_xscale() == "log"
    assert [int(tick) for tick in axes.get_xticks() if 1 <= tick <= 60] == [1, 15, 30, 60]
    low, high = axes.get_ylim()
    assert 0 < low <= 100 * np.nanmin(result.profile.share) - 5 and high > 100
    assert any(text.get_text().endswith("%") for text in axes.texts)
    figure = stable_horizon_figure(result)
    assert isinstance(figure.axes[0].images[0].norm, colors.LogNorm)
    assert [int(tick) for tick in figure.axes[1].get_yticks()] == [1, 15, 30, 60]
