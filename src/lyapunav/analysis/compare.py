"""Compare agents on stability and on the navigation objectives (Sec. 3.3 of the paper).

Each agent's :class:`~lyapunav.analysis.result.LyapunovAnalysis` gives one row of the comparison
(:mod:`lyapunav.analysis.rows`): the verdict of Eq. 19, where the Lyapunov function fails to
decrease (count, area, zones, the worst start), the extremes the paper quotes (max L, min
Delta L), and the navigation outcome of every feasible start, with the share that passed within
the goal radius. The analyses must share their parameters, conventions (``strict`` or ``paper``,
:mod:`lyapunav.analysis.conventions`) and outcome rule, which the table states. The conclusion
(:mod:`lyapunav.analysis.conclusion`) says in words which agent is stable, which meets the
navigation objectives, and which zones need more training, as Sec. 3.3 does for agents K and J.

Beyond the grid, when the analyses hold them: the Clopper-Pearson bound of the random-start
certificate, the heading sweep (the verdict is then over all headings; the worst heading is the
one with the most violating positions), the smallest n from which the verdict is stable (the
horizon profile) and the counterexamples found between the grid points. Their rows appear only
when some agent has the section.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lyapunav import markdown
from lyapunav.analysis.analyze import analyze
from lyapunav.analysis.conclusion import agent_statement, conclusion, improvements
from lyapunav.analysis.options import AnalysisOptions
from lyapunav.analysis.result import LyapunovAnalysis, load_analysis
from lyapunav.analysis.rows import (
    NAVIGATION_THRESHOLD,
    AgentRow,
    agent_row,
    as_number,
    as_percent,
    as_point,
)
from lyapunav.analysis.store import JSON_NAME
from lyapunav.analysis.summary import summary_sentences, summary_table
from lyapunav.errors import LyapunavError
from lyapunav.files import atomic_write, to_json
from lyapunav.policies import load_policy
from lyapunav.rollout import OUTCOME_RULE
from lyapunav.scenario import Scenario

FORMAT = "lyapunav-comparison"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class Comparison:
    """Rows, one per agent, and the conclusion in words."""

    rows: list[AgentRow]
    scenario_name: str
    area: tuple[float, float, float, float]
    parameters: dict[str, Any]

    @property
    def conclusion(self) -> str:
        """The comparison in words (:func:`~lyapunav.analysis.conclusion.conclusion`)."""
        return conclusion(self.rows, self.area)

    @property
    def summary(self) -> list[str]:
        """The conclusion in at most five sentences (:mod:`lyapunav.analysis.summary`)."""
        return summary_sentences(self.rows, self.area)

    def summary_table(self) -> tuple[list[str], list[list[str]]]:
        """One row per agent: verdicts, violating starts and area, outcomes, steps to goal."""
        return summary_table(self.rows)

    def statements(self) -> dict[str, str]:
        """Each agent's statement in words, by name (for its own section of a report)."""
        changed = improvements(self.rows)
        statements = {row.name: agent_statement(row, self.area) for row in self.rows}
        return {name: f"{text} {changed[name]}" if name in changed else text
                for name, text in statements.items()}  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        """The content of comparison.json."""
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "scenario": self.scenario_name,
            "parameters": self.parameters,
            "navigation_threshold": NAVIGATION_THRESHOLD,
            "agents": [row.to_dict() for row in self.rows],
            "conclusion": self.conclusion,
            "summary": self.summary,
        }

    def table(self) -> list[tuple[str, list[str]]]:
        """The table as (quantity, one cell per agent) rows, formatted for people; the rows
        beyond the grid only when some agent has their section."""
        columns = TABLE_COLUMNS + [
            (label, cell)
            for label, cell, present in BEYOND_COLUMNS
            if any(present(row) for row in self.rows)
        ]
        return [(label, [cell(row) for row in self.rows]) for label, cell in columns]

    def to_markdown(self) -> str:
        """The table and the conclusion in Markdown, the agents' names escaped."""
        rows = [dataclasses.replace(row, name=markdown.escape(row.name)) for row in self.rows]
        header = ["quantity", *[row.name for row in self.rows]]
        body = [[label, *cells] for label, cells in self.table()]
        # the names are escaped once in the rows of the conclusion, the rest is our own text
        text = conclusion(rows, self.area)
        return "\n".join([markdown.table(header, body), "", text, ""])

    def save(self, folder: str | Path) -> Path:
        """Write ``comparison.json`` and ``comparison.md`` atomically."""
        folder = Path(folder)
        atomic_write(folder / "comparison.json", to_json(self.to_dict(), end=""))
        title = f"# Comparison of agents on scenario '{markdown.escape(self.scenario_name)}'\n\n"
        atomic_write(folder / "comparison.md", title + self.to_markdown())
        return folder


