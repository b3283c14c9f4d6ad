"""The comparison in words, in the spirit of Sec. 3.3 for agents K and J: which agent is stable,
which meets the navigation objectives, and which zones need more training (the largest, named by
where they lie in the area). The verdicts are under the analyses' conventions, which the words
name (``strict`` or ``paper``, :mod:`lyapunav.analysis.conventions`).
"""

from __future__ import annotations

from collections.abc import Sequence

from lyapunav.analysis.rows import (
    NAVIGATION_THRESHOLD,
    AgentRow,
    as_number,
    as_percent,
    as_point,
)

#: Zones named in the conclusion, per agent.
ZONES_IN_WORDS = 3


_PLACES = (
    ("bottom-left", "bottom", "bottom-right"),
    ("left", "centre", "right"),
    ("top-left", "top", "top-right"),
)


def where_in_area(point: Sequence[float], area: tuple[float, float, float, float]) -> str:
    """A place in words, by the ninth of the area it falls in: 'the top-left of the area'."""
    x_min, x_max, y_min, y_max = area
    column = min(2, max(0, int(3 * (point[0] - x_min) / (x_max - x_min))))
    row = min(2, max(0, int(3 * (point[1] - y_min) / (y_max - y_min))))
    return f"the {_PLACES[row][column]} of the area"


def _stability_sentence(row: AgentRow, area: tuple[float, float, float, float]) -> str:
    if row.verdict == "no counted starts":
        return f"{row.name} has no counted starts, so its stability cannot be judged."
    headings = f" at each of {row.headings} start headings" if row.headings else ""
    if row.stable:
        return (
            f"{row.name} is stable: the Lyapunov function decreases within n = {row.horizon} "
            f"steps from every one of its {row.counted:,} counted starts{headings} under the "
            f"{row.conventions} conventions (max L = {as_number(row.max_lyapunov)}, min Delta L = "
            f"{as_number(row.min_increment)})."
        )
    zones = sorted(row.zone_list, key=lambda zone: -zone.cells)[:ZONES_IN_WORDS]
    places = "; ".join(
        f"{zone.area_m2:.2f} m² around ({zone.centroid[0]:.1f}, {zone.centroid[1]:.1f}) in "
        f"{where_in_area(zone.centroid, area)}"
        for zone in zones
    )
    share = 1 - (row.decreasing_share or 0.0)
    return (
        f"{row.name} is not stable under the {row.conventions} conventions: Delta L >= 0 from "
        f"{row.violations:,} of its "
        f"{row.counted:,} counted starts ({as_percent(share)}, {row.violating_area_m2:.2f} m² in "
        f"{row.zones} zone{'s' if row.zones != 1 else ''}); the worst, Delta L = "
        f"{as_number(row.worst_increment)} at {as_point(row.worst_at)}. The zones that need more "
        f"training (the largest): {places}{_more(row.zones - ZONES_IN_WORDS)}."
    )


def _conventions_sentence(row: AgentRow) -> str | None:
    """Where the two conventions disagree on the row's grid (rows.ConventionsCheck)."""
    check = row.cross_check
    if check is None or row.verdict == "no counted starts":
        return None
    verdicts = {row.conventions: row.stable, check.conventions: check.stable}
    colliding = (
        f"; the paper's check passes {check.passed_colliding:,} feasible starts from which "
        f"{row.name} collides"
        if check.passed_colliding
        else ""
    )
    if verdicts.get("strict") == verdicts.get("paper"):
        both = "stable under both conventions" if row.stable else "stable under neither convention"
        return f"{row.name} is {both}, strict and paper{colliding}."
    strict = row if row.conventions == "strict" else check
    paper = check if strict is row else row
    if verdicts.get("paper"):
        return (
            f"The paper's check (Figure 4 literally) calls {row.name} stable, but under the "
            f"strict conventions {strict.violations:,} of its {strict.counted:,} counted starts "
            f"break Eq. 19{colliding}."
        )
    return (
        f"{row.name} is stable under the strict conventions but not under the paper's check "
        f"(Figure 4 literally, starts in collision counted): {paper.violations:,} of its "
        f"{paper.counted:,} counted starts break Eq. 19 there."
    )


def _more(count: int) -> str:
    return f"; and {count} smaller zone{'s' if count != 1 else ''}" if count > 0 else ""


def _navigation_sentence(row: AgentRow) -> str:
    verdict = "meets" if row.navigates else "does not meet"
    passed = ""
    if row.reached is not None:
        passed = f" (it passes within the goal radius from {as_percent(row.reached)})"
    return (
        f"{row.name} reaches the goal from {as_percent(row.outcomes['goal'])} of the feasible "
        f"starts, exits from {as_percent(row.outcomes['exit'])}, collides from "
        f"{as_percent(row.outcomes['collision'])} and is still running after n = {row.horizon} "
        f"steps from {as_percent(row.outcomes['none'])}{passed}: it {verdict} the navigation "
        f"objectives (goal or exit, without a collision, as the outcome of at least "
        f"{as_percent(NAVIGATION_THRESHOLD)} of the feasible starts)."
    )


