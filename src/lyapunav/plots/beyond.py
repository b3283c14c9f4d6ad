"""Figures of the analysis beyond the grid: heading sweep, horizon profile, certificate and
counterexamples (each a function of a :class:`~lyapunav.analysis.result.LyapunovAnalysis` with the
section; :data:`BEYOND_FIGURES` says which figure needs which section).

- ``heading_worst``: per position, the worst Delta_n L over the start headings and the heading
  that gives it (:mod:`lyapunav.analysis.headings`);
- ``heading_maps``: Delta_n L at each heading, one map per heading on a shared colour scale;
- ``stable_horizon``: per position, the smallest n from which Delta L stays negative through the
  horizon (:mod:`lyapunav.analysis.horizon`); ``holding_share``: the share of counted starts
  satisfying
  Eq. 19 against n;
- ``certificate``: the random starts of the certificate, holding or violating Eq. 19;
- ``counterexamples``: the trajectories from the counterexamples found off the grid.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import colors
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from lyapunav.analysis.horizon import NEVER, NOT_COUNTED
from lyapunav.plots.grids import colour_norm, interest_range, map_image
from lyapunav.plots.maps import draw_scenario
from lyapunav.plots.trajectories import trajectories_figure

if TYPE_CHECKING:
    from lyapunav.analysis.result import LyapunovAnalysis

#: Heading maps drawn at most (a sweep with more headings draws the first ones).
MAX_HEADING_MAPS = 24


def _outline(axes: Axes, result: LyapunovAnalysis, mask: np.ndarray, colour: str = "k") -> None:
    """A contour around the cells of ``mask`` (the violating starts)."""
    if mask.any() and result.x.size > 1 and result.y.size > 1:
        axes.contour(
            result.x, result.y, mask.astype(float), levels=[0.5], colors=colour, linewidths=0.8
        )


def _increment_scale(
    result: LyapunovAnalysis, values: np.ndarray, counted: np.ndarray
) -> tuple[float, float]:
    return interest_range(values, counted & np.isfinite(values), -result.max_reward)


def heading_worst_figure(result: LyapunovAnalysis) -> Figure:
    """(a) the worst Delta_n L over the headings at each position, the violating positions
    outlined; (b) the heading that gives it."""
    sweep = result.headings
    figure, (worst_axes, heading_axes) = plt.subplots(1, 2, figsize=(13, 5.5))
    increment = np.where(result.counted, result.lyapunov_increment, np.nan)
    low, high = _increment_scale(result, increment, result.counted)
    image = map_image(
        worst_axes,
        result,
        np.clip(increment, low, high),
        cmap="coolwarm",
        norm=colour_norm("increment", low, high),
    )
    figure.colorbar(image, ax=worst_axes, shrink=0.8, label="worst Delta L over the headings")
    _outline(worst_axes, result, result.violating)
    worst_axes.set_title(
        f"(a) worst Delta_n L over {sweep.count} headings: "
        f"{int(result.violating.sum())} violating positions"
    )
    palette = plt.get_cmap("twilight" if sweep.count > 10 else "tab10")
    if sweep.count > 10:
        palette = colors.ListedColormap(palette(np.linspace(0, 1, sweep.count, endpoint=False)))
    else:
        palette = colors.ListedColormap([palette(k) for k in range(sweep.count)])
    index = np.where(result.counted, sweep.worst_index, np.nan)
    map_image(heading_axes, result, index, cmap=palette, vmin=-0.5, vmax=sweep.count - 0.5)
    _outline(heading_axes, result, result.violating)
    if sweep.count <= 12:
        handles = [
            Patch(color=palette(k), label=f"theta0 = {theta:.4g} rad")
            for k, theta in enumerate(sweep.theta)
        ]
        heading_axes.legend(
            handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8
        )
    heading_axes.set_title("(b) the heading giving the worst Delta_n L")
    figure.suptitle(f"Heading sweep (n = {result.parameters['horizon']}): {sweep.verdict}")
    return figure


def heading_maps_figure(result: LyapunovAnalysis) -> Figure:
    """Delta_n L at each start heading, one map per heading, on one colour scale; the
    violating starts outlined."""
    sweep = result.headings
    shown = min(sweep.count, MAX_HEADING_MAPS)
    columns = min(shown, 4)
    rows = math.ceil(shown / columns)
    figure, grid = plt.subplots(
        rows, columns, figsize=(4.2 * columns + 1.5, 4.0 * rows), squeeze=False
    )
    increment = np.where(sweep.counted, sweep.lyapunov_increment, np.nan)
    low, high = _increment_scale(result, increment, sweep.counted)
    norm = colour_norm("increment", low, high)
    image = None
    for k, axes in enumerate(grid.ravel()):
        if k >= shown:
            axes.set_visible(False)
            continue
        image = map_image(
            axes, result, np.clip(increment[k], low, high), cmap="coolwarm", norm=norm
        )
        _outline(axes, result, sweep.violating[k])
        axes.set_title(
            f"theta0 = {sweep.theta[k]:.4g} rad: {int(sweep.violating[k].sum())} violating",
            fontsize=9,
        )
        axes.set_xlabel("")
        axes.set_ylabel("")
    figure.colorbar(image, ax=grid.ravel().tolist(), shrink=0.8, label="Delta_n L")
    more = f" (the first {shown} of {sweep.count})" if shown < sweep.count else ""
    figure.suptitle(
        f"Delta_n L per start heading{more}, shared scale (n = {result.parameters['horizon']})"
    )
    return figure


def stable_horizon_figure(result: LyapunovAnalysis) -> Figure:
    """Per position, the smallest n from which Delta L stays negative through the horizon
    (the largest over the headings of a sweep); in red where it never does."""
    profile = result.profile
    stable_from = profile.position_stable_from
    figure, axes = plt.subplots(figsize=(8, 6.5))
    values = np.where(stable_from > 0, stable_from, np.nan).astype(float)
    image = map_image(axes, result, values, cmap="viridis", vmin=1, vmax=profile.horizon)
    figure.colorbar(image, ax=axes, shrink=0.8, label="smallest stable n")
    never = stable_from == NEVER
    if never.any():
        map_image(
            axes,
            result,
            np.where(never, 1.0, np.nan),
            cmap=colors.ListedColormap(["tab:red"]),
            vmin=0,
            vmax=1,
        )
    handles = [Patch(color="tab:red", label=f"never ({int(never.sum())} positions)")]
    handles.append(
        Patch(color="white", label=f"not counted ({int((stable_from == NOT_COUNTED).sum())})")
    )
    axes.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.25, 1.0), fontsize=8)
    stable_n = profile.stable_from_n
    verdict = f"stable from n = {stable_n}" if stable_n else "never stable through the horizon"
    axes.set_title(
        f"Smallest n from which Delta L < 0 through n = {profile.horizon}\n(verdict: {verdict})"
    )
    return figure


def holding_share_figure(
    results: LyapunovAnalysis | Sequence[LyapunovAnalysis],
    names: Sequence[str | None] | None = None,
) -> Figure:
    """The share of counted starts that satisfy Eq. 19 against the horizon n, one curve per
    analysis; the smallest n from which the verdict is stable marked."""
    results = results if isinstance(results, list | tuple) else [results]
    names = names or [None] * len(results)
    figure, axes = plt.subplots(figsize=(8, 4.5))
    for index, (result, name) in enumerate(zip(results, names, strict=True)):
        profile = result.profile
        if profile is None:
            continue
        steps = np.arange(1, profile.horizon + 1)
        colour = f"C{index}"
        label = name or "share of counted starts"
        axes.plot(steps, 100 * profile.share, color=colour, linewidth=1.6, label=label)
        if profile.stable_from_n is not None:
            axes.axvline(profile.stable_from_n, color=colour, linestyle="--", linewidth=0.9)
            axes.annotate(
                f"stable from n = {profile.stable_from_n}",
                (profile.stable_from_n, 100),
                xytext=(4, -14),
                textcoords="offset points",
                fontsize=8,
                color=colour,
            )
    axes.set_xlabel("horizon n (steps)")
    axes.set_ylabel("counted starts satisfying Eq. 19 [%]")
    axes.set_ylim(-2, 102)
    axes.grid(alpha=0.3)
    if any(name for name in names):
        axes.legend(fontsize=8)
    axes.set_title("Horizon profile: L > 0 and Delta_n L < 0 at each n")
    return figure


def certificate_figure(result: LyapunovAnalysis) -> Figure:
    """The random starts of the certificate on the map: Eq. 19 holds, breaks, or the start is
    in the target peak; the certificate in words as the title."""
    check = result.certificate
    figure, axes = plt.subplots(figsize=(8, 7))
    draw_scenario(axes, result.scenario)
    starts = check.starts
    holds = ~check.violating & ~check.peak
    for mask, colour, label in (
        (holds, "tab:blue", "Eq. 19 holds"),
        (check.violating, "tab:red", "violates Eq. 19"),
        (check.peak, "gold", "target peak (L <= 0)"),
    ):
        if mask.any():
            axes.plot(
                starts[mask, 0],
                starts[mask, 1],
                ".",
                color=colour,
                markersize=3 if starts.shape[0] > 2000 else 5,
                label=f"{label} ({int(mask.sum())})",
            )
    handles = [
        Line2D([], [], color=line.get_color(), marker=".", linestyle="", label=line.get_label())
        for line in axes.get_lines()
        if line.get_label().startswith(("Eq. 19", "violates", "target peak ("))
    ]
    axes.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    axes.set_title("\n".join(textwrap.wrap(check.statement(), 70)), fontsize=9)
    return figure


def counterexamples_figure(result: LyapunovAnalysis) -> Figure:
    """The trajectories from the counterexamples that the search found off the grid."""
    found = result.counterexamples
    title = (
        f"{len(found.counterexamples)} counterexamples to Eq. 19 off the grid "
        f"(n = {found.parameters['horizon']})"
    )
    return trajectories_figure(found.trajectories, title)


#: File stem -> (the section the figure needs, the function of the result).
BEYOND_FIGURES: dict[str, tuple[str, Callable[..., Figure]]] = {
    "heading_worst": ("headings", heading_worst_figure),
    "heading_maps": ("headings", heading_maps_figure),
    "stable_horizon": ("profile", stable_horizon_figure),
    "holding_share": ("profile", holding_share_figure),
    "certificate": ("certificate", certificate_figure),
    "counterexamples": ("counterexamples", counterexamples_figure),
}


def beyond_figures(result: LyapunovAnalysis) -> dict[str, Callable[[], Figure]]:
    """The figures that the result's sections allow: stem -> a function drawing it."""
    figures = {}
    for stem, (section, function) in BEYOND_FIGURES.items():
        value = getattr(result, section)
        if value is None:
            continue
        if section == "counterexamples" and (value.trajectories is None or not value.found):
            continue
        figures[stem] = lambda function=function: function(result)
    return figures


__all__ = [
    "BEYOND_FIGURES",
    "beyond_figures",
    "certificate_figure",
    "counterexamples_figure",
    "heading_maps_figure",
    "heading_worst_figure",
    "holding_share_figure",
    "stable_horizon_figure",
]