def compare_analyses(
    analyses: Sequence[LyapunovAnalysis],
    names: Sequence[str] | None = None,
    others: Sequence[LyapunovAnalysis | None] | None = None,
    improved_from: Sequence[str | None] | None = None,
) -> Comparison:
    """Compare analyses made on the same scenario, grid, horizon and conventions (a mismatch
    raises :class:`~lyapunav.errors.LyapunavError` naming it); ``others``: per agent, its grid
    under the other conventions (or None), shown beside its row
    (:class:`~lyapunav.analysis.rows.ConventionsCheck`); ``improved_from``: per agent, the name
    of the agent of the comparison that guided training started from (or None), so that the
    summary says what guided training changed."""
    if not analyses:
        raise LyapunavError("compare needs at least one agent or analysis")
    names = list(names) if names is not None else [f"agent {i + 1}" for i in range(len(analyses))]
    checked_names(names, len(analyses), "names")
    reference = analyses[0]
    for name, result in zip(names[1:], analyses[1:], strict=True):
        _check_comparable(reference, names[0], result, name)
    keys = ("grid_step", "horizon", "theta0", "value", "max_reward")
    parameters = {key: reference.parameters[key] for key in keys}
    parameters["conventions"] = reference.conventions
    parameters["outcome_rule"] = reference.outcome_rule
    if reference.parameters.get("headings") is not None:
        parameters["headings"] = reference.parameters["headings"]
    others = list(others) if others is not None else [None] * len(analyses)
    if len(others) != len(analyses):
        raise LyapunavError(f"others: {len(others)} for {len(analyses)} analyses")
    sources = list(improved_from) if improved_from is not None else [None] * len(analyses)
    _check_improved_from(names, sources)
    entries = zip(names, analyses, others, sources, strict=True)
    return Comparison(
        rows=[agent_row(*entry) for entry in entries],
        scenario_name=reference.scenario.name,
        area=reference.scenario.area,
        parameters=parameters,
    )


def _check_improved_from(names: Sequence[str], sources: Sequence[str | None]) -> None:
    """Each agent improved from another one of the comparison, named as it is there."""
    if len(sources) != len(names):
        raise LyapunavError(f"improved_from: {len(sources)} for {len(names)} analyses")
    for name, source in zip(names, sources, strict=True):
        if source is not None and (source not in names or source == name):
            raise LyapunavError(
                f"{name!r} is improved from {source!r}, which is no other agent of the comparison"
            )


def checked_names(names: Sequence[str], count: int, option: str) -> list[str]:
    """``names`` for ``count`` agents: one each, all distinct, since the agents' results, figures
    and report sections are found by name; else one line naming ``option`` and the problem."""
    names = list(names)
    if len(names) != count:
        raise LyapunavError(f"{option}: {len(names)} names given for {count} agents")
    seen = set()
    for name in names:
        if not isinstance(name, str) or not name.strip():
            raise LyapunavError(f"{option}: {name!r} is not a name")
        if name in seen:
            raise LyapunavError(f"{option}: {name!r} is given twice; each agent needs its own")
        seen.add(name)
    return names


