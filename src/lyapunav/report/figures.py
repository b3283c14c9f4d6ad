"""The report's figures: the study's figures, drawn again from the saved results.

The training and stability curves come from each agent's ``progress.csv``; the maps, the
comparison and each agent's figures from :mod:`lyapunav.plots`; the interactive 3-D surfaces of L
and Delta L (Eq. 19) are plotly figures that the HTML report embeds with plotly.js inlined.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import plotly.graph_objects as go
from matplotlib import colors as mcolors
from matplotlib.figure import Figure

from lyapunav.analysis.result import LyapunovAnalysis
from lyapunav.analysis.rows import NAVIGATION_THRESHOLD
from lyapunav.plots import save_figure, scenario_figure
from lyapunav.plots.analysis import write_analysis_figures
from lyapunav.plots.beyond import holding_share_figure
from lyapunav.plots.comparison import comparison_figure
from lyapunav.plots.grids import colour_style, interest_range
from lyapunav.report.study import ReportAgent, folder_names

#: The study's figures by key, with what each shows (the alt text of the reports).
STUDY_FIGURES = {
    "scenario": "the map",
    "training": "training curves",
    "stability": "stability during training",
    "comparison_sign": "Delta L sign maps",
    "comparison_outcome": "outcome maps",
    "comparison_profiles": "horizon profiles",
}
#: The columns of a progress.csv that the training curves read, each under its accepted names.
EPISODE_COLUMNS = ("episode",)
STEP_COLUMNS = ("total_steps", "timesteps", "steps")
#: The type of the surfaces' scripts, which the report runs once plotly.js is unpacked (a type
#: that the browser does not run by itself).
DEFERRED = "text/x-lyapunav-after-plotly"
#: The figures of an analysis that neither report shows: the whole-area surfaces (the HTML has
#: them interactive, report.md links the surfaces clipped to the counted starts).
UNREPORTED = ("lyapunov_surface", "increment_surface")
#: Largest number of grid points per axis of an interactive surface (float32 data: about 50 kB).
PLOTLY_POINTS = 101
RETURN_COLUMNS = ("episode_return", "return")
AVERAGE_COLUMNS = ("average_return", "moving_average_return", "average")


def _column(progress: dict[str, np.ndarray], names: tuple[str, ...]) -> np.ndarray | None:
    return next((progress[name] for name in names if name in progress), None)


def progress_axis(
    progress: dict[str, np.ndarray], by_steps: bool = True
) -> tuple[np.ndarray | None, str]:
    """The x axis of a training curve: the environment steps at each episode's end (as SB3 and
    TensorBoard plot them), else (or with ``by_steps`` false) the episodes."""
    steps = _column(progress, STEP_COLUMNS)
    if by_steps and steps is not None and np.isfinite(steps).any():
        return steps, "environment steps"
    return _column(progress, EPISODE_COLUMNS), "episode"


def _by_steps(curves: dict[str, dict[str, np.ndarray]]) -> bool:
    """Whether every curve has its steps (else all are drawn against the episodes)."""
    return all(progress_axis(progress)[1] == "environment steps" for progress in curves.values())


def training_curves_figure(curves: dict[str, dict[str, np.ndarray]]) -> Figure:
    """Returns of the training episodes and their moving average against the environment
    steps, one colour per agent."""

    figure, axes = plt.subplots(figsize=(9, 4.5))
    by_steps = _by_steps(curves)
    label = "environment steps" if by_steps else "episode"
    for index, (name, progress) in enumerate(curves.items()):
        along, _ = progress_axis(progress, by_steps)
        returns = _column(progress, RETURN_COLUMNS)
        average = _column(progress, AVERAGE_COLUMNS)
        if along is None:
            continue
        colour = f"C{index}"
        if returns is not None:
            axes.plot(along, returns, color=colour, alpha=0.25, linewidth=0.8)
        if average is not None:
            axes.plot(along, average, color=colour, linewidth=1.8, label=f"{name} (average)")
    axes.set_xlabel(label)
    # Eq. 13 grows as 5 / dist^2 near the target: a few near passes reach 1e5 and more, so the
    # axis is linear up to 100 and logarithmic beyond, to keep the ordinary episodes readable.
    axes.set_yscale("symlog", linthresh=100.0)
    axes.set_ylabel("episode return (symlog)")
    axes.set_title("Training: episode returns (light) and their moving average (Table 4's window)")
    axes.grid(alpha=0.3)
    if axes.get_legend_handles_labels()[0]:
        axes.legend(fontsize=8)
    return figure


def tracked(progress: dict[str, np.ndarray]) -> np.ndarray | None:
    """The rows of a progress.csv where the stability was tracked, or None."""
    share = progress.get("violating_share")
    if share is None or not np.isfinite(share).any():
        return None
    return np.isfinite(share)


def stability_curves_figure(curves: dict[str, dict[str, np.ndarray]]) -> Figure:
    """The stability tracked during training against the environment steps: the violating share
    of the counted starts and the goal-or-exit share of the feasible starts, on the tracking
    grid."""

    figure, (violating, navigating) = plt.subplots(1, 2, figsize=(10, 4), sharex=True)
    by_steps = _by_steps(curves)
    label = "environment steps" if by_steps else "episode"
    for index, (name, progress) in enumerate(curves.items()):
        rows = tracked(progress)
        along, _ = progress_axis(progress, by_steps)
        if rows is None or along is None:
            continue
        episode = progress["episode"][rows]
        at = along[rows]
        colour = f"C{index}"
        share = progress["violating_share"][rows]
        violating.plot(at, share, "o-", color=colour, label=name)
        navigation = progress["goal_share"][rows] + progress["exit_share"][rows]
        navigating.plot(at, navigation, "o-", color=colour, label=name)
        # best-stable (lyapunav.guided.tracking.better): meeting the navigation objectives
        # (the shares are progress.csv's, to 6 digits), then the fewest violating, then the
        # most goal-or-exit, then the earliest
        meets = navigation >= NAVIGATION_THRESHOLD - 1e-5
        best = np.lexsort((episode, -navigation, share, ~meets))[0]
        for axes, values in ((violating, share), (navigating, navigation)):
            axes.plot(at[best], values[best], "*", color=colour, markersize=14, mec="k")
    violating.set_ylabel("violating share of the counted starts")
    navigating.set_ylabel("goal or exit share of the feasible starts")
    navigating.axhline(0.9, color="0.5", linestyle="--", linewidth=1)
    for axes in (violating, navigating):
        axes.set_xlabel(label)
        axes.set_ylim(-0.02, 1.02)
        axes.grid(alpha=0.3)
    violating.set_title("Eq. 19 broken (tracking grid; star: best-stable)")
    navigating.set_title("navigation objectives (dashed: 90%)")
    if violating.get_legend_handles_labels()[0]:
        violating.legend(fontsize=8)
    figure.tight_layout()
    return figure


# -- interactive surfaces -------------------------------------------------------------------


def plotly_colours(quantity: str, low: float, high: float, samples: int = 21) -> dict[str, Any]:
    """``colorscale``, ``cmin`` and ``cmax`` of a plotly trace showing ``quantity`` over
    [low, high]: the matplotlib figures' colours (:func:`~lyapunav.plots.grids.colour_style`)
    sampled, so that a signed quantity is diverging, white at 0 (a sample falls on it) and each
    sign scaled to its own end, as in the maps."""
    style = colour_style(quantity, low, high)
    cmap, norm = plt.get_cmap(style["cmap"]), style["norm"]
    positions = np.linspace(0.0, 1.0, samples)
    if low < 0 < high:
        positions = np.union1d(positions, [-low / (high - low)])
    scale = [
        [float(position), mcolors.to_hex(cmap(norm(low + position * (high - low))))]
        for position in positions
    ]
    return {"colorscale": scale, "cmin": low, "cmax": high}


def surface_html(result: LyapunovAnalysis, quantity: str, div_id: str) -> str:
    """A plotly 3-D surface of L or Delta L over the counted starts, clipped to their range
    (Delta L no lower than -MaxReward: below, s_n is in the target peak, 1 / dist_target^2 of
    Eq. 13), the clip written in the title and on the z axis; Delta L on a diverging colour
    scale centred on 0. At most :data:`PLOTLY_POINTS` points per axis, as float32 (plotly keeps
    them as binary arrays): a report of many agents stays a few MB. Its script has the type
    :data:`DEFERRED`: once plotly.js is unpacked, the page runs it when the surface comes near
    the view, and purges the plot when it leaves (a browser keeps about 16 WebGL contexts)."""

    if quantity == "lyapunov":
        values, title, floor, name = result.lyapunov, "L = MaxReward - value(s0)", None, "L"
    else:
        values, name = result.lyapunov_increment, "Delta L"
        title, floor = "Delta_n L = value(s0) - value(s_n)", -result.max_reward
    low, high = interest_range(values, result.counted, floor)
    shown = np.where(result.counted, np.clip(values, low, high), np.nan)
    clipped = f"clipped to [{low:.4g}, {high:.4g}]"
    step = -(-max(shown.shape) // PLOTLY_POINTS)  # every step-th grid point, at most 101
    sampled = "" if step == 1 else f"; one grid point in {step} per axis"
    figure = go.Figure(
        go.Surface(
            x=result.x[::step].astype(np.float32),
            y=result.y[::step].astype(np.float32),
            z=shown[::step, ::step].astype(np.float32),
            colorbar={"title": {"text": name}},
            **plotly_colours(quantity, low, high),
        )
    )
    figure.update_layout(
        title=f"{title} (counted starts; {clipped}{sampled})",
        template="none",  # plotly's default template would add ~10 kB to every surface
        scene={
            "xaxis_title": "x [m]",
            "yaxis_title": "y [m]",
            "zaxis_title": f"{name} ({clipped})",
        },
        height=520,
        margin={"l": 0, "r": 0, "t": 50, "b": 0},
    )
    data = figure.to_json().replace("</", "<\\/")  # JSON that cannot close the script
    return (
        f"<div id='{div_id}' style='height:520px; width:100%;'></div>"
        f"<script type='{DEFERRED}'>(function () {{ const figure = {data}; "
        f"Plotly.newPlot('{div_id}', figure.data, figure.layout, {{responsive: true}}); }})();"
        "</script>"
    )


def write_figures(folder: Path, agents: list[ReportAgent]) -> dict[str, Path]:
    """Draw every figure of the report from the saved results into ``folder``, the study's
    figures first (returned, name -> path), each agent's under ``agents/NAME`` (kept in
    ``agent.figures``, stem -> path)."""

    scenario = agents[0].analysis.scenario
    figures = {"scenario": save_figure(scenario_figure(scenario), folder / "scenario.png")}
    curves = {agent.entry.name: agent.progress for agent in agents if agent.progress}
    if curves:
        figures["training"] = save_figure(
            training_curves_figure(curves), folder / "training_curves.png"
        )
    stability = {
        name: progress for name, progress in curves.items() if tracked(progress) is not None
    }
    if stability:
        figures["stability"] = save_figure(
            stability_curves_figure(stability), folder / "stability_curves.png"
        )
    analyses = [agent.analysis for agent in agents]
    names = [agent.entry.name for agent in agents]
    for kind in ("sign", "outcome"):
        path = folder / f"comparison_{kind}_maps.png"
        figures[f"comparison_{kind}"] = save_figure(comparison_figure(analyses, names, kind), path)
    if any(result.profile is not None for result in analyses):
        path = folder / "comparison_profiles.png"
        figures["comparison_profiles"] = save_figure(holding_share_figure(analyses, names), path)
    for agent, stem in zip(agents, folder_names(names), strict=True):
        drawn = write_analysis_figures(
            agent.analysis, folder / "agents" / stem, agent.trajectories, skip=UNREPORTED
        )
        agent.figures = {path.stem: path for path in drawn}
    return figures


__all__ = [
    "STUDY_FIGURES",
    "plotly_colours",
    "stability_curves_figure",
    "surface_html",
    "tracked",
    "training_curves_figure",
    "write_figures",
]
