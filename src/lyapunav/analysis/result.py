"""The result of an analysis: the grids of Eq. 19 over the starts, and what follows from them.

:class:`LyapunovAnalysis` holds the data (the values at s_0 and s_n, the final states, outcomes,
the infeasible starts, the sections beyond the grid) and derives the rest: L and Delta_n L, the
masks and the verdict (:class:`~lyapunav.analysis.classify.Eq19Starts`), the violation zones
(:mod:`lyapunav.analysis.zones`) and the statistics. Saving and loading are
:mod:`lyapunav.analysis.store`'s.

**Decisions** (SPEC.md, Lyapunov analysis). The analysis' conventions (``parameters
["conventions"]``, :mod:`lyapunav.analysis.conventions`): under ``strict`` a rollout that terminates
stays where it ended, so s_n is its final state, and the starts already in collision or outside
the area (*infeasible*, decided exactly) are reported apart and not counted; under ``paper`` the
closed loop runs all n steps and the infeasible starts are counted. Starts with L <= 0 (the
target peak, reward(s_0) >= MaxReward) are reported apart and not counted. The verdict is
*stable* when every counted start has L > 0 and Delta_n L < 0 (and some start is counted).

Each start has a navigation outcome (``outcome``, how its rollout ended, by the rule
``parameters["outcome_rule"]`` names: :data:`~lyapunav.rollout.OUTCOME_RULE`, or that of older
files, :data:`~lyapunav.analysis.conventions.LEGACY_OUTCOME_RULE`), ``reached`` (it passed within
the goal radius while running) and ``goal_step``, the first step j at which s_j was within the goal
radius while running (-1: never), from which the comparison takes its mean steps to goal.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lyapunav.analysis import store
from lyapunav.analysis.certificate import RandomStartCheck
from lyapunav.analysis.classify import Eq19Starts
from lyapunav.analysis.conventions import DEFAULT_CONVENTIONS, LEGACY_OUTCOME_RULE
from lyapunav.analysis.headings import SWEEP_ARRAYS, HeadingSweep
from lyapunav.analysis.horizon import HorizonProfile
from lyapunav.analysis.search import Falsification
from lyapunav.analysis.zones import Zone, cell_area, outcome_counts, violation_zones
from lyapunav.errors import AnalysisError
from lyapunav.rollout import GOAL, OUTCOMES
from lyapunav.scenario import Scenario


def _extreme(
    values: np.ndarray, mask: np.ndarray, x: np.ndarray, y: np.ndarray, largest: bool
) -> dict[str, Any]:
    """The largest (or smallest) value where ``mask``, and where it is (None without one)."""
    candidates = np.where(mask & ~np.isnan(values), values, -np.inf if largest else np.inf)
    if not mask.any() or not np.isfinite(candidates).any():
        return {"value": None, "at": None}
    flat = int(np.argmax(candidates) if largest else np.argmin(candidates))
    row, column = np.unravel_index(flat, values.shape)
    return {"value": float(values[row, column]), "at": [float(x[column]), float(y[row])]}


@dataclass(frozen=True, eq=False)
class LyapunovAnalysis(Eq19Starts):
    """The result of :func:`lyapunav.analyze`: the grids of Eq. 19, masks, statistics, zones,
    verdict; saved and loaded by :mod:`lyapunav.analysis.store`.

    Grids are (ny, nx) arrays indexed ``[iy, ix]`` at positions ``x[ix]``, ``y[iy]``.
    ``outcome`` holds codes into :data:`~lyapunav.rollout.OUTCOMES`. L, Delta_n L, the masks
    and the verdict come from :class:`~lyapunav.analysis.classify.Eq19Starts`.
    """

    scenario: Scenario
    parameters: dict[str, Any]
    policy: dict[str, Any]
    x: np.ndarray
    y: np.ndarray
    value_start: np.ndarray  # reward(s_0), or V(s_0)
    value_end: np.ndarray  # reward(s_n), or V(s_n)
    final_state: np.ndarray  # (ny, nx, 3)
    end_step: np.ndarray
    outcome: np.ndarray
    termination: np.ndarray  # how each rollout ended: NONE (running), EXIT or COLLISION
    infeasible: np.ndarray
    elapsed_s: float = 0.0
    goal_step: np.ndarray | None = None  # first step within the goal radius, -1: never
    reached: np.ndarray | None = None  # bool: passed within the goal radius while running
    # Beyond the grid (each None when not asked for): the heading sweep (the grids above are then
    # the worst case over the headings), the horizon profile, the random-start certificate and
    # the counterexample search.
    headings: HeadingSweep | None = None
    profile: HorizonProfile | None = None
    certificate: RandomStartCheck | None = None
    counterexamples: Falsification | None = None

    # -- Eq. 19 and the masks ------------------------------------------------------------
    @property
    def max_reward(self) -> float:
        """MaxReward of Eq. 19 (the scenario's unless the analysis was given another)."""
        return float(self.parameters["max_reward"])

    @property
    def conventions(self) -> str:
        """The conventions of the analysis, ``strict`` or ``paper`` (SPEC.md)."""
        return str(self.parameters.get("conventions", DEFAULT_CONVENTIONS))

    @property
    def outcome_rule(self) -> str:
        """The rule the outcomes were given by (a key of
        :data:`~lyapunav.analysis.conventions.OUTCOME_RULES`)."""
        return str(self.parameters.get("outcome_rule", LEGACY_OUTCOME_RULE))

    @property
    def reached_goal(self) -> np.ndarray | None:
        """(ny, nx) bool: the starts that passed within the goal radius while running (with a
        sweep, at the worst heading); from the outcomes where the analysis predates it."""
        if self.reached is not None:
            return self.reached
        return self.outcome == GOAL if self.outcome_rule == LEGACY_OUTCOME_RULE else None

    @property
    def outcome_names(self) -> np.ndarray:
        """The navigation outcome of every start as strings (goal, exit, collision, none)."""
        return np.asarray(OUTCOMES)[self.outcome]

    @functools.cached_property
    def _zones(self) -> tuple[np.ndarray, list[Zone]]:
        increment = self.lyapunov_increment
        return violation_zones(self.violating, increment, self.x, self.y, self.outcome)

    @property
    def zone_labels(self) -> np.ndarray:
        """(ny, nx) int32: 0 outside the violation zones, k in zone k (zone 1 is the worst)."""
        return self._zones[0]

    @property
    def zones(self) -> list[Zone]:
        """The violation zones, the worst first (:mod:`lyapunav.analysis.zones`)."""
        return self._zones[1]

    @property
    def start_heading(self) -> np.ndarray:
        """(ny, nx): the start heading of each grid start (the worst heading with a sweep)."""
        if self.headings is not None:
            return self.headings.worst_theta
        return np.full(self.infeasible.shape, float(self.parameters["theta0"]))

    @property
    def grid_headings(self) -> np.ndarray:
        """The start headings the grid was analyzed at: theta0, or the sweep's."""
        if self.headings is not None:
            return self.headings.theta
        return np.asarray([float(self.parameters["theta0"])])

    def at_heading(self, index: int) -> LyapunovAnalysis:
        """The analysis of one heading of the sweep, as if it had been run alone."""
        if self.headings is None:
            raise AnalysisError("this analysis has no heading sweep")
        sweep = self.headings
        parameters = {**self.parameters, "theta0": float(sweep.theta[index]), "headings": None}
        return LyapunovAnalysis(
            scenario=self.scenario,
            parameters=parameters,
            policy=self.policy,
            x=self.x,
            y=self.y,
            **{name: getattr(sweep, name)[index] for name in SWEEP_ARRAYS},
            infeasible=self.infeasible,
        )

    def reached_count(self) -> int | None:
        """Feasible starts of the grids that passed within the goal radius (with a sweep, at
        each position's worst heading, as the outcomes); None where the analysis does not know."""
        reached = self.reached_goal
        return None if reached is None else int((reached & ~self.infeasible).sum())

    def mean_steps_to_goal(self) -> float | None:
        """Mean first step within the goal radius over the feasible starts whose outcome is
        goal (every heading of a sweep); None without such starts or without ``goal_step``."""
        if self.headings is not None:
            feasible = np.broadcast_to(~self.infeasible, self.headings.outcome.shape)
            outcome, goal_step = self.headings.outcome, self.headings.goal_step
        elif self.goal_step is not None:
            feasible, outcome, goal_step = ~self.infeasible, self.outcome, self.goal_step
        else:
            return None
        reached = feasible & (outcome == OUTCOMES.index("goal"))
        return float(np.mean(goal_step[reached])) if reached.any() else None

    @functools.cached_property
    def statistics(self) -> dict[str, Any]:
        """Counts, extremes over the counted starts (the paper's max L, min Delta L), outcomes."""
        counted, x, y = self.counted, self.x, self.y
        counted_count = int(counted.sum())
        violating = int(self.violating.sum())
        feasible = int((~self.infeasible).sum())
        reached = self.reached_count()
        return {
            "starts": int(self.infeasible.size),
            "infeasible": int(self.infeasible.sum()),
            "peak": int(self.peak.sum()),
            "counted": counted_count,
            "violating": violating,
            "violating_fraction": violating / counted_count if counted_count else None,
            "violating_area_m2": round(violating * cell_area(x, y), 10),
            "zones": len(self.zones),
            "lyapunov": {
                "max": _extreme(self.lyapunov, counted, x, y, largest=True),
                "min": _extreme(self.lyapunov, counted, x, y, largest=False),
            },
            "lyapunov_increment": {
                "max": _extreme(self.lyapunov_increment, counted, x, y, largest=True),
                "min": _extreme(self.lyapunov_increment, counted, x, y, largest=False),
            },
            "outcomes": outcome_counts(self.outcome[counted]),
            "outcomes_all_feasible": outcome_counts(self.outcome[~self.infeasible]),
            "violating_share_of_feasible": int((self.violating & ~self.infeasible).sum()) / feasible
            if feasible
            else None,
            "reached": reached,
            "reached_share_of_feasible": reached / feasible
            if reached is not None and feasible
            else None,
            "mean_steps_to_goal": self.mean_steps_to_goal(),
        }

    # -- saving and loading (lyapunav.analysis.store) ------------------------------------
    def grids(self) -> dict[str, np.ndarray]:
        """The arrays saved in analysis.npz (the sections' after the grids)."""
        return store.analysis_arrays(self)

    def summary(self) -> dict[str, Any]:
        """The content of analysis.json (without the grids)."""
        return store.analysis_document(self)

    def save(self, folder: str | Path) -> Path:
        """Write ``folder/analysis.npz`` then ``folder/analysis.json``, atomically
        (:func:`~lyapunav.analysis.store.save_analysis`)."""
        return store.save_analysis(self, folder)

    @classmethod
    def load(cls, folder: str | Path) -> LyapunovAnalysis:
        """Read a saved analysis (never unpickles); any problem raises AnalysisError."""
        return store.read_analysis(folder, cls)


def load_analysis(folder: str | Path) -> LyapunovAnalysis:
    """Read ``analysis.json`` and ``analysis.npz`` from a folder (or either file's path).

    The grids are read with ``allow_pickle=False``; shapes, types and the consistency of the two
    files (the sha256 of analysis.npz recorded in analysis.json, the verdict and counts
    recomputed from the grids) are checked (:func:`~lyapunav.analysis.store.read_analysis`).
    Files of format versions 1 (before the sections beyond the grid and ``goal_step``) and 2
    (before ``reached`` and the conventions) load too, and say that they use the strict
    conventions and the old outcome rule
    (:data:`~lyapunav.analysis.conventions.LEGACY_OUTCOME_RULE`); so do files without the sha256.
    """
    return LyapunovAnalysis.load(folder)


__all__ = ["LyapunovAnalysis", "load_analysis"]
