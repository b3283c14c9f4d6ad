"""The grid of starts over the navigation area (Sec. 2.3, Figure 4), and what it costs.

From every start s_0 of a grid over the area (x, y in {x_min, x_min + step, ...}, theta = theta0)
the closed loop runs for n steps (Eq. 18); the analysis judges each start by Eq. 19.

**Decision (grid).** The grid starts at the area's lower corner and holds every multiple of the
step that lies in the area (141 x 141 points for 0.1 m on [0, 14]); a step that does not divide
the area leaves the last row short of the upper edge rather than outside the area.

Grids are arrays indexed ``[iy, ix]`` (rows are y, as in an image with the origin below).
"""

from __future__ import annotations

import math

import numpy as np
from jax.typing import ArrayLike

from lyapunav.analysis.evaluate import check_workload
from lyapunav.errors import AnalysisError
from lyapunav.scenario import Scenario


def grid_count(low: float, high: float, step: float) -> float:
    """The points of :func:`grid_axis` (a float: it is compared with the limits before any
    array is made, and may be huge)."""
    return math.floor((high - low) / step + 1e-9) + 1.0


def grid_axis(low: float, high: float, step: float) -> np.ndarray:
    """{low, low + step, ...} up to high (Decision (grid)): 141 points for [0, 14] by 0.1."""
    count = int(grid_count(low, high, step))
    # Rounded to 1e-10 m so that 0.1 * 6 reads 0.6, not 0.6000000000000001.
    return np.minimum(np.round(low + step * np.arange(count), 10), high)


def start_grid(scenario: Scenario, grid_step: float) -> tuple[np.ndarray, np.ndarray]:
    """The x and y axes of the grid of starts over the scenario's area."""
    x_min, x_max, y_min, y_max = scenario.area
    return grid_axis(x_min, x_max, grid_step), grid_axis(y_min, y_max, grid_step)


def grid_positions(x: ArrayLike, y: ArrayLike) -> np.ndarray:
    """The (len(y) * len(x), 2) positions (x, y) in row-major ``[iy, ix]`` order, float64: the
    grid's own values, on which the start classes are decided exactly (SPEC.md)."""
    grid_x, grid_y = np.meshgrid(np.asarray(x, np.float64), np.asarray(y, np.float64))
    return np.stack([grid_x.ravel(), grid_y.ravel()], axis=-1)


def grid_starts(x: ArrayLike, y: ArrayLike, theta0: float) -> np.ndarray:
    """The (len(y) * len(x), 3) starts (x, y, theta0) in row-major ``[iy, ix]`` order, float32
    (as the rollouts run them)."""
    positions = grid_positions(x, y)
    theta = np.full((positions.shape[0], 1), theta0)
    return np.concatenate([positions, theta], axis=-1).astype(np.float32)


def grid_size(scenario: Scenario, grid_step: float, headings: int = 1) -> str:
    """``"nx x ny starts"`` (and the headings) of a grid, for the messages of the limits."""
    x_min, x_max, y_min, y_max = scenario.area
    nx, ny = grid_count(x_min, x_max, grid_step), grid_count(y_min, y_max, grid_step)
    text = f"{nx:.7g} x {ny:.7g} starts" + (f" x {headings} headings" if headings > 1 else "")
    return text + f" ({nx * ny * headings:.3g})"


def check_step_fits(step: float, scenario: Scenario, name: str) -> None:
    """A grid step of at most the scenario's area, so that the grid has a second row and column;
    ``name`` is the option the message names."""
    x_min, x_max, y_min, y_max = scenario.area
    if step > min(x_max - x_min, y_max - y_min):
        raise AnalysisError(
            f"{name} {step:g} m is larger than the area ({x_max - x_min:g} m x "
            f"{y_max - y_min:g} m of scenario '{scenario.name}')"
        )


def check_grid_workload(
    scenario: Scenario,
    step: float,
    headings: int,
    horizon: int,
    random_starts: int | None = None,
    name: str = "grid step",
) -> None:
    """The grid (and the random starts) within the limits of
    :func:`~lyapunav.analysis.evaluate.check_workload`; ``name`` is the option of the step, for
    the message."""
    x_min, x_max, y_min, y_max = scenario.area
    starts = grid_count(x_min, x_max, step) * grid_count(y_min, y_max, step) * headings
    what = f"{name} {step:g} m gives {grid_size(scenario, step, headings)},"
    check_workload(starts, horizon, scenario, what, "choose a larger step or a shorter horizon")
    if random_starts is not None:
        what = f"{random_starts:,} random starts,"
        check_workload(random_starts, horizon, scenario, what, "choose fewer")


__all__ = [
    "check_grid_workload",
    "check_step_fits",
    "grid_axis",
    "grid_count",
    "grid_positions",
    "grid_size",
    "grid_starts",
    "start_grid",
]
