"""The screen of the stability tracking: skip the analysis of a snapshot that cannot be better.

A tracked snapshot is kept as ``best-stable`` only if it is better than the member's best so far
in the order of :func:`lyapunav.guided.tracking.better`. When that best meets the navigation
objectives, a better snapshot must meet them too and break Eq. 19 at no more starts (positions,
with a sweep) than the best does. The number of violating starts among any subset of the grid is a
lower bound on the number over the whole grid, so a snapshot that breaks Eq. 19 at more of the
*suspects* (the grid starts at which any full analysis of the run found a violation) than the best
does over the whole grid cannot be better, and its full analysis is skipped. The skip is exact in
that sense: the run keeps the same best-stable snapshots, the same trust-region anchors, the same
weights as without the screen (a screened snapshot has no metrics: its progress.csv cells are
empty).

Why (measured on the paper's map, :func:`lyapunav.guided.improve`): the tracking analysis on the
0.1 m grid costs about 1.1 s per snapshot on one CPU core, 98 of the 178 s of a retraining round
(4 agents, 21 snapshots each), and after the first rounds most snapshots break Eq. 19 at 1.5 to 5
times as many starts as the best so far, mostly at the same places (the sides of the blocks).

The suspects are evaluated as the grid evaluates them (the same start classes from the grid's
float64 values, :func:`lyapunav.analysis.evaluate.evaluate_starts`), padded to a power of two so
that few programs are compiled.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from lyapunav.analysis.classify import classify, lyapunov_function, lyapunov_increment
from lyapunav.analysis.evaluate import evaluate_starts
from lyapunav.analysis.grid import grid_positions, grid_starts, start_grid
from lyapunav.scenario import Scenario

#: The fewest starts a screen evaluates (the suspects padded by repeating one of them).
SMALLEST_BATCH = 256


def padded_size(count: int) -> int:
    """The batch a screen of ``count`` suspects runs: the next power of two, at least
    :data:`SMALLEST_BATCH`."""
    return max(SMALLEST_BATCH, 1 << max(count - 1, 0).bit_length())


class Screen:
    """The suspects of one tracked run on its tracking grid, and the lower bound they give.

    ``headings``: the start headings of the grid (theta0 = 0 alone without a sweep). Starts are
    numbered as the analysis runs them: heading by heading, each heading's grid row-major.
    """

    def __init__(
        self, scenario: Scenario, grid_step: float, horizon: int, headings: Sequence[float]
    ) -> None:
        x, y = start_grid(scenario, grid_step)
        self.scenario = scenario
        self.horizon = horizon
        self.positions = grid_positions(x, y)
        self.starts = np.concatenate([grid_starts(x, y, theta) for theta in headings])
        self.suspects = np.zeros(self.starts.shape[0], bool)
        self.required: int | None = None  # goal-or-exit starts that meet the objectives

    @classmethod
    def of(cls, scenario: Scenario, spec: Any) -> Screen:
        """The screen of a :class:`~lyapunav.guided.tracking.TrackingSpec`'s grid."""
        headings = (0.0,) if spec.headings is None else spec.headings
        return cls(scenario, spec.grid_step, spec.horizon, headings)

    @property
    def count(self) -> int:
        return int(self.suspects.sum())

    def learn(self, analysis: Any, required: int) -> None:
        """Add the starts at which a full analysis of the tracking grid found a violation;
        ``required``: the goal-or-exit starts that meet the navigation objectives there."""
        self.required = required
        sweep = getattr(analysis, "headings", None)
        violating = analysis.violating if sweep is None else sweep.violating
        self.suspects |= np.asarray(violating, bool).ravel()

    def lower_bound(self, policy: Any) -> int:
        """The violating positions among the suspects: at most the policy's over the grid."""
        chosen = np.flatnonzero(self.suspects)
        if chosen.size == 0:
            return 0
        batch = np.resize(chosen, padded_size(chosen.size))  # repeats: counted once below
        position = batch % self.positions.shape[0]
        out = evaluate_starts(
            policy,
            self.scenario,
            self.starts[batch],
            self.horizon,
            critic=False,
            chunk=batch.size,
            progress=False,
            positions=self.positions[position],
        )
        lyapunov = lyapunov_function(self.scenario.max_reward, out["value_start"])
        increment = lyapunov_increment(out["value_start"], out["value_end"])
        violating = classify(out["infeasible"], lyapunov, increment).violating
        return int(np.unique(position[violating]).size)
