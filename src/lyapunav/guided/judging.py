"""How :func:`lyapunav.guided.improve.improve` judges an agent: the judging analysis (the grid,
the horizon, the conventions and a heading sweep), the counterexample search that a done agent
must also pass, and the candidates of a round's retraining runs."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from lyapunav.agent import Agent, load_agent
from lyapunav.analysis.analyze import analyze
from lyapunav.analysis.compare import NAVIGATION_THRESHOLD
from lyapunav.analysis.conventions import DEFAULT_CONVENTIONS, Conventions
from lyapunav.analysis.falsify import falsify
from lyapunav.analysis.headings import checked_headings
from lyapunav.errors import AnalysisError, PresetError, located
from lyapunav.guided.tracking import StabilityMetrics, best_stable, rank

#: The share of the feasible starts from which a done agent reaches the goal or exits.
DEFAULT_GOAL_SHARE = 0.99
#: The counterexample search's budget (rollouts) of the stopping rule with a heading sweep.
FALSIFY_BUDGET = 20_000
#: The candidates of a round, per seed.
CANDIDATE_KINDS = ("best-stable", "last")

Log = Callable[[str], None]


@dataclass(frozen=True)
class Judged:
    """An agent and its analysis on the judging grid (with the sweep, if any), and the starts of
    the counterexample search's finds (None: not searched)."""

    name: str
    agent: Agent
    analysis: Any  # LyapunovAnalysis
    metrics: StabilityMetrics
    counterexamples: np.ndarray | None = None  # (count, 3): x, y, theta
    seed: int | None = None  # the retraining seed of a round's candidate

    @property
    def navigates(self) -> bool:
        return self.reaches(NAVIGATION_THRESHOLD)

    def reaches(self, share: float) -> bool:
        """Whether it reaches the goal or exits from at least ``share`` of the feasible starts
        (every heading of a sweep)."""
        reached = self.metrics.share(self.metrics.navigating)
        return reached is not None and reached >= share

    @property
    def found_counterexamples(self) -> bool:
        return self.counterexamples is not None and self.counterexamples.shape[0] > 0

    def done(self, goal_share: float = DEFAULT_GOAL_SHARE) -> bool:
        """Stable (at every heading of a sweep), reaching the goal or exiting from
        ``goal_share`` of the feasible starts, and without a counterexample found: nothing left
        to improve."""
        return self.analysis.stable and self.reaches(goal_share) and not self.found_counterexamples

    def better_than(self, other: Judged) -> bool:
        """The best-stable order (:func:`lyapunav.guided.tracking.better`): meeting the
        navigation objectives first, then fewer violating starts, then more goal-or-exit."""
        return rank(self.metrics) < rank(other.metrics)

    def to_dict(self) -> dict[str, Any]:
        statistics = self.analysis.statistics
        searched = self.counterexamples
        return {
            "name": self.name,
            "path": None if self.agent.path is None else str(self.agent.path),
            "verdict": self.analysis.verdict,
            "navigates": self.navigates,
            "violating_area_m2": statistics["violating_area_m2"],
            "zones": statistics["zones"],
            **self.metrics.to_dict(),
            "counterexamples": None if searched is None else searched.tolist(),
        }


