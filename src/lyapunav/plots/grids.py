"""Pieces that the figures of an analysis share: a grid drawn as an image under the map, the
colour scale of L and Delta L, and the range of values worth showing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib import colors
from matplotlib.axes import Axes
from matplotlib.image import AxesImage

from lyapunav.plots.maps import draw_scenario

if TYPE_CHECKING:
    from lyapunav.analysis.result import LyapunovAnalysis


def interest_range(
    values: np.ndarray, counted: np.ndarray, floor: float | None = None
) -> tuple[float, float]:
    """The range of the counted values, its lower end raised to ``floor``, widened by 5%.

    For Delta L the floor is -MaxReward: a counted start has reward(s_0) < MaxReward, so
    Delta L < -MaxReward means that s_n lies in the target peak (reward(s_n) > MaxReward, the
    1 / dist_target^2 of Eq. 13 growing without bound), which is where the rest would be lost.
    """
    finite = values[counted & np.isfinite(values)]
    if finite.size == 0:
        return (-1.0, 1.0)
    low, high = float(finite.min()), float(finite.max())
    if floor is not None:
        low = min(max(low, floor), high)
    margin = 0.05 * (high - low) or 1.0
    return low - margin, high + margin


def grid_extent(result: LyapunovAnalysis) -> tuple[float, float, float, float]:
    """The area the grid's cells cover (each cell centred on its start), for ``imshow``."""
    x, y = result.x, result.y
    half_x = (x[1] - x[0]) / 2 if x.size > 1 else 0.5
    half_y = (y[1] - y[0]) / 2 if y.size > 1 else 0.5
    return (x[0] - half_x, x[-1] + half_x, y[0] - half_y, y[-1] + half_y)


def map_image(axes: Axes, result: LyapunovAnalysis, values: np.ndarray, **style: Any) -> AxesImage:
    """Grid values as an image under the map (origin at the lower left, cells centred)."""
    image = axes.imshow(
        values, origin="lower", extent=grid_extent(result), interpolation="nearest", **style
    )
    draw_scenario(axes, result.scenario)
    return image


def colour_norm(quantity: str, low: float, high: float) -> colors.Normalize:
    """The colour scale of a quantity over [low, high]; Delta L's is centred on 0, where the
    sign of Eq. 19 changes, when the range holds both signs."""
    if quantity == "increment" and low < 0 < high:
        return colors.TwoSlopeNorm(vcenter=0.0, vmin=low, vmax=high)
    return colors.Normalize(vmin=low, vmax=high)


__all__ = ["colour_norm", "grid_extent", "interest_range", "map_image"]
