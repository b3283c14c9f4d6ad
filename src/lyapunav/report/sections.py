"""What the reports say about the analyses, as data: the tables and the sections beyond the grid.

Both reports, ``report.html`` (:mod:`lyapunav.report.html_report`) and ``report.md``
(:mod:`lyapunav.report.markdown_report`), show the same content from here: the violating starts of
each agent (Eq. 19 broken, the worst first), the sections for the certificate, the heading sweep,
the horizon profile and the counterexamples, the parameters, and one format for a table's cells.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lyapunav.analysis.compare import Comparison
from lyapunav.analysis.result import LyapunovAnalysis
from lyapunav.rollout import OUTCOMES
from lyapunav.scenario import Scenario

#: Violating starts listed per agent in the report's table, worst first.
VIOLATIONS_LISTED = 25


def violating_starts(
    result: LyapunovAnalysis, count: int = VIOLATIONS_LISTED
) -> list[dict[str, Any]]:
    """The violating starts, the worst (largest Delta L) first."""
    increment = result.lyapunov_increment
    rows, columns = np.nonzero(result.violating)
    severity = np.where(np.isnan(increment[rows, columns]), np.inf, increment[rows, columns])
    order = np.argsort(-severity, kind="stable")[:count]
    listed = []
    for pick in order:
        row, column = rows[pick], columns[pick]
        listed.append(
            {
                "x": float(result.x[column]),
                "y": float(result.y[row]),
                "L": float(result.lyapunov[row, column]),
                "Delta L": float(increment[row, column]),
                "outcome": OUTCOMES[int(result.outcome[row, column])],
                "end step": int(result.end_step[row, column]),
                "zone": int(result.zone_labels[row, column]),
            }
        )
    return listed


def violations_table(result: LyapunovAnalysis) -> tuple[list[str], list[list[Any]]] | None:
    """The table of :func:`violating_starts` (header, rows), or None when no start violates."""
    listed = violating_starts(result)
    if not listed:
        return None
    return list(listed[0]), [list(row.values()) for row in listed]


def scenario_rows(scenario: Scenario, folder: Path | None = None) -> list[list[Any]]:
    """The rows of the scenario table: its summary, name by name, where it was read from
    relative to the study ``folder`` (a report names no folder of the machine it was made on)."""
    summary = scenario.summary()
    if folder is not None:
        for prefix in (str(folder.resolve()) + os.sep, str(folder) + os.sep):
            summary["source"] = str(summary["source"]).replace(prefix, "")
    return [[key, value] for key, value in summary.items()]


def cell_text(value: Any) -> str:
    """A table cell as text: floats to 6 significant digits, non-finite ones and None as '-'."""
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.6g}" if math.isfinite(value) else "-"
    return str(value)


def parameter_rows(parameters: dict[str, Any], comparison: Comparison) -> list[list[Any]]:
    """The rows of the parameters table: the comparison's and the study's (which win), with
    nested values as JSON."""
    merged = {**comparison.parameters, **parameters}
    return [
        [key, json.dumps(value) if isinstance(value, dict | list) else value]
        for key, value in merged.items()
    ]


@dataclass
class Section:
    """A section of an agent's report beyond the grid: text, an optional table, figures."""

    anchor: str
    title: str
    text: list[str]
    table: tuple[list[str], list[list[Any]]] | None
    figures: tuple[str, ...]


def beyond_sections(result: LyapunovAnalysis) -> list[Section]:
    """The report's sections for what the analysis holds beyond the grid, in a fixed order:
    certificate, heading sweep, horizon profile, counterexamples."""
    sections = []
    if result.certificate is not None:
        check = result.certificate
        text = [check.statement()]
        if check.grid_share is not None:
            over = " (every position and heading)" if result.headings is not None else ""
            text.append(
                f"For comparison, {100 * check.grid_share:.3g}% of the feasible grid "
                f"starts{over} violate it."
            )
        sections.append(
            Section("certificate", "Statistical certificate", text, None, ("certificate",))
        )
    if result.headings is not None:
        sweep = result.headings
        worst = sweep.worst_heading
        text = [
            f"Verdict over all {sweep.count} start headings: {sweep.verdict}. "
            f"{int(result.violating.sum()):,} of {int(result.counted.sum()):,} counted positions "
            f"break Eq. 19 at some heading; the worst heading is theta0 = "
            f"{sweep.theta[worst]:.4g} rad ({int(sweep.violating[worst].sum()):,} violating)."
        ]
        rows = [
            [
                entry["theta"],
                entry["verdict"],
                entry["counted"],
                entry["violating"],
                "-" if entry["max_increment"] is None else entry["max_increment"]["value"],
            ]
            for entry in sweep.per_heading(result.x, result.y)
        ]
        header = ["theta0 (rad)", "verdict", "counted", "violating", "max Delta L"]
        sections.append(
            Section(
                "headings", "Heading sweep", text, (header, rows), ("heading_worst", "heading_maps")
            )
        )
    if result.profile is not None:
        profile = result.profile
        marks = sorted({1, profile.horizon // 4, profile.horizon // 2, profile.horizon} - {0})
        rows = [[n, f"{100 * float(profile.share[n - 1]):.1f}"] for n in marks]
        sections.append(
            Section(
                "profile",
                "Horizon profile",
                [profile.statement()],
                (["n", "counted starts satisfying Eq. 19 (%)"], rows),
                ("holding_share", "stable_horizon"),
            )
        )
    if result.counterexamples is not None:
        search = result.counterexamples
        table = None
        if search.found:
            header = ["x", "y", "theta", "L", "Delta L", "outcome", "end step"]
            rows = [
                [*example.start, example.lyapunov, example.lyapunov_increment]
                + [example.outcome, example.end_step]
                for example in search.counterexamples[:VIOLATIONS_LISTED]
            ]
            table = (header, rows)
        sections.append(
            Section(
                "counterexamples",
                "Counterexamples",
                [search.statement()],
                table,
                ("counterexamples",),
            )
        )
    return sections


__all__ = [
    "VIOLATIONS_LISTED",
    "Section",
    "beyond_sections",
    "cell_text",
    "parameter_rows",
    "scenario_rows",
    "violating_starts",
    "violations_table",
]