@dataclass(frozen=True)
class Judging:
    """How improve judges an agent: the analysis (grid, horizon, conventions, heading sweep)
    and the budget of the counterexample search that a done agent must also pass."""

    grid_step: float
    horizon: int
    conventions: Conventions = DEFAULT_CONVENTIONS
    headings: tuple[float, ...] | None = None
    counterexamples: int = 0

    @property
    def heading_count(self) -> int:
        return 1 if self.headings is None else len(self.headings)

    def judge(self, name: str, agent: Agent, folder: Path) -> Judged:
        """Analyze an agent, save the analysis in ``folder``."""
        analysis = analyze(
            agent,
            grid_step=self.grid_step,
            horizon=self.horizon,
            conventions=self.conventions,
            headings=None if self.headings is None else list(self.headings),
            progress=False,
        )
        analysis.save(folder)
        episodes, steps = agent.metadata.get("episodes", 0), agent.metadata.get("steps", 0)
        return Judged(name, agent, analysis, StabilityMetrics.of(analysis, episodes, steps))

    def searched(self, judged: Judged, say: Log) -> Judged:
        """``judged`` with the counterexample search's finds, if it is done on the grid and not
        yet searched (over (x, y, theta) with a sweep, else at theta0 = 0)."""
        if self.counterexamples <= 0 or judged.counterexamples is not None:
            return judged
        if not (judged.analysis.stable and judged.navigates):
            return judged
        found = falsify(
            judged.agent,
            horizon=self.horizon,
            budget=self.counterexamples,
            theta=None if self.headings is not None else 0.0,
            analysis=judged.analysis,
            conventions=self.conventions,
        )
        points = np.asarray([item.start for item in found.counterexamples], np.float64)
        say(f"{judged.name}: {found.statement()}")
        return replace(judged, counterexamples=points.reshape(-1, 3))

    def candidates(self, runs: list[Any], name: str, folder: Path) -> list[Judged]:
        """Every new candidate of a round's retraining runs, judged."""
        return [
            replace(
                self.judge(
                    f"{name}/seed-{status.seed}/{kind}",
                    load_agent(result.agent_dir(status.seed, kind)),
                    folder / "candidates" / f"seed-{status.seed}-{kind}",
                ),
                seed=status.seed,
            )
            for result in runs
            for status in result.agents
            for kind in CANDIDATE_KINDS
            if new_candidate(status, kind)
        ]

    def to_dict(self) -> dict[str, Any]:
        return {
            "grid_step": self.grid_step,
            "horizon": self.horizon,
            "conventions": self.conventions,
            "headings": None if self.headings is None else list(self.headings),
            "counterexample_budget": self.counterexamples,
        }


def judge(
    name: str,
    agent: Agent,
    grid_step: float,
    horizon: int,
    folder: Path,
    conventions: Conventions = DEFAULT_CONVENTIONS,
) -> Judged:
    """Analyze an agent on the judging grid, under ``conventions`` (SPEC.md: ``strict`` or
    ``paper``), and save the analysis in ``folder``."""
    return Judging(grid_step, horizon, conventions).judge(name, agent, folder)


def checked_sweep(headings: Any) -> tuple[float, ...] | None:
    """The judging sweep's headings (theta0 = 0 first), checked; None: no sweep."""
    try:
        theta = checked_headings(headings, 0.0)
    except AnalysisError as error:
        raise PresetError(f"--headings: {str(error).removeprefix('headings: ')}") from None
    return None if theta is None else tuple(float(value) for value in theta)


def checked_budget(counterexamples: Any, headings: Any) -> int:
    """The counterexample search's budget: as given, else :data:`FALSIFY_BUDGET` with a sweep."""
    if counterexamples is None:
        return FALSIFY_BUDGET if headings is not None else 0
    if isinstance(counterexamples, bool) or not isinstance(counterexamples, int):
        problem = f"must be a whole number of rollouts (got {counterexamples!r})"
        raise PresetError(located("--counterexamples", None, problem))
    if counterexamples < 0:
        problem = f"must be 0 (no search) or more (got {counterexamples})"
        raise PresetError(located("--counterexamples", None, problem))
    return counterexamples


def new_candidate(status: Any, kind: str) -> bool:
    """Whether a seed saved this kind of agent, other than the agent it started from (a
    best-stable agent at episode 0 is the start: no tracked snapshot beat it)."""
    if kind == "best-stable":
        tracked = best_stable(status)
        return tracked is not None and tracked.episode > 0
    return True


def line(judged: Judged) -> str:
    """One line of the log: an agent's verdict and outcomes."""
    metrics = judged.metrics
    return (
        f"{judged.name}: {judged.analysis.verdict}, {metrics.violating} of {metrics.counted} "
        f"counted starts violating; goal {_percent(metrics.share(metrics.goal))}, exit "
        f"{_percent(metrics.share(metrics.exit))}, collision "
        f"{_percent(metrics.share(metrics.collision))}"
    )


def _percent(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}%"
