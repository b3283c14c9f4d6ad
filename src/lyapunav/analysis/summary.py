"""The comparison at a glance, for the top of a report: one table with a row per agent, and at
most :data:`SUMMARY_SENTENCES` sentences of conclusion (which agents are stable and which meet
the navigation objectives, Sec. 3.3; the fewest violating starts and where they lie; the best
navigation; what guided training changed; what the paper's check would have passed). The long
statement of each agent (:func:`lyapunav.analysis.conclusion.agent_statement`) belongs to that
agent's section.
"""

from __future__ import annotations

from collections.abc import Sequence

from lyapunav.analysis.conclusion import improvements, overall, where_in_area
from lyapunav.analysis.rows import AgentRow, as_number, as_percent

#: The most sentences of the summary's conclusion.
SUMMARY_SENTENCES = 5


def summary_table(rows: Sequence[AgentRow]) -> tuple[list[str], list[list[str]]]:
    """Header and rows: each agent's verdict under its conventions (and under the other ones
    where its grid was judged under both), violating starts and area, goal, exit and collision
    shares of the feasible starts, mean steps to the goal."""
    conventions = rows[0].conventions if rows else "strict"
    others = sorted({row.cross_check.conventions for row in rows if row.cross_check})
    header = ["agent", f"verdict ({conventions})", *(f"verdict ({name})" for name in others)]
    header += ["violating starts", "violating area", "goal", "exit", "collision",
               "mean steps to goal"]  # fmt: skip
    body = []
    for row in rows:
        other = row.cross_check
        cells = [row.name, row.verdict]
        cells += [other.verdict if other and other.conventions == name else "-" for name in others]
        cells += [
            f"{row.violations:,} of {row.counted:,}",
            f"{row.violating_area_m2:.2f} m²",
            as_percent(row.outcomes["goal"]),
            as_percent(row.outcomes["exit"]),
            as_percent(row.outcomes["collision"]),
            as_number(row.mean_steps_to_goal, 1),
        ]
        body.append(cells)
    return header, body


def summary_sentences(
    rows: Sequence[AgentRow], area: tuple[float, float, float, float]
) -> list[str]:
    """At most :data:`SUMMARY_SENTENCES` sentences: the verdicts together, the fewest violating
    starts (with its largest zone), the best navigation, what guided training changed (before and
    after), and where the conventions disagree."""
    if not rows:
        return []
    sentences = [overall(rows)]
    unstable = [row for row in rows if not row.stable and row.counted > 0]
    if unstable:
        fewest = min(unstable, key=lambda row: (row.violations, -row.navigation_share))
        lead = ""  # a stable agent has fewer (none): the sentence is then about the others
        if len(rows) > 1:
            some_stable = any(row.stable for row in rows)
            lead = "Of the agents not stable, the fewest" if some_stable else "The fewest"
            lead += " violating starts: "
        sentences.append(_fewest_sentence(fewest, area, lead))
    best = max(rows, key=lambda row: (row.outcomes["goal"], row.navigation_share))
    sentences.append(
        f"{'The most goal: ' if len(rows) > 1 else ''}{best.name} reaches the goal from "
        f"{as_percent(best.outcomes['goal'])} of the feasible starts (exit "
        f"{as_percent(best.outcomes['exit'])}, collision {as_percent(best.outcomes['collision'])})."
    )
    sentences += list(improvements(rows).values())[:1]
    sentences += _conventions_sentences(rows)
    return sentences[:SUMMARY_SENTENCES]


def _fewest_sentence(row: AgentRow, area: tuple[float, float, float, float], lead: str) -> str:
    text = (
        f"{lead}{row.name} breaks Eq. 19 from {row.violations:,} of {row.counted:,} counted "
        f"starts ({row.violating_area_m2:.2f} m² in {row.zones} "
        f"zone{'s' if row.zones != 1 else ''}"
    )
    if row.zone_list:
        largest = max(row.zone_list, key=lambda zone: zone.cells)
        text += (
            f"; the largest, {largest.area_m2:.2f} m², in {where_in_area(largest.centroid, area)}"
        )
    return text + ")."


def _conventions_sentences(rows: Sequence[AgentRow]) -> list[str]:
    """One sentence: what the paper's check (Figure 4 literally) passes that the strict
    conventions do not, and the feasible starts it passes that collide."""
    checked = [row for row in rows if row.cross_check is not None]
    if not checked:
        return []
    only_paper = [row.name for row in checked if _paper_stable(row) and not _strict_stable(row)]
    only_strict = [row.name for row in checked if _strict_stable(row) and not _paper_stable(row)]
    colliding = sum(row.cross_check.passed_colliding for row in checked)
    parts = []
    if only_paper:
        parts.append(
            f"The paper's check (Figure 4 literally) calls {', '.join(only_paper)} stable, the "
            "strict conventions do not"
        )
    if only_strict:
        parts.append(
            "stable under the strict conventions but not under the paper's check: "
            f"{', '.join(only_strict)}"
        )
    if not parts:
        parts.append("Both conventions, strict and paper, give each agent the same verdict")
    if colliding:
        parts.append(
            f"the paper's check passes {colliding:,} feasible starts from which the agent "
            "collides (all agents together)"
        )
    text = "; ".join(parts)
    return [text[0].upper() + text[1:] + "."]


def _paper_stable(row: AgentRow) -> bool:
    return row.stable if row.conventions == "paper" else row.cross_check.stable


def _strict_stable(row: AgentRow) -> bool:
    return row.stable if row.conventions == "strict" else row.cross_check.stable


__all__ = ["SUMMARY_SENTENCES", "summary_sentences", "summary_table"]