def _check_comparable(a: LyapunovAnalysis, a_name: str, b: LyapunovAnalysis, b_name: str) -> None:
    for key in ("grid_step", "horizon", "theta0", "value", "max_reward", "headings"):
        if a.parameters.get(key) != b.parameters.get(key):
            raise LyapunavError(
                f"{b_name}: parameter '{key}' is {b.parameters.get(key)!r} but {a_name} has "
                f"{a.parameters.get(key)!r}: compare analyses made with the same parameters"
            )
    for key, why in (
        ("conventions", "analyze them under the same conventions"),
        ("outcome_rule", "analyze them again with this version"),
    ):
        if getattr(a, key) != getattr(b, key):
            raise LyapunavError(
                f"{b_name}: its {key.replace('_', ' ')} is {getattr(b, key)!r} but {a_name}'s is "
                f"{getattr(a, key)!r}: their verdicts and outcomes do not compare; {why}"
            )
    if a.scenario.to_dict() != b.scenario.to_dict():
        raise LyapunavError(
            f"{b_name}: scenario '{b.scenario.name}' differs from {a_name}'s "
            f"'{a.scenario.name}': compare agents on the same map"
        )


def load_or_analyze(
    item: Any, scenario: Scenario | None = None, options: AnalysisOptions | None = None
) -> tuple[str, LyapunovAnalysis]:
    """(name, analysis) of an analysis, an analysis folder, an agent folder, a built-in policy
    name (``steer-to-target``) or a policy object; policies are analyzed on ``scenario`` with
    ``options`` (default: the paper's grid)."""

    if isinstance(item, LyapunovAnalysis):
        return item.policy.get("name") or "analysis", item
    if not isinstance(item, str | Path):
        return type(item).__name__, analyze(item, scenario, options=options)
    path = Path(item)
    folder = path.parent if path.suffix else path
    if path.name == JSON_NAME or (path / JSON_NAME).is_file():
        return _display_name(folder), load_analysis(folder)
    name = str(item) if not path.exists() else _display_name(folder)
    return name, analyze(load_policy(item, scenario), scenario, options=options)


def _display_name(folder: Path) -> str:
    """seed-3/last -> 'seed-3/last': the last two parts name an agent of a training run."""
    parts = folder.resolve().parts
    return "/".join(parts[-2:]) if len(parts) >= 2 else folder.name


def compare(
    items: Sequence[Any],
    names: Sequence[str] | None = None,
    scenario: Scenario | None = None,
    *,
    options: AnalysisOptions | None = None,
    **analyze_options: Any,
) -> tuple[Comparison, list[LyapunovAnalysis]]:
    """Compare agents or analyses (objects or folders); agents are analyzed first.

    ``scenario`` and the options go to :func:`lyapunav.analyze`: ``analyze_options`` as
    keywords (grid_step, horizon, theta0, value, conventions, ...) or ``options``, an
    :class:`~lyapunav.analysis.options.AnalysisOptions`, checked once for all the agents.
    Returns the :class:`Comparison` and the analyses, in the order given.
    """
    if names is not None:
        checked_names(names, len(items), "names")
    options = AnalysisOptions.given(options, **analyze_options)
    loaded = [load_or_analyze(item, scenario, options) for item in items]
    given = list(names) if names is not None else _unique([name for name, _ in loaded])
    analyses = [result for _, result in loaded]
    return compare_analyses(analyses, given), analyses


def _unique(names: list[str]) -> list[str]:
    """Default names made distinct: a second 'x/J' becomes 'x/J (2)'."""
    unique: list[str] = []
    for name in names:
        candidate, count = name, 1
        while candidate in unique:
            count += 1
            candidate = f"{name} ({count})"
        unique.append(candidate)
    return unique


# -- the table -------------------------------------------------------------------------------------


