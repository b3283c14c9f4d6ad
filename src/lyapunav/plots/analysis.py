"""Figures of a Lyapunov analysis (Sec. 3, Figures 10-13 and 15-19), functions of the result.

Infeasible starts (in collision or outside the area at s_0) are left blank everywhere: L and
Delta L mean nothing there. The "clipped" figures also leave out the target peak (L <= 0) and
clip the colour and height range to the counted starts' values (the largest kept, so that every
violation stays visible; Delta L no lower than -MaxReward), as the enlargements of Figures 11, 12,
16 and 17.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import colors
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Rectangle

from lyapunav.plots.beyond import beyond_figures
from lyapunav.plots.grids import colour_norm, interest_range, map_image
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

#: Largest number of grid points per axis drawn in a 3-D surface (larger grids are strided).
SURFACE_POINTS = 161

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


def surface_figure(
    result: LyapunovAnalysis, quantity: str = "lyapunov", clip_peak: bool = False
) -> Figure:
    """The surface of L (Figures 10a, 15a) or of Delta_n L (Figures 10b, 15b) over the area.

    ``clip_peak``: leave out the target peak and clip to the counted starts' range of interest
    (Figures 11, 12, 16, 17).
    """
    values = np.where(result.infeasible, np.nan, _values(result, quantity))
    if clip_peak:
        low, high = interest_range(values, result.counted, _floor(result, quantity))
        values = np.clip(np.where(result.peak, np.nan, values), low, high)
    else:
        finite = values[np.isfinite(values)]
        low, high = (float(finite.min()), float(finite.max())) if finite.size else (-1.0, 1.0)
    stride = max(1, -(-max(values.shape) // SURFACE_POINTS))
    grid_x, grid_y = np.meshgrid(result.x[::stride], result.y[::stride])
    figure = plt.figure(figsize=(8, 6))
    axes = figure.add_subplot(projection="3d")
    cmap = "coolwarm" if quantity == "increment" else "viridis"
    surface = axes.plot_surface(
        grid_x,
        grid_y,
        values[::stride, ::stride],
        cmap=cmap,
        norm=colour_norm(quantity, low, high),
        linewidth=0,
        antialiased=False,
    )
    if clip_peak:
        axes.set_zlim(low, high)
    axes.set_xlabel("x [m]")
    axes.set_ylabel("y [m]")
    axes.set_zlabel(_QUANTITIES[quantity][1])
    figure.colorbar(surface, ax=axes, shrink=0.6, pad=0.1, label=_QUANTITIES[quantity][1])
    what = "target peak left out, clipped to the counted range" if clip_peak else "whole area"
    axes.set_title(f"{_label(result, quantity)}\n({what}; n = {result.parameters['horizon']})")
    return figure


def increment_regions_figure(result: LyapunovAnalysis) -> Figure:
    """Figures 13 and 18: (a) the starts with Delta_n L >= 0 (Eq. 19 broken), (b) those with
    Delta_n L < 0, among the counted starts; the target peak and infeasible starts are blank."""
    increment = result.lyapunov_increment
    counted = result.counted
    figure, (positive_axes, negative_axes) = plt.subplots(1, 2, figsize=(13, 5.5))
    positive = np.where(counted & ~(increment < 0), increment, np.nan)
    finite = positive[np.isfinite(positive)]
    high = float(finite.max()) if finite.size and finite.max() > 0 else 1.0
    image = map_image(positive_axes, result, positive, cmap="Reds", vmin=0.0, vmax=high)
    figure.colorbar(image, ax=positive_axes, shrink=0.8, label="Delta L >= 0")
    count = int(np.sum(counted & ~(increment < 0)))
    positive_axes.set_title(f"(a) Delta_n L >= 0: {count} starts")
    negative = np.where(counted & (increment < 0), increment, np.nan)
    low, _ = interest_range(negative, counted & (increment < 0), -result.max_reward)
    image = map_image(
        negative_axes, result, np.clip(negative, low, 0.0), cmap="Blues_r", vmin=low, vmax=0.0
    )
    label = f"Delta L < 0 (clipped at {low:.4g})"
    figure.colorbar(image, ax=negative_axes, shrink=0.8, label=label)
    count = int(np.sum(counted & (increment < 0)))
    negative_axes.set_title(f"(b) Delta_n L < 0: {count} starts")
    figure.suptitle(f"Regions of the Lyapunov increment (n = {result.parameters['horizon']})")
    return figure


def violations_figure(result: LyapunovAnalysis, labels: int = 10) -> Figure:
    """Figure 19: the counted starts that break Eq. 19 with their Delta_n L, the ``labels``
    worst labelled (X, Y, Z = Delta L) and the violation zones boxed with their numbers."""
    violating = result.violating
    increment = result.lyapunov_increment
    figure, axes = plt.subplots(figsize=(8, 6.5))
    if violating.any():
        values = np.where(violating, increment, np.nan)
        finite = values[np.isfinite(values)]
        low = float(finite.min()) if finite.size else 0.0
        high = float(finite.max()) if finite.size else 1.0
        image = map_image(axes, result, values, cmap="autumn_r", vmin=low, vmax=max(high, low))
        figure.colorbar(image, ax=axes, shrink=0.8, label="Delta L of the violating starts")
        labelled = _label_worst(axes, result, labels)
        _box_zones(axes, result)
        axes.set_title(
            f"{int(violating.sum())} violating starts in {len(result.zones)} zones\n"
            f"(the worst {labelled} apart labelled: X, Y and Z = Delta L)"
        )
    else:
        draw_scenario(axes, result.scenario)
        axes.set_title("No counted start breaks Eq. 19 (L > 0 and Delta L < 0 everywhere)")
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


def _label_worst(axes: Axes, result: LyapunovAnalysis, labels: int) -> int:
    increment = result.lyapunov_increment
    picked = worst_violations(result, labels)
    for rank, (row, column) in enumerate(picked, start=1):
        x, y = result.x[column], result.y[row]
        axes.plot(x, y, "s", markerfacecolor="none", markeredgecolor="k", markersize=6)
        axes.annotate(
            f"#{rank} X {x:.4g}\nY {y:.4g}\nZ {increment[row, column]:.4g}",
            (x, y),
            xytext=(6, 6),
            textcoords="offset points",
            fontsize=6.5,
            bbox={"boxstyle": "round,pad=0.2", "facecolor": "lightyellow", "alpha": 0.85},
        )
    return len(picked)


def _box_zones(axes: Axes, result: LyapunovAnalysis, count: int = 20) -> None:
    half_x = (result.x[1] - result.x[0]) / 2 if result.x.size > 1 else 0.5
    half_y = (result.y[1] - result.y[0]) / 2 if result.y.size > 1 else 0.5
    for zone in result.zones[:count]:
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
        axes.text(x_max + half_x, y_max + half_y, f"zone {zone.id}", fontsize=7, color="purple")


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
) -> list[Path]:
    """Write every figure of :data:`ANALYSIS_FIGURES` to ``folder`` (and, given trajectories,
    ``trajectories`` and ``trajectory_values``, Figures 9/14 and 8), and those of the sections
    beyond the grid that the result holds (:mod:`lyapunav.plots.beyond`). Returns the paths."""
    if suffix not in FIGURE_FORMATS:
        raise ValueError(f"figure format must be one of {', '.join(FIGURE_FORMATS)}")
    folder = Path(folder)
    written = []
    for stem, (function, kwargs) in ANALYSIS_FIGURES.items():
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