def overall(rows: Sequence[AgentRow]) -> str:
    """The verdicts together: which agents are stable and which meet the navigation objectives."""
    both = [row.name for row in rows if row.stable and row.navigates]
    if both:
        return f"Stable and meeting the navigation objectives: {', '.join(both)}."
    stable = [row.name for row in rows if row.stable]
    navigating = [row.name for row in rows if row.navigates]
    parts = ["No agent is both stable and meeting the navigation objectives"]
    if stable:
        parts.append(f"stable but not navigating: {', '.join(stable)}")
    if navigating:
        parts.append(f"navigating but not stable: {', '.join(navigating)}")
    if not stable and not navigating:
        parts.append("none is stable and none navigates")
    return "; ".join(parts) + "."


def _beyond_sentences(row: AgentRow) -> list[str]:
    """What the sections beyond the grid add, in words."""
    sentences = []
    if row.worst_heading is not None and not row.stable:
        sentences.append(
            f"Over its {row.headings} start headings the worst is theta0 = "
            f"{row.worst_heading:.4g} rad ({row.worst_heading_violating:,} violating positions)."
        )
    if row.profile:
        if row.stable_from_n is not None:
            sentences.append(
                f"{row.name}'s verdict is stable at every horizon from n = {row.stable_from_n} "
                f"through n = {row.horizon}."
            )
        else:
            sentences.append(f"{row.name}'s verdict is not stable at n = {row.horizon}.")
    if row.certificate_statement is not None:
        sentences.append(f"For {row.name}: {row.certificate_statement}")
    if row.counterexamples_found is not None:
        if row.counterexamples_found:
            sentences.append(
                f"The counterexample search found {row.counterexamples_found} starts between "
                f"the grid points where {row.name} breaks Eq. 19 (the worst, Delta L = "
                f"{as_number(row.counterexample_worst)})."
            )
        else:
            sentences.append(
                f"The counterexample search found no start where {row.name} breaks Eq. 19 "
                f"among {row.counterexamples_searched:,} searched."
            )
    return sentences


def improvement_sentence(after: AgentRow, before: AgentRow) -> str:
    """What guided training (``improve``) changed from ``before`` to ``after``: the violating
    starts and the goal share, before and after, and whether the result is stable."""
    if (after.violations, after.outcomes["goal"]) == (before.violations, before.outcomes["goal"]):
        return (
            f"Guided training found no agent better than {before.name} ({after.name}: "
            f"{after.violations:,} of {after.counted:,} counted starts break Eq. 19, goal "
            f"{as_percent(after.outcomes['goal'])})."
        )
    verdict = "stable" if after.stable else "not stable yet"
    return (
        f"Guided training took {before.name} from {before.violations:,} of {before.counted:,} "
        f"counted starts breaking Eq. 19 and {as_percent(before.outcomes['goal'])} goal to "
        f"{after.violations:,} of {after.counted:,} and {as_percent(after.outcomes['goal'])} "
        f"goal ({after.name}, {verdict})."
    )


def improvements(rows: Sequence[AgentRow]) -> dict[str, str]:
    """The :func:`improvement_sentence` of each agent improved from another agent of the rows,
    by the improved agent's name, in the rows' order."""
    by_name = {row.name: row for row in rows}
    return {
        row.name: improvement_sentence(row, by_name[row.improved_from])
        for row in rows
        if row.improved_from in by_name
    }


def conclusion(rows: Sequence[AgentRow], area: tuple[float, float, float, float]) -> str:
    """The comparison in words, in the spirit of Sec. 3.3; ``area`` names where zones lie."""
    statements = [agent_statement(row, area) for row in rows]
    return " ".join([*statements, *improvements(rows).values(), overall(rows)])


def agent_statement(row: AgentRow, area: tuple[float, float, float, float]) -> str:
    """One agent in words: its stability and the zones that need more training, the other
    conventions' verdict, what the sections beyond the grid add, its navigation."""
    sentences = [_stability_sentence(row, area)]
    sentences += filter(None, [_conventions_sentence(row)])
    sentences += _beyond_sentences(row)
    sentences.append(_navigation_sentence(row))
    return " ".join(sentences)


__all__ = [
    "ZONES_IN_WORDS",
    "agent_statement",
    "conclusion",
    "improvement_sentence",
    "improvements",
    "overall",
    "where_in_area",
]
