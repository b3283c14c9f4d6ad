"""Trajectories on the map (Figures 9, 14) and the reward and L along them (Figure 8)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from lyapunav.plots.maps import draw_scenario
from lyapunav.rollout import OUTCOMES
from lyapunav.trajectories import Trajectories

#: Colour and marker of the end point of a trajectory, by navigation outcome.
OUTCOME_STYLE = {
    "goal": ("tab:green", "*"),
    "exit": ("tab:blue", "^"),
    "collision": ("tab:red", "X"),
    "none": ("tab:orange", "o"),
}
OUTCOME_LABELS = {
    "goal": "reached the goal",
    "exit": "left the area",
    "collision": "collision",
    "none": "still running at step n",
}


def _visited(trajectories: Trajectories, index: int) -> np.ndarray:
    """The states s_0 .. s_end of one trajectory (after its end it is frozen)."""
    return trajectories.states[index, : trajectories.end_step[index] + 1]


def trajectories_figure(trajectories: Trajectories, title: str | None = None) -> Figure:
    """Figures 9 and 14: the trajectories from their starts (dots) to where each ended, the end
    marked by why it ended (collision, left the area, still running at step n); the paths that
    came within the goal radius of the target are drawn in green, the others in black."""
    figure, axes = plt.subplots(figsize=(7, 6))
    draw_scenario(axes, trajectories.scenario)
    names = [OUTCOMES[int(code)] for code in trajectories.termination]
    for index, name in enumerate(names):
        path = _visited(trajectories, index)
        colour = "tab:green" if trajectories.reached_goal[index] else "k"
        axes.plot(path[:, 0], path[:, 1], "-", color=colour, linewidth=1)
        axes.plot(path[0, 0], path[0, 1], "o", color=colour, markersize=3)
        end_colour, marker = OUTCOME_STYLE[name]
        axes.plot(path[-1, 0], path[-1, 1], marker, color=end_colour, markersize=9)
    handles = [Line2D([], [], color="k", marker="o", markersize=3, label="path from its start")]
    if trajectories.reached_goal.any():
        label = f"path that reached the goal ({int(trajectories.reached_goal.sum())})"
        handles.append(Line2D([], [], color="tab:green", marker="o", markersize=3, label=label))
    for name in ("collision", "exit", "none"):
        count = names.count(name)
        if count:
            colour, marker = OUTCOME_STYLE[name]
            label = f"end: {OUTCOME_LABELS[name]} ({count})"
            handles.append(Line2D([], [], color=colour, marker=marker, linestyle="", label=label))
    axes.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    count, steps = trajectories.states.shape[0], trajectories.steps
    axes.set_title(title or f"Trajectories from {count} starts, n = {steps} steps")
    return figure


def distinct_colours(count: int) -> list[tuple[float, float, float, float]]:
    """``count`` colours (RGBA), no two alike: tab10 up to 10, tab20 up to 20 (its dark shades
    first), else evenly spaced along turbo."""
    if count <= 10:
        return [plt.get_cmap("tab10")(k) for k in range(count)]
    if count <= 20:
        order = [*range(0, 20, 2), *range(1, 20, 2)]
        return [plt.get_cmap("tab20")(k) for k in order[:count]]
    return [tuple(colour) for colour in plt.get_cmap("turbo")(np.linspace(0.0, 1.0, count))]


def _lyapunov_axis(axes: Axes, peak: float) -> None:
    """L's axis: clipped to [-MaxReward, MaxReward] (L < MaxReward, reward > 0; below
    -MaxReward the vehicle is inside the target peak, where 1 / dist_target^2 takes L to -1e5
    and beyond), ticked every MaxReward / 2, the lowest tick read as "at most"."""
    axes.axhline(0.0, color="0.4", linestyle="--", linewidth=0.8)
    axes.set_ylim(-1.05 * peak, 1.05 * peak)
    ticks = np.linspace(-peak, peak, 5)
    axes.set_yticks(ticks, labels=[f"<= {ticks[0]:g}", *(f"{tick:g}" for tick in ticks[1:])])
    axes.set_ylabel(f"L = MaxReward - reward (Eq. 19)\n(clipped to [{-peak:g}, {peak:g}])")


def trajectory_values_figure(
    trajectories: Trajectories, max_reward: float | None = None, title: str | None = None
) -> Figure:
    """Figure 8: reward(s_k) (Eq. 13) and L(s_k) = MaxReward - reward(s_k) (Eq. 19) along each
    trajectory, up to the step where it ended, one colour per trajectory
    (:func:`distinct_colours`). The reward axis is logarithmic, since near the target the
    reward grows like 1 / dist_target^2; L is drawn clipped to [-MaxReward, MaxReward] (below,
    the vehicle is inside the target peak)."""
    peak = trajectories.scenario.max_reward if max_reward is None else max_reward
    rewards = trajectories.rewards()
    figure, (reward_axes, lyapunov_axes) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    colours = distinct_colours(rewards.shape[0])
    for index, colour in enumerate(colours):
        end = int(trajectories.end_step[index])
        steps = np.arange(end + 1)
        start = trajectories.states[index, 0]
        label = f"({start[0]:g}, {start[1]:g}): {trajectories.outcome[index]}"
        reward = rewards[index, : end + 1]
        reward_axes.plot(steps, reward, color=colour, label=label)
        lyapunov_axes.plot(steps, np.clip(peak - reward, -peak, peak), color=colour)
    reward_axes.axhline(peak, color="0.4", linestyle="--", linewidth=0.8, label="MaxReward")
    if np.all(rewards > 0):
        reward_axes.set_yscale("log")
    _lyapunov_axis(lyapunov_axes, peak)
    reward_axes.set_ylabel("reward (Eq. 13)")
    lyapunov_axes.set_xlabel("step k")
    columns = 1 + len(colours) // 25
    reward_axes.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, ncols=columns)
    reward_axes.set_title(title or "Reward and Lyapunov function along the trajectories")
    return figure


__all__ = [
    "OUTCOME_STYLE",
    "distinct_colours",
    "trajectories_figure",
    "trajectory_values_figure",
]
