"""Figures of a comparison: the agents side by side on one scale (Sec. 3.3).

- ``sign``: where Delta_n L < 0 (Eq. 19 holds) and where Delta_n L >= 0 (it breaks), among the
  counted starts; the target peak and infeasible starts apart;
- ``outcome``: the navigation outcome of every start over the horizon.

Both are categorical maps: the same colours and the same axes for every agent.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import colors
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from lyapunav.plots.grids import map_image
from lyapunav.plots.trajectories import OUTCOME_STYLE
from lyapunav.rollout import OUTCOMES

if TYPE_CHECKING:
    from lyapunav.analysis.result import LyapunovAnalysis

#: Categories of the sign map: code -> (label, colour).
SIGN_CATEGORIES = (
    ("Delta L < 0 (Eq. 19 holds)", "tab:blue"),
    ("Delta L >= 0 (violation)", "tab:red"),
    ("target peak (L <= 0)", "gold"),
    ("infeasible start", "0.8"),
)
KINDS = ("sign", "outcome")


def sign_codes(result: LyapunovAnalysis) -> np.ndarray:
    """0 where Eq. 19 holds, 1 at a violation, 2 in the target peak, 3 at an infeasible start
    that is not counted (under the ``paper`` conventions the infeasible starts are counted, and
    show their sign)."""
    codes = np.where(result.violating, 1, 0)
    codes = np.where(result.peak, 2, codes)
    return np.where(result.infeasible & ~(result.counted | result.peak), 3, codes)


def outcome_codes_map(result: LyapunovAnalysis) -> np.ndarray:
    """The outcome code of every start, ``len(OUTCOMES)`` at an infeasible start."""
    return np.where(result.infeasible, len(OUTCOMES), result.outcome)


def _categories(kind: str) -> list[tuple[str, str]]:
    if kind == "sign":
        return list(SIGN_CATEGORIES)
    return [(name, OUTCOME_STYLE[name][0]) for name in OUTCOMES] + [("infeasible start", "0.8")]


def draw_categorical(axes: Axes, result: LyapunovAnalysis, kind: str) -> np.ndarray:
    """Draw one agent's sign or outcome map on ``axes``; returns the counts per category."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    codes = sign_codes(result) if kind == "sign" else outcome_codes_map(result)
    categories = _categories(kind)
    palette = colors.ListedColormap([colour for _, colour in categories])
    map_image(
        axes, result, codes.astype(float), cmap=palette, vmin=-0.5, vmax=len(categories) - 0.5
    )
    return np.bincount(codes.ravel(), minlength=len(categories))


def comparison_figure(
    results: Sequence[LyapunovAnalysis], names: Sequence[str], kind: str = "sign"
) -> Figure:
    """The agents' sign maps (or outcome maps) side by side, same colours and axes."""
    count = len(results)
    figure, axes_row = plt.subplots(
        1, count, figsize=(5.2 * count + 2.2, 5.4), squeeze=False, sharex=True, sharey=True
    )
    categories = _categories(kind)
    for axes, result, name in zip(axes_row[0], results, names, strict=True):
        counts = draw_categorical(axes, result, kind)
        if kind == "sign":
            subtitle = f"{result.verdict}: {counts[1]:,} violating of {int(result.counted.sum()):,}"
        else:
            feasible = max(1, int((~result.infeasible).sum()))
            goal_or_exit = counts[OUTCOMES.index("goal")] + counts[OUTCOMES.index("exit")]
            subtitle = f"goal or exit from {100 * goal_or_exit / feasible:.1f}% of feasible"
        axes.set_title(f"{name}\n{subtitle}", fontsize=10)
    handles = [Patch(color=colour, label=label) for label, colour in categories]
    figure.legend(handles=handles, loc="center right", fontsize=8)
    what = "Sign of Delta_n L" if kind == "sign" else "Navigation outcome"
    horizon = results[0].parameters["horizon"]
    figure.suptitle(f"{what} from every start (n = {horizon})")
    figure.subplots_adjust(right=1 - 2.0 / (5.2 * count + 2.2), wspace=0.25)
    return figure
