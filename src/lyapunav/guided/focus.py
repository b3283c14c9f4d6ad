"""Focused training starts: direct training to where an agent is not stable.

The paper suggests using the zones where the Lyapunov function does not decrease (Eq. 19) to
direct further training. The focus is a start sampler of the trainer
(:mod:`lyapunav.training.starts`, :func:`focus_sampler`): :func:`training_start` draws the start,
and a :class:`StartFocus` is its state, data in the training state: the *focus starts* of an
analysis, the counted grid starts that break Eq. 19 (the violation zones) and the feasible starts
from which it does not navigate (its rollout collided, or ended neither at the goal nor by the
exit), at their start heading (with a heading sweep, every (position, heading) start that does
so, at its heading), with any further starts (the counterexamples of a search), and the share of
episodes that start from them. The other episodes start
from the scenario's start distribution (:func:`lyapunav.env.navigation.sample_start`).

**Decision (where in a focus cell).** A focused episode starts at a uniform point of the grid
cell of a focus start (the square of one grid step centred on it), with the start heading the
analysis used there, so that training covers the zone rather than its grid points only. Where
part of the cell is in collision or outside the area, the episode starts at the grid start
itself, which is feasible. Which cells are wholly free is decided once, on the host, from the
1-Lipschitz obstacle distance (free when dist_obs - collision distance >= the half-diagonal of
the cell, and the cell inside the area), so the training step checks nothing (an in-program
check cost 13% of a single agent's training throughput).

The focus array has a fixed capacity (a power of two at least the number of focus starts), so
that analyses of about the same size share one compiled training program.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from lyapunav import dynamics
from lyapunav.env.navigation import sample_start
from lyapunav.errors import PresetError, located
from lyapunav.rollout import OUTCOMES
from lyapunav.scenario import Scenario
from lyapunav.training.starts import StartSampler

DEFAULT_SHARE = 0.5


class StartFocus(NamedTuple):
    """Where a share of the training episodes start (one agent's; stacked over a population)."""

    points: jnp.ndarray  # (capacity, 3) float32: x, y, theta of the focus starts
    count: jnp.ndarray  # int32: the rows of ``points`` in use
    share: jnp.ndarray  # float32: the share of episodes that start from them
    half_cell: jnp.ndarray  # (2,) float32: half the grid step in x and y
    spread: jnp.ndarray  # (capacity,) float32: 1 where the whole cell is free, else 0


def capacity_for(count: int) -> int:
    """The smallest power of two at least ``count`` (and 1)."""
    return 1 << max(int(count) - 1, 0).bit_length()


def no_focus(capacity: int = 1) -> StartFocus:
    """Every episode from the scenario's start distribution."""
    return StartFocus(
        points=jnp.zeros((capacity, 3), jnp.float32),
        count=jnp.zeros((), jnp.int32),
        share=jnp.zeros((), jnp.float32),
        half_cell=jnp.zeros((2,), jnp.float32),
        spread=jnp.zeros((capacity,), jnp.float32),
    )


def free_cells(scenario: Scenario, points: np.ndarray, half_cell: np.ndarray) -> np.ndarray:
    """(count,) bool: whether the whole cell of each point is feasible (the module's Decision)."""
    points = np.asarray(points, np.float32).reshape(-1, 3)
    if points.shape[0] == 0:
        return np.zeros(0, bool)
    x_min, x_max, y_min, y_max = scenario.area
    low, high = points[:, :2] - half_cell, points[:, :2] + half_cell
    inside = (low[:, 0] >= x_min) & (high[:, 0] <= x_max)
    inside &= (low[:, 1] >= y_min) & (high[:, 1] <= y_max)
    clearance = np.asarray(dynamics.obstacle_distance(scenario, points[:, :2]))
    return inside & (clearance - scenario.collision_distance >= float(np.hypot(*half_cell)))


def focus_at(
    scenario: Scenario,
    points: np.ndarray,
    share: float,
    half_cell: ArrayLike,
    capacity: int | None = None,
) -> StartFocus:
    """The focus on given starts (count, 3) = (x, y, theta) with cells of half-widths
    ``half_cell`` (x, y), padded to ``capacity`` rows (default :func:`capacity_for`)."""
    share = check_share(share)
    points = np.asarray(points, np.float32).reshape(-1, 3)
    count = points.shape[0]
    half = np.broadcast_to(np.asarray(half_cell, np.float32), (2,))
    capacity = capacity_for(count) if capacity is None else int(capacity)
    padded = np.zeros((capacity, 3), np.float32)
    padded[:count] = points
    spread = np.zeros(capacity, np.float32)
    spread[:count] = free_cells(scenario, points, half)
    return StartFocus(
        points=jnp.asarray(padded),
        count=jnp.asarray(count, jnp.int32),
        share=jnp.asarray(share if count else 0.0, jnp.float32),
        half_cell=jnp.asarray(half),
        spread=jnp.asarray(spread),
    )


def failing(analysis: Any) -> np.ndarray:
    """bool, the shape of the outcome grids (with a sweep (K, ny, nx)): the starts that break
    Eq. 19 and the feasible starts that do not navigate (collision or none)."""
    grids = analysis if analysis.headings is None else analysis.headings
    lost = np.isin(grids.outcome, [OUTCOMES.index("collision"), OUTCOMES.index("none")])
    return np.asarray(grids.violating | (~analysis.infeasible & lost))


def focus_mask(analysis: Any) -> np.ndarray:
    """(ny, nx) bool: the positions with a focus start (at some heading of a sweep)."""
    mask = failing(analysis)
    return mask if analysis.headings is None else mask.any(axis=0)


def focus_points(analysis: Any, extra: np.ndarray | None = None) -> np.ndarray:
    """(count, 3) float32: the focus starts of an analysis as (x, y, theta0), at their heading
    (every failing heading of a sweep), then the ``extra`` starts (count, 3)."""
    mask = failing(analysis)
    if analysis.headings is None:
        rows, columns = np.nonzero(mask)
        heading = np.asarray(analysis.start_heading)[rows, columns]
    else:
        index, rows, columns = np.nonzero(mask)
        heading = np.asarray(analysis.headings.theta)[index]
    points = np.stack([analysis.x[columns], analysis.y[rows], heading], axis=-1)
    if extra is not None:
        points = np.concatenate([points, np.asarray(extra, np.float64).reshape(-1, 3)])
    return points.astype(np.float32)


def check_share(share: float) -> float:
    share = float(share)
    if not 0.0 <= share <= 1.0:
        raise PresetError(located("--focus-share", None, f"must be in [0, 1] (got {share:g})"))
    return share


def focus_from_analysis(
    analysis: Any,
    share: float = DEFAULT_SHARE,
    capacity: int = 1,
    extra: np.ndarray | None = None,
) -> StartFocus:
    """The focus of an analysis (:class:`~lyapunav.analysis.result.LyapunovAnalysis`) at
    ``share``, with the ``extra`` starts (count, 3) too (:func:`focus_points`), with room for at
    least ``capacity`` focus starts (:func:`capacity_for` of the larger of the two), so that
    successive retrainings can share one compiled program.

    Without focus starts (a stable agent that always navigates), every episode starts from the
    scenario's start distribution.
    """
    step = float(analysis.parameters["grid_step"])
    points = focus_points(analysis, extra)
    rows = capacity_for(max(points.shape[0], int(capacity)))
    return focus_at(analysis.scenario, points, share, step / 2, rows)


def focused_start(focus: StartFocus, key: jax.Array) -> jnp.ndarray:
    """A point of the cell of a uniformly chosen focus start (see the module's Decision)."""
    key_index, key_offset = jax.random.split(key)
    index = jax.random.randint(key_index, (), 0, jnp.maximum(focus.count, 1))
    grid_start = focus.points[index]
    offset = jax.random.uniform(key_offset, (2,), minval=-1.0, maxval=1.0) * focus.half_cell
    xy = grid_start[:2] + offset * focus.spread[index]
    return jnp.concatenate([xy, grid_start[2:]]).astype(jnp.float32)


def training_start(scenario: Scenario, focus: StartFocus, key: jax.Array) -> jnp.ndarray:
    """One training start: from the focus with probability ``focus.share`` (and focus starts),
    else from the scenario's start distribution, drawn with ``key`` itself so that training
    without focus draws the starts it always did."""
    focus_key = jax.random.fold_in(key, 1)
    choose_key, point_key = jax.random.split(focus_key)
    focused = (focus.count > 0) & (jax.random.uniform(choose_key) < focus.share)
    return jnp.where(focused, focused_start(focus, point_key), sample_start(scenario, key))


def focus_sampler(focus: StartFocus) -> StartSampler:
    """The trainer's start sampler for ``focus``: :func:`training_start` with it as its state
    (:func:`no_focus` of the capacity of a run's focus: the shapes of a checkpoint to restore)."""
    return StartSampler(training_start, focus)
