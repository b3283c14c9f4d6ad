"""Figures of a Lyapunov analysis (Sec. 3, Figures 10-13 and 15-19), functions of the result.

Infeasible starts (in collision or outside the area at s_0) are left blank everywhere: L and
Delta L mean nothing there. The "clipped" figures also leave out the target peak (L <= 0) and
clip the colour and height range to the counted starts' values (the largest kept, so that every
violation stays visible; Delta L no lower than -MaxReward), as the enlargements of Figures 11, 12,
16 and 17. Over the whole area the target's 1 / dist_target^2 (Eq. 13) takes L to -5e12 and
Delta L to -3e11: the whole-area surfaces clip L at -MaxReward and draw Delta L on a
symmetric-log axis, and every signed quantity is coloured on a diverging map centred on 0
(:mod:`lyapunav.plots.grids`). The saved values are not changed, only drawn.
"""

from __future__ import annotations

import textwrap
from collections.abc import Callable, Collection
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import colors
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Rectangle
from matplotlib.transforms import Bbox

from lyapunav.plots.beyond import beyond_figures
from lyapunav.plots.grids import (
    SymLog,
    colour_style,
    finite_range,
    half_cells,
    interest_range,
    map_image,
    outline_cells,
    place_label,
    signed_colorbar,
)
from lyapunav.plots.maps import FIGURE_FORMATS, draw_scenario, save_figure
from lyapunav.plots.trajectories import (
    OUTCOME_STYLE,
    trajectories_figure,
    trajectory_values_figure,
)
from lyapunav.rollout import OUTCOMES
from lyapunav.trajectories import Trajectories

if TYPE_CHECKING:
    from lyapunav.analysis.result import LyapunovAnalysis
    from lyapunav.analysis.zones import Zone

#: Largest number of grid points per axis drawn in a 3-D surface (larger grids are strided).
SURFACE_POINTS = 161
#: Violation zones boxed in Figure 19 (the largest), and of them labelled (the others listed).
ZONE_BOXES = 20
ZONE_LABELS = 5
_WORST_STYLE = {
    "fontsize": 6.5,
    "bbox": {"boxstyle": "round,pad=0.2", "facecolor": "lightyellow", "alpha": 0.85},
}
_ZONE_STYLE = {
    "fontsize": 7,
    "color": "purple",
    "bbox": {"boxstyle": "round,pad=0.2", "facecolor": "white", "alpha": 0.8, "linewidth": 0},
}

_QUANTITIES = {
    "lyapunov": ("L = MaxReward - reward(s0)", "L"),
    "increment": ("Delta_n L = reward(s0) - reward(s_n)", "Delta L"),
}


def _values(result: LyapunovAnalysis, quantity: str) -> np.ndarray:
    if quantity not in _QUANTITIES:
        raise ValueError(f"quantity must be one of {', '.join(_QUANTITIES)}, got {quantity!r}")
    return result.lyapunov if quantity == "lyapunov" else result.lyapunov_increment


def _label(result: LyapunovAnalysis, quantity: str) -> str:
    text, _ = _QUANTITIES[quantity]
    if result.parameters.get("value") == "critic":
        text = text.replace("reward", "V")
    return text


def _floor(result: LyapunovAnalysis, quantity: str) -> float | None:
    return -result.max_reward if quantity == "increment" else None


class _SurfaceAxis(NamedTuple):
    """What a surface draws: the heights, their range, the axis label and, on a symmetric-log
    axis, the ticks (drawn positions, value labels)."""

    heights: np.ndarray
    low: float
    high: float
    label: str
    ticks: tuple[np.ndarray, list[str]] | None = None


def _clipped(values: np.ndarray, low: float, high: float, name: str) -> _SurfaceAxis:
    label = f"{name} (clipped to [{low:.4g}, {high:.4g}])"
    return _SurfaceAxis(np.clip(values, low, high), low, high, label)


def _surface_axis(result: LyapunovAnalysis, quantity: str, clip_peak: bool) -> _SurfaceAxis:
    """The heights of a surface. ``clip_peak``: clipped to the counted starts' range of
    interest. Else over the whole area, where the target's 1 / dist_target^2 (Eq. 13) takes L
    to -5e12 and Delta L to -3e11 and a linear axis flattens the rest to one plane: L clipped at
    -MaxReward (lower is the target peak only), Delta L on a symmetric-log axis (it is that
    large at either sign, s_0 or s_n near the target)."""
    values = np.where(result.infeasible, np.nan, _values(result, quantity))
    name = _QUANTITIES[quantity][1]
    if clip_peak:
        low, high = interest_range(values, result.counted, _floor(result, quantity))
        return _clipped(np.where(result.peak, np.nan, values), low, high, name)
    low, high = finite_range(values)
    if quantity == "lyapunov":
        return _clipped(values, min(max(low, -result.max_reward), high), high, name)
    scale = SymLog.of(values)
    positions, labels = scale.ticks(low, high)
    drawn_low = min(float(scale.forward(low)), positions[0])
    drawn_high = max(float(scale.forward(high)), positions[-1])
    heights = scale.forward(values)
    return _SurfaceAxis(heights, drawn_low, drawn_high, scale.label(name), (positions, labels))


