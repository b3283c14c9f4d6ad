"""One agent's row of the comparison (Sec. 3.3): its values, from its analysis, and how they read.

**Decision (navigation objectives).** The paper's objectives are to avoid the obstacles and to
reach the target or leave the area (Sec. 2.2). An agent *meets the navigation objectives* when
``goal`` or ``exit`` is the outcome of at least ``NAVIGATION_THRESHOLD`` (90%) of the feasible
starts (SPEC.md); the outcomes say how each rollout ended, so a start that passes the goal and
then collides counts as a collision. With a heading sweep, the navigation shares, the share that
passed within the goal radius (``reached``) and the mean steps to goal are over every (position,
heading) start.

**Both conventions.** Beside an agent's row, the same grid judged under the other conventions
(:class:`ConventionsCheck`: ``reproduce`` analyzes both), so that a reader sees where the
paper's check (Figure 4 literally) and ours disagree, and what the paper's check passes that
collides: the feasible starts with Delta L < 0 under ``paper`` whose rollout ends in a collision.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from lyapunav.analysis.result import LyapunovAnalysis
from lyapunav.analysis.zones import Zone
from lyapunav.errors import LyapunavError
from lyapunav.rollout import COLLISION, OUTCOME_RULE, OUTCOMES

#: Share of feasible starts whose outcome must be goal or exit (the navigation objectives).
NAVIGATION_THRESHOLD = 0.9


@dataclass(frozen=True)
class ConventionsCheck:
    """One agent's grid judged under the other conventions than its row's (module docstring)."""

    conventions: str
    verdict: str
    counted: int
    violations: int
    max_lyapunov: float | None
    passed_colliding: int  # feasible starts with Delta L < 0 under paper that collide

    @property
    def stable(self) -> bool:
        return self.verdict == "stable"


def conventions_check(result: LyapunovAnalysis, other: LyapunovAnalysis) -> ConventionsCheck:
    """``other``, the analysis of the same agent on the same grid and horizon under the other
    conventions, as it reads beside ``result``; a mismatch raises LyapunavError."""
    for key in ("grid_step", "horizon", "theta0", "value", "max_reward"):
        if result.parameters.get(key) != other.parameters.get(key):
            raise LyapunavError(
                f"the analysis under the other conventions has {key} "
                f"{other.parameters.get(key)!r}, not {result.parameters.get(key)!r}"
            )
    if other.scenario != result.scenario:
        raise LyapunavError("the analysis under the other conventions is of another scenario")
    if other.conventions == result.conventions:
        raise LyapunavError(f"both analyses use the {result.conventions} conventions")
    paper = other if other.conventions == "paper" else result
    passes = paper.counted & (paper.lyapunov_increment < 0) & ~paper.infeasible
    colliding = passes & (paper.outcome == COLLISION)
    statistics = other.statistics
    return ConventionsCheck(
        conventions=other.conventions,
        verdict=other.verdict,
        counted=int(statistics["counted"]),
        violations=int(statistics["violating"]),
        max_lyapunov=statistics["lyapunov"]["max"]["value"],
        passed_colliding=int(colliding.sum()),
    )


@dataclass(frozen=True)
class AgentRow:
    """One agent in the comparison table."""

    name: str
    verdict: str
    counted: int
    decreasing_share: float | None  # counted starts with Delta L < 0
    violations: int
    violating_area_m2: float
    zones: int
    worst_increment: float | None  # the largest Delta L among the violating starts
    worst_at: tuple[float, float] | None
    max_lyapunov: float | None
    min_increment: float | None
    feasible: int
    outcomes: dict[str, float]  # share of the feasible starts, per outcome
    mean_steps_to_goal: float | None
    horizon: int
    conventions: str = "strict"
    outcome_rule: str = OUTCOME_RULE
    reached: float | None = None  # share of the feasible starts that passed the goal radius
    zone_list: list[Zone] = field(default_factory=list, repr=False)
    # beyond the grid (None where the analysis lacks the section)
    certificate_bound: float | None = None
    certificate_confidence: float | None = None
    certificate_statement: str | None = None
    headings: int | None = None
    worst_heading: float | None = None
    worst_heading_violating: int | None = None
    profile: bool = False
    stable_from_n: int | None = None
    first_stable_n: int | None = None
    counterexamples_found: int | None = None
    counterexamples_searched: int | None = None
    counterexample_worst: float | None = None
    cross_check: ConventionsCheck | None = None  # the grid under the other conventions
    improved_from: str | None = None  # the agent of the comparison that guided training improved

    @property
    def stable(self) -> bool:
        """Whether the agent's verdict is stable (Eq. 19 at every counted start)."""
        return self.verdict == "stable"

    @property
    def navigation_share(self) -> float:
        """Share of feasible starts whose outcome is goal or exit (how the rollout ended)."""
        return self.outcomes.get("goal", 0.0) + self.outcomes.get("exit", 0.0)

    @property
    def navigates(self) -> bool:
        """Whether the agent meets the navigation objectives (Decision)."""
        return self.navigation_share >= NAVIGATION_THRESHOLD

    def to_dict(self) -> dict[str, Any]:
        """The row as comparison.json lists it (the zones in full, the judgments added)."""
        data = asdict(self)
        data.pop("zone_list")
        data["zones_detail"] = [zone.to_dict() for zone in self.zone_list]
        data["navigation_share"] = self.navigation_share
        data["navigates"] = self.navigates
        data["stable"] = self.stable
        return data