TABLE_COLUMNS = [
    ("verdict", lambda r: r.verdict),
    ("conventions", lambda r: r.conventions),
    ("counted starts", lambda r: f"{r.counted:,}"),
    ("Delta L < 0", lambda r: as_percent(r.decreasing_share)),
    ("violating starts", lambda r: f"{r.violations:,}"),
    ("violating area", lambda r: f"{r.violating_area_m2:.2f} m²"),
    ("violation zones", lambda r: str(r.zones)),
    ("worst Delta L", lambda r: as_number(r.worst_increment)),
    ("worst at (x, y)", lambda r: as_point(r.worst_at)),
    ("max L", lambda r: as_number(r.max_lyapunov)),
    ("min Delta L", lambda r: as_number(r.min_increment)),
    ("goal", lambda r: as_percent(r.outcomes["goal"])),
    ("exit", lambda r: as_percent(r.outcomes["exit"])),
    ("collision", lambda r: as_percent(r.outcomes["collision"])),
    ("none (still running)", lambda r: as_percent(r.outcomes["none"])),
    ("passed the goal radius", lambda r: as_percent(r.reached)),
    ("mean steps to goal", lambda r: as_number(r.mean_steps_to_goal, 1)),
]


def _bound(row: AgentRow) -> str:
    if row.certificate_bound is None:
        return "-"
    confidence = 100 * (row.certificate_confidence or 0.0)
    return f"≤ {100 * row.certificate_bound:.3g}% ({confidence:.3g}% conf.)"


def _worst_heading(row: AgentRow) -> str:
    if row.worst_heading is None:
        return "-"
    return f"{row.worst_heading:.4g} rad ({row.worst_heading_violating:,} violating)"


def _stable_n(row: AgentRow) -> str:
    if not row.profile:
        return "-"
    if row.stable_from_n is not None:
        return f"n ≥ {row.stable_from_n}"
    return "never" if row.first_stable_n is None else f"only at some n (first {row.first_stable_n})"


def _found(row: AgentRow) -> str:
    if row.counterexamples_found is None:
        return "-"
    text = f"{row.counterexamples_found} in {row.counterexamples_searched:,} searched"
    if row.counterexample_worst is not None:
        text += f" (worst Delta L {as_number(row.counterexample_worst)})"
    return text


def _other_verdict(row: AgentRow) -> str:
    check = row.cross_check
    return "-" if check is None else f"{check.verdict} ({check.conventions})"


def _other_violations(row: AgentRow) -> str:
    check = row.cross_check
    return "-" if check is None else f"{check.violations:,} of {check.counted:,}"


def _passed_colliding(row: AgentRow) -> str:
    return "-" if row.cross_check is None else f"{row.cross_check.passed_colliding:,}"


def _has_cross_check(row: AgentRow) -> bool:
    return row.cross_check is not None


#: Rows beyond the grid: (label, cell, whether the row has the section).
BEYOND_COLUMNS = [
    ("verdict under the other conventions", _other_verdict, _has_cross_check),
    ("violating starts, other conventions", _other_violations, _has_cross_check),
    (
        "max L, other conventions",
        lambda r: "-" if r.cross_check is None else as_number(r.cross_check.max_lyapunov),
        _has_cross_check,
    ),
    ("passed by the paper's check, colliding", _passed_colliding, _has_cross_check),
    ("outcome rule", lambda r: r.outcome_rule, lambda r: r.outcome_rule != OUTCOME_RULE),
    ("violating share (certificate)", _bound, lambda r: r.certificate_bound is not None),
    (
        "start headings",
        lambda r: "-" if r.headings is None else str(r.headings),
        lambda r: bool(r.headings),
    ),
    ("worst heading", _worst_heading, lambda r: r.worst_heading is not None),
    ("stable from horizon", _stable_n, lambda r: r.profile),
    ("counterexamples found", _found, lambda r: r.counterexamples_found is not None),
]


__all__ = [
    "BEYOND_COLUMNS",
    "NAVIGATION_THRESHOLD",
    "TABLE_COLUMNS",
    "Comparison",
    "checked_names",
    "compare",
    "compare_analyses",
    "load_or_analyze",
]