def surface_figure(
    result: LyapunovAnalysis, quantity: str = "lyapunov", clip_peak: bool = False
) -> Figure:
    """The surface of L (Figures 10a, 15a) or of Delta_n L (Figures 10b, 15b) over the area: L
    clipped at -MaxReward, Delta L on a symmetric-log height axis (both reach 1e11 and more near
    the target, Eq. 13; the axis label says which), coloured on a diverging map centred on 0.

    ``clip_peak``: leave out the target peak and clip to the counted starts' range of interest,
    on a linear axis (Figures 11, 12, 16, 17).
    """
    axis = _surface_axis(result, quantity, clip_peak)
    stride = max(1, -(-max(axis.heights.shape) // SURFACE_POINTS))
    grid_x, grid_y = np.meshgrid(result.x[::stride], result.y[::stride])
    figure = plt.figure(figsize=(8, 6))
    axes = figure.add_subplot(projection="3d")
    surface = axes.plot_surface(
        grid_x,
        grid_y,
        axis.heights[::stride, ::stride],
        linewidth=0,
        antialiased=False,
        **colour_style(quantity, axis.low, axis.high),
    )
    axes.set_zlim(axis.low, axis.high)
    axes.set_xlabel("x [m]")
    axes.set_ylabel("y [m]")
    axes.set_zlabel(axis.label, labelpad=12)
    bar = figure.colorbar(surface, ax=axes, shrink=0.6, pad=0.12, label=axis.label)
    if axis.ticks is not None:
        positions, labels = axis.ticks
        axes.set_zticks(positions, labels=labels)
        bar.set_ticks(positions, labels=labels)
    what = "target peak left out, clipped to the counted range" if clip_peak else "whole area"
    axes.set_title(f"{_label(result, quantity)}\n({what}; n = {result.parameters['horizon']})")
    return figure


def increment_regions_figure(result: LyapunovAnalysis) -> Figure:
    """Figures 13 and 18: (a) the starts with Delta_n L >= 0 (Eq. 19 broken), (b) those with
    Delta_n L < 0, among the counted starts, each half of the diverging map of Delta L (white at
    0); the target peak and infeasible starts are blank."""
    increment = result.lyapunov_increment
    counted = result.counted
    figure, (positive_axes, negative_axes) = plt.subplots(1, 2, figsize=(13, 5.5))
    breaking = counted & ~(increment < 0)
    positive = np.where(breaking, increment, np.nan)
    high = max(finite_range(positive)[1], 1e-9) if breaking.any() else 1.0
    image = map_image(positive_axes, result, positive, **colour_style("increment", 0.0, high))
    outline_cells(positive_axes, result, breaking)
    signed_colorbar(figure, image, positive_axes, 0.0, high, "Delta L >= 0")
    positive_axes.set_title(f"(a) Delta_n L >= 0: {int(breaking.sum())} starts")
    holding = counted & (increment < 0)
    negative = np.where(holding, increment, np.nan)
    low, _ = interest_range(negative, holding, -result.max_reward)
    image = map_image(
        negative_axes,
        result,
        np.clip(negative, low, 0.0),
        **colour_style("increment", min(low, -1e-9), 0.0),
    )
    label = f"Delta L < 0 (clipped at {low:.4g})"
    signed_colorbar(figure, image, negative_axes, min(low, -1e-9), 0.0, label)
    negative_axes.set_title(f"(b) Delta_n L < 0: {int(holding.sum())} starts")
    figure.suptitle(f"Regions of the Lyapunov increment (n = {result.parameters['horizon']})")
    return figure


def violations_figure(result: LyapunovAnalysis, labels: int = 10) -> Figure:
    """Figure 19: the counted starts that break Eq. 19 with their Delta_n L (the positive half
    of the diverging map, outlined), the ``labels`` worst apart marked and labelled (X, Y,
    Z = Delta L), the :data:`ZONE_BOXES` largest violation zones boxed and the
    :data:`ZONE_LABELS` largest of them labelled. No label is drawn over another (one that fits
    nowhere is left out); the zones boxed but not labelled are listed under the map."""
    violating = result.violating
    figure, axes = plt.subplots(figsize=(8, 6.5))
    if not violating.any():
        draw_scenario(axes, result.scenario)
        axes.set_title("No counted start breaks Eq. 19 (L > 0 and Delta L < 0 everywhere)")
        return figure
    values = np.where(violating, result.lyapunov_increment, np.nan)
    high = max(finite_range(values)[1], 1e-9)
    image = map_image(axes, result, values, **colour_style("increment", 0.0, high))
    outline_cells(axes, result, violating)
    signed_colorbar(figure, image, axes, 0.0, high, "Delta L of the violating starts")
    zones = sorted(result.zones, key=lambda zone: (-zone.cells, zone.id))[:ZONE_BOXES]
    _box_zones(axes, result, zones)
    figure.draw_without_rendering()  # the final layout, for the labels' window extents
    taken: list[Bbox] = []
    picked = worst_violations(result, labels)
    labelled = _label_worst(axes, result, picked, taken)
    _list_zones(axes, _label_zones(axes, result, zones, taken), len(result.zones) - len(zones))
    shown = f"{len(picked)} apart labelled"
    if labelled < len(picked):
        shown = f"{len(picked)} apart marked, {labelled} labelled"
    axes.set_title(
        f"{int(violating.sum())} violating starts in {len(result.zones)} zones\n"
        f"(the worst {shown}: X, Y and Z = Delta L)"
    )
    return figure


def worst_violations(
    result: LyapunovAnalysis, count: int, separation: float | None = None
) -> list[tuple]:
    """Up to ``count`` violating starts (row, column), the worst Delta L first, each at least
    ``separation`` m (default 12% of the area's width) from those picked before it, so that
    their labels do not pile up on one spot."""
    increment = result.lyapunov_increment
    severity = np.where(np.isnan(increment), np.inf, increment)
    rows, columns = np.nonzero(result.violating)
    if separation is None:
        separation = 0.12 * float(result.x[-1] - result.x[0])
    picked: list[tuple] = []
    for pick in np.argsort(-severity[rows, columns], kind="stable")[:20000]:
        row, column = rows[pick], columns[pick]
        x, y = result.x[column], result.y[row]
        if all(np.hypot(x - result.x[c], y - result.y[r]) >= separation for r, c in picked):
            picked.append((row, column))
            if len(picked) == count:
                break
    return picked


def _label_worst(
    axes: Axes, result: LyapunovAnalysis, picked: list[tuple], taken: list[Bbox]
) -> int:
    """Mark the picked starts and label those whose label fits; returns how many are labelled."""
    increment = result.lyapunov_increment
    labelled = 0
    for rank, (row, column) in enumerate(picked, start=1):
        x, y = result.x[column], result.y[row]
        axes.plot(x, y, "s", markerfacecolor="none", markeredgecolor="k", markersize=6)
        text = f"#{rank} X {x:.4g}\nY {y:.4g}\nZ {increment[row, column]:.4g}"
        labelled += place_label(axes, text, [(x, y)], taken, **_WORST_STYLE) is not None
    return labelled


def _box_zones(axes: Axes, result: LyapunovAnalysis, zones: list[Zone]) -> None:
    half_x, half_y = half_cells(result)
    for zone in zones:
        x_min, x_max, y_min, y_max = zone.bbox
        axes.add_patch(
            Rectangle(
                (x_min - half_x, y_min - half_y),
                x_max - x_min + 2 * half_x,
                y_max - y_min + 2 * half_y,
                fill=False,
                edgecolor="tab:purple",
                linewidth=0.8,
                linestyle=":",
            )
        )


def _label_zones(
    axes: Axes, result: LyapunovAnalysis, zones: list[Zone], taken: list[Bbox]
) -> list[Zone]:
    """Label the :data:`ZONE_LABELS` first (largest) of ``zones`` at a corner of their box where
    the label fits; returns the zones left unlabelled, by id."""
    half_x, half_y = half_cells(result)
    unlabelled = []
    for rank, zone in enumerate(zones):
        x_min, x_max, y_min, y_max = zone.bbox
        left, right, bottom, top = x_min - half_x, x_max + half_x, y_min - half_y, y_max + half_y
        corners = [(right, top), (left, bottom), (left, top), (right, bottom)]
        text = f"zone {zone.id} ({_cells(zone.cells)})"
        if rank >= ZONE_LABELS or place_label(axes, text, corners, taken, **_ZONE_STYLE) is None:
            unlabelled.append(zone)
    return sorted(unlabelled, key=lambda zone: zone.id)


def _cells(count: int) -> str:
    return f"{count} cell" if count == 1 else f"{count} cells"


def _zone_runs(zones: list[Zone]) -> list[str]:
    """The zones (by id) in words, a run of consecutive ids with the same size as one range:
    ``6-14: 1 cell each``."""
    runs: list[list[Zone]] = []
    for zone in zones:
        if runs and zone.id == runs[-1][-1].id + 1 and zone.cells == runs[-1][-1].cells:
            runs[-1].append(zone)
        else:
            runs.append([zone])
    return [
        f"{run[0].id}: {_cells(run[0].cells)}"
        if len(run) == 1
        else f"{run[0].id}-{run[-1].id}: {_cells(run[0].cells)} each"
        for run in runs
    ]


def _list_zones(axes: Axes, zones: list[Zone], unboxed: int) -> None:
    """A text box under the map listing the zones boxed but not labelled, and how many smaller
    zones are not boxed."""
    parts = [f"zones boxed, not labelled: {', '.join(_zone_runs(zones))}"] if zones else []
    if unboxed:
        parts.append(f"{unboxed} smaller zones not boxed")
    if parts:
        axes.annotate(
            "\n".join(textwrap.wrap("; ".join(parts), 95)),
            xy=(0.0, 0.0),
            xycoords=("axes fraction", axes.xaxis.label),
            xytext=(0, -4),
            textcoords="offset points",
            ha="left",
            va="top",
            fontsize=7,
            color="purple",
            bbox={"boxstyle": "round,pad=0.3", "facecolor": "white", "edgecolor": "0.7"},
        )


def outcome_figure(result: LyapunovAnalysis) -> Figure:
    """The navigation outcome of every start over the horizon: goal, exit, collision or still
    running (SPEC.md), infeasible starts in grey and the target peak outlined."""
    codes = np.where(result.infeasible, len(OUTCOMES), result.outcome).astype(float)
    palette = [OUTCOME_STYLE[name][0] for name in OUTCOMES] + ["0.8"]
    figure, axes = plt.subplots(figsize=(8, 6.5))
    map_image(
        axes,
        result,
        codes,
        cmap=colors.ListedColormap(palette),
        vmin=-0.5,
        vmax=len(OUTCOMES) + 0.5,
    )
    if result.peak.any():
        axes.contour(result.x, result.y, result.peak.astype(float), levels=[0.5], colors="k")
    handles = []
    for code, name in enumerate(OUTCOMES):
        count = int(np.sum(~result.infeasible & (result.outcome == code)))
        handles.append(Patch(color=palette[code], label=f"{name} ({count})"))
    handles.append(Patch(color="0.8", label=f"infeasible ({int(result.infeasible.sum())})"))
    if result.peak.any():
        handles.append(Patch(fill=False, edgecolor="k", label="target peak (L <= 0)"))
    axes.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    axes.set_title(f"Navigation outcome from every start (n = {result.parameters['horizon']})")
    return figure


#: The figures that ``lyapunav analyze`` writes: file stem -> (function of the result, kwargs).
ANALYSIS_FIGURES: dict[str, tuple[Callable[..., Figure], dict[str, Any]]] = {
    "lyapunov_surface": (surface_figure, {"quantity": "lyapunov"}),
    "lyapunov_surface_clipped": (surface_figure, {"quantity": "lyapunov", "clip_peak": True}),
    "increment_surface": (surface_figure, {"quantity": "increment"}),
    "increment_surface_clipped": (surface_figure, {"quantity": "increment", "clip_peak": True}),
    "increment_regions": (increment_regions_figure, {}),
    "violations": (violations_figure, {}),
    "outcomes": (outcome_figure, {}),
}


def write_analysis_figures(
    result: LyapunovAnalysis,
    folder: str | Path,
    trajectories: Trajectories | None = None,
    suffix: str = ".png",
    skip: Collection[str] = (),
) -> list[Path]:
    """Write every figure of :data:`ANALYSIS_FIGURES` to ``folder`` (and, given trajectories,
    ``trajectories`` and ``trajectory_values``, Figures 9/14 and 8), and those of the sections
    beyond the grid that the result holds (:mod:`lyapunav.plots.beyond`), but the stems in
    ``skip``. Returns the paths."""
    if suffix not in FIGURE_FORMATS:
        raise ValueError(f"figure format must be one of {', '.join(FIGURE_FORMATS)}")
    folder = Path(folder)
    written = []
    for stem, (function, kwargs) in ANALYSIS_FIGURES.items():
        if stem in skip:
            continue
        written.append(save_figure(function(result, **kwargs), folder / f"{stem}{suffix}"))
    for stem, draw in beyond_figures(result).items():
        written.append(save_figure(draw(), folder / f"{stem}{suffix}"))
    if trajectories is not None:
        peak = result.max_reward
        written.append(
            save_figure(trajectories_figure(trajectories), folder / f"trajectories{suffix}")
        )
        written.append(
            save_figure(
                trajectory_values_figure(trajectories, peak),
                folder / f"trajectory_values{suffix}",
            )
        )
    return written


__all__ = [
    "ANALYSIS_FIGURES",
    "increment_regions_figure",
    "outcome_figure",
    "surface_figure",
    "violations_figure",
    "worst_violations",
    "write_analysis_figures",
]