def agent_row(
    name: str,
    result: LyapunovAnalysis,
    other: LyapunovAnalysis | None = None,
    improved_from: str | None = None,
) -> AgentRow:
    """The comparison row of one analysis; ``other``: the same grid under the other conventions
    (:func:`conventions_check`); ``improved_from``: the name of the agent of the comparison that
    guided training (``improve``) started from."""
    statistics = result.statistics
    counted = int(statistics["counted"])
    decreasing = int((result.counted & (result.lyapunov_increment < 0)).sum())
    feasible_outcomes, reached = statistics["outcomes_all_feasible"], result.reached_count()
    headings = getattr(result, "headings", None)
    if headings is not None:
        feasible_outcomes, reached = headings.outcomes(), headings.reached_count()
    feasible = int(sum(feasible_outcomes.values()))
    zones = result.zones
    worst = zones[0] if zones else None
    return AgentRow(
        name=name,
        verdict=result.verdict,
        counted=counted,
        decreasing_share=decreasing / counted if counted else None,
        violations=int(statistics["violating"]),
        violating_area_m2=float(statistics["violating_area_m2"]),
        zones=len(zones),
        worst_increment=None if worst is None else worst.worst_increment,
        worst_at=None if worst is None else tuple(worst.worst_at),
        max_lyapunov=statistics["lyapunov"]["max"]["value"],
        min_increment=statistics["lyapunov_increment"]["min"]["value"],
        feasible=feasible,
        outcomes={
            outcome: (feasible_outcomes[outcome] / feasible if feasible else 0.0)
            for outcome in OUTCOMES
        },
        mean_steps_to_goal=result.mean_steps_to_goal(),
        horizon=int(result.parameters["horizon"]),
        conventions=result.conventions,
        outcome_rule=result.outcome_rule,
        reached=reached / feasible if reached is not None and feasible else None,
        zone_list=list(zones),
        cross_check=None if other is None else conventions_check(result, other),
        improved_from=improved_from,
        **_beyond(result),
    )


def _beyond(result: LyapunovAnalysis) -> dict[str, Any]:
    """The row's values from the sections beyond the grid that the analysis holds."""
    values: dict[str, Any] = {}
    check = getattr(result, "certificate", None)
    if check is not None:
        values["certificate_bound"] = check.certificate.upper_bound
        values["certificate_confidence"] = check.certificate.confidence
        values["certificate_statement"] = check.statement()
    sweep = getattr(result, "headings", None)
    if sweep is not None:
        worst = sweep.worst_heading
        values["headings"] = sweep.count
        values["worst_heading"] = float(sweep.theta[worst])
        values["worst_heading_violating"] = int(sweep.violating[worst].sum())
    profile = getattr(result, "profile", None)
    if profile is not None:
        values["profile"] = True
        values["stable_from_n"] = profile.stable_from_n
        values["first_stable_n"] = profile.first_stable_n
    search = getattr(result, "counterexamples", None)
    if search is not None:
        values["counterexamples_found"] = len(search.counterexamples)
        values["counterexamples_searched"] = search.evaluated
        if search.found:
            values["counterexample_worst"] = search.counterexamples[0].lyapunov_increment
    return values


# -- how the values read ---------------------------------------------------------------------------


def as_number(value: float | None, digits: int = 4) -> str:
    """A value with ``digits`` decimals, "-" where there is none (or it is not finite)."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}"


def as_percent(share: float | None) -> str:
    """A share as a percentage with one decimal, "-" where there is none."""
    return "-" if share is None else f"{100 * share:.1f}%"


def as_point(point: Sequence[float] | None) -> str:
    """A point (x, y) as "(x, y)", "-" where there is none."""
    return "-" if point is None else f"({point[0]:g}, {point[1]:g})"


__all__ = [
    "NAVIGATION_THRESHOLD",
    "AgentRow",
    "ConventionsCheck",
    "agent_row",
    "as_number",
    "as_percent",
    "as_point",
    "conventions_check",
]
