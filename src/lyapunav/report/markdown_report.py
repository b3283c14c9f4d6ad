"""``report.md``: the tables and conclusions of the report in Markdown, linking its figures.

Every name and value that users choose (agent and scenario names, table cells) is escaped
(:mod:`lyapunav.markdown`), so that it stays plain text. The figures are links to the PNG files of
the study's figure folder; the content is that of ``report.html``
(:mod:`lyapunav.report.sections`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from lyapunav import markdown
from lyapunav.analysis.compare import Comparison
from lyapunav.report.figures import STUDY_FIGURES
from lyapunav.report.sections import (
    beyond_sections,
    cell_text,
    parameter_rows,
    scenario_rows,
    violations_table,
)
from lyapunav.report.study import ReportAgent, StudySection

#: Each agent's figures linked below its heading, in this order (those it has).
AGENT_FIGURES = (
    "trajectories",
    "trajectory_values",
    "lyapunov_surface_clipped",
    "increment_surface_clipped",
    "increment_regions",
    "outcomes",
    "violations",
)


def markdown_report(
    link: Callable[[Path], str],
    agents: list[ReportAgent],
    comparison: Comparison,
    figures: dict[str, Path],
    parameters: dict[str, Any],
    sections: Sequence[StudySection] = (),
    folder: Path | None = None,
) -> str:
    """report.md: the tables and the conclusion, and links to the figures (``link`` gives the
    path of a figure relative to the study folder); the user's names are escaped."""
    scenario = agents[0].analysis.scenario

    def image(key: str) -> str:
        return f"![{STUDY_FIGURES[key]}]({link(figures[key])})" if key in figures else ""

    lines = [
        f"# Lyapunov stability report: scenario '{markdown.escape(scenario.name)}'",
        "",
        "## Summary",
        "",
        _table(*comparison.summary_table()),
        "",
        *(markdown.escape(sentence) for sentence in comparison.summary),
        "",
        "## Scenario",
        "",
        _table(["property", "value"], scenario_rows(scenario, folder)),
        "",
        image("scenario"),
        "",
        *_section_lines(sections),
        "## Training",
        "",
        image("training") or "No training curves: the agents were not trained in this study.",
        "",
        image("stability"),
        "",
        "## Comparison",
        "",
        _table(
            ["quantity", *[row.name for row in comparison.rows]],
            [[label, *cells] for label, cells in comparison.table()],
        ),
        "",
        image("comparison_sign"),
        image("comparison_outcome"),
        "",
    ]
    if "comparison_profiles" in figures:
        lines += [image("comparison_profiles"), ""]
    statements = comparison.statements()
    for agent in agents:
        lines += _agent_lines(link, agent, statements[agent.entry.name])
    lines += [
        "## Parameters",
        "",
        _table(["parameter", "value"], parameter_rows(parameters, comparison)),
        "",
    ]
    return "\n".join(lines)


def _section_lines(sections: Sequence[StudySection]) -> list[str]:
    """The study's own sections: a heading, the paragraphs, the table."""
    lines = []
    for section in sections:
        lines += [f"## {markdown.escape(section.title)}", ""]
        for text in section.text:
            lines += [markdown.escape(text), ""]
        lines += [_table(list(section.header), [list(row) for row in section.rows]), ""]
    return lines


def _table(header: list[Any], rows: list[list[Any]]) -> str:
    return markdown.table(header, [[cell_text(value) for value in row] for row in rows])


def _agent_lines(link: Callable[[Path], str], agent: ReportAgent, statement: str) -> list[str]:
    """One agent's part: its verdict, figures, violating starts and the sections beyond the grid."""
    name, result = markdown.escape(agent.entry.name), agent.analysis

    def images(stems: Sequence[str]) -> list[str]:
        return [
            f"![{stem} of {name}]({link(agent.figures[stem])})"
            for stem in stems
            if stem in agent.figures
        ]

    lines = [f"## {name}: {result.verdict}", "", markdown.escape(statement), ""]
    lines += [*images(AGENT_FIGURES), ""]
    violations = violations_table(result)
    if violations is not None:
        lines += ["Violating starts (worst first):", "", _table(*violations), ""]
    else:
        lines += ["No violating start: every counted start satisfies Eq. 19.", ""]
    for section in beyond_sections(result):
        lines += [f"### {section.title}", ""]
        for text in section.text:
            lines += [text, ""]
        if section.table is not None:
            lines += [_table(*section.table), ""]
        lines += [*images(section.figures), ""]
    return lines


__all__ = ["AGENT_FIGURES", "markdown_report"]
