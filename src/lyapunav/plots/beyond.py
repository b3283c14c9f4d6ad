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
- ``counterexamples``: the trajectories from the distinct counterexamples found off the grid
  (at least a grid cell apart).
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import colors, ticker
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from lyapunav.analysis.horizon import NEVER, NOT_COUNTED, HorizonProfile
from lyapunav.plots.grids import (
    cell_size,
    colour_style,
    interest_range,
    map_image,
    outline_cells,
)
from lyapunav.plots.maps import draw_scenario
from lyapunav.plots.trajectories import trajectories_figure
from lyapunav.trajectories import Trajectories

if TYPE_CHECKING:
    from lyapunav.analysis.result import LyapunovAnalysis

#: Heading maps drawn at most (a sweep with more headings draws the first ones).
MAX_HEADING_MAPS = 24
#: The most random starts that the certificate figure draws (a uniform sample) where Eq. 19 holds
#: (a background), and where it breaks or the start is in the target peak.
HOLDING_DRAWN = 2_000
FAILING_DRAWN = 4_000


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
        worst_axes, result, np.clip(increment, low, high), **colour_style("increment", low, high)
    )
    figure.colorbar(image, ax=worst_axes, shrink=0.8, label="worst Delta L over the headings")
    outline_cells(worst_axes, result, result.violating)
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
    outline_cells(heading_axes, result, result.violating)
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
    style = colour_style("increment", low, high)
    image = None
    for k, axes in enumerate(grid.ravel()):
        if k >= shown:
            axes.set_visible(False)
            continue
        image = map_image(axes, result, np.clip(increment[k], low, high), **style)
        outline_cells(axes, result, sweep.violating[k])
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
    (the largest over the headings of a sweep); in red where it never does. The colour scale is
    logarithmic, marked at n = 1, N/4, N/2 and N (:func:`key_horizons`): a start settles within
    a few steps or late, and a linear scale would show the first only as one colour."""
    profile = result.profile
    stable_from = profile.position_stable_from
    figure, axes = plt.subplots(figsize=(8, 6.5))
    values = np.where(stable_from > 0, stable_from, np.nan).astype(float)
    norm = colors.LogNorm(vmin=1, vmax=max(profile.horizon, 2))
    image = map_image(axes, result, values, cmap="viridis", norm=norm)
    bar = figure.colorbar(image, ax=axes, shrink=0.8, label="smallest stable n (log scale)")
    marks = key_horizons(profile.horizon)
    bar.set_ticks(marks, labels=[str(n) for n in marks])
    bar.ax.minorticks_off()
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


def key_horizons(horizon: int) -> list[int]:
    """The horizons the profile figures mark: n = 1, N/4, N/2 and N (rounded, distinct)."""
    return sorted({1, max(1, round(horizon / 4)), max(1, round(horizon / 2)), horizon})


def _share_floor(profiles: list[HorizonProfile]) -> float:
    """The lower end (%) of the share axis: 5 points below the lowest share, rounded down to
    a multiple of 10, so that the curves are not squashed into a band of [0, 100]."""
    lowest = min((float(np.nanmin(p.share)) for p in profiles if p.counted), default=0.0)
    return max(0.0, 10.0 * math.floor((100.0 * lowest - 5.0) / 10.0))


def _draw_share(axes: Axes, profile: HorizonProfile, colour: str, label: str, marked: bool) -> None:
    """One analysis' share curve, marked at :func:`key_horizons` (the values written when
    ``marked``), and the smallest n from which the verdict is stable."""
    steps = np.arange(1, profile.horizon + 1)
    axes.plot(steps, 100 * profile.share, color=colour, linewidth=1.6, label=label)
    marks = np.array(key_horizons(profile.horizon))
    shares = 100 * profile.share[marks - 1]
    axes.plot(marks, shares, "o", color=colour, markersize=4)
    if marked:
        for n, share in zip(marks, shares, strict=True):
            axes.annotate(
                f"{share:.1f}%",
                (n, share),
                xytext=(0, 6),
                textcoords="offset points",
                ha="center",
                fontsize=7,
                color=colour,
            )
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


def holding_share_figure(
    results: LyapunovAnalysis | Sequence[LyapunovAnalysis],
    names: Sequence[str | None] | None = None,
) -> Figure:
    """The share of counted starts that satisfy Eq. 19 against the horizon n, one curve per
    analysis; the smallest n from which the verdict is stable marked. The n axis is
    logarithmic, ticked at n = 1, N/4, N/2 and N (:func:`key_horizons`, each curve marked
    there), and the share axis (in %) starts just below the lowest share."""
    results = results if isinstance(results, list | tuple) else [results]
    names = names or [None] * len(results)
    drawn = [(i, r.profile, name) for i, (r, name) in enumerate(zip(results, names, strict=True))]
    drawn = [(index, profile, name) for index, profile, name in drawn if profile is not None]
    figure, axes = plt.subplots(figsize=(8, 4.5))
    for index, profile, name in drawn:
        label = name or "share of counted starts"
        _draw_share(axes, profile, f"C{index}", label, marked=len(drawn) == 1)
    horizons = [profile.horizon for _, profile, _ in drawn] or [1]
    marks = sorted({n for horizon in horizons for n in key_horizons(horizon)})
    axes.set_xscale("log")
    axes.set_xlim(0.9, 1.1 * max(horizons))
    axes.set_xticks(marks, labels=[str(n) for n in marks])
    axes.xaxis.set_minor_formatter(ticker.NullFormatter())
    axes.set_xlabel("horizon n (steps, log scale)")
    axes.set_ylabel("counted starts satisfying Eq. 19 [%]")
    axes.set_ylim(_share_floor([profile for _, profile, _ in drawn]), 103)
    axes.grid(alpha=0.3)
    if any(name for name in names):
        axes.legend(fontsize=8)
    axes.set_title("Horizon profile: L > 0 and Delta_n L < 0 at each n")
    return figure


def certificate_figure(result: LyapunovAnalysis) -> Figure:
    """The random starts of the certificate on the map: where Eq. 19 breaks, where the start is
    in the target peak, over a light background of the starts where it holds; each kind a
    uniform sample of at most :data:`HOLDING_DRAWN` or :data:`FAILING_DRAWN` starts (20,000
    points of noise say no more than a few thousand, and make a large file), the counts in the
    legend, the certificate in words as the title."""
    check = result.certificate
    figure, axes = plt.subplots(figsize=(8, 7))
    draw_scenario(axes, result.scenario)
    starts = check.starts
    for mask, colour, label, size, limit in (
        (~check.violating & ~check.peak, "#9ecae1", "Eq. 19 holds", 2, HOLDING_DRAWN),
        (check.violating, "tab:red", "violates Eq. 19", 3, FAILING_DRAWN),
        (check.peak, "gold", "target peak (L <= 0)", 3, FAILING_DRAWN),
    ):
        index = np.flatnonzero(mask)
        drawn = index[:: max(1, math.ceil(index.size / limit))]
        if drawn.size:
            sample = f"; {drawn.size:,} drawn" if drawn.size < index.size else ""
            axes.plot(starts[drawn, 0], starts[drawn, 1], ".", color=colour,
                      markersize=size if starts.shape[0] > 2000 else 5,
                      label=f"{label} ({index.size:,}{sample})")  # fmt: skip
    handles = [
        Line2D([], [], color=line.get_color(), marker=".", linestyle="", label=line.get_label())
        for line in axes.get_lines()
        if line.get_label().startswith(("Eq. 19", "violates", "target peak ("))
    ]
    axes.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    axes.set_title("\n".join(textwrap.wrap(check.statement(), 70)), fontsize=9)
    return figure


def distinct_counterexamples(result: LyapunovAnalysis) -> list[int]:
    """The counterexamples drawn (indices, the worst first as the search orders them): each
    start at least one grid cell (:func:`~lyapunav.plots.grids.cell_size`) from those before it.
    The search keeps starts only ``separation`` (0.1 m) apart, so that around one broken spot it
    returns many near-identical starts, which would be drawn on top of each other."""
    starts = result.counterexamples.trajectories.starts[:, :2]
    cell = cell_size(result)
    picked: list[int] = []
    for index, start in enumerate(starts):
        if all(np.hypot(*(start - starts[other])) >= cell for other in picked):
            picked.append(index)
    return picked


def counterexamples_figure(result: LyapunovAnalysis) -> Figure:
    """The trajectories from the distinct counterexamples that the search found off the grid
    (:func:`distinct_counterexamples`), drawn as the trajectories of Figures 9 and 14 (the same
    markers and legend, one entry per kind)."""
    found = result.counterexamples
    picked = distinct_counterexamples(result)
    arrays = {name: array[picked] for name, array in found.trajectories.to_arrays().items()}
    trajectories = Trajectories.from_arrays(found.trajectories.scenario, arrays)
    title = (
        f"{len(picked)} distinct counterexamples to Eq. 19 off the grid "
        f"(n = {found.parameters['horizon']})\n"
        f"of {len(found.counterexamples)} found; starts at least a grid cell "
        f"({cell_size(result):g} m) apart"
    )
    return trajectories_figure(trajectories, title)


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
    "distinct_counterexamples",
    "heading_maps_figure",
    "heading_worst_figure",
    "holding_share_figure",
    "key_horizons",
    "stable_horizon_figure",
]
