"""Compare agents on stability and on the navigation objectives (Sec. 3.3 of the paper).

Each agent's :class:`~lyapunav.analysis.lyapunov.LyapunovAnalysis` gives one row of the comparison:
the
verdict of Eq. 19, where the Lyapunov function fails to decrease (count, area, zones, the worst
start), the extremes the paper quotes (max L, min Delta L), and the navigation outcome of every
feasible start. The conclusion says in words which agent is stable, which meets the navigation
objectives, and which zones need more training, as Sec. 3.3 does for agents K and J.

**Decision (navigation objectives).** The paper's objectives are to avoid the obstacles and to
reach the target or leave the area (Sec. 2.2). An agent *meets the navigation objectives* when it
reaches the goal or exits without collision from at least ``NAVIGATION_THRESHOLD`` (90%) of the
feasible starts.

Beyond the grid, when the analyses hold them: the Clopper-Pearson bound of the random-start
certificate, the heading sweep (the verdict is then over all headings; the worst heading is the
one with the most violating positions), the smallest n from which the verdict is stable (the
horizon profile) and the counterexamples found between the grid points. Their rows appear only
when some agent has the section. With a heading sweep, the navigation shares and the mean steps
to goal are over every (position, heading) start.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from lyapunav import markdown
from lyapunav.analysis.lyapunov import JSON_NAME, LyapunovAnalysis, Zone, analyze, load_analysis
from lyapunav.errors import LyapunavError
from lyapunav.files import atomic_write, to_json
from lyapunav.policies import load_policy
from lyapunav.rollout import OUTCOMES
from lyapunav.scenario import Scenario

#: Share of feasible starts that must reach the goal or exit without collision.
NAVIGATION_THRESHOLD = 0.9
#: Zones named in the conclusion, per agent.
ZONES_IN_WORDS = 3
FORMAT = "lyapunav-comparison"
FORMAT_VERSION = 1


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

    @property
    def stable(self) -> bool:
        return self.verdict == "stable"

    @property
    def navigation_share(self) -> float:
        """Share of feasible starts that reach the goal or exit without collision."""
        return self.outcomes.get("goal", 0.0) + self.outcomes.get("exit", 0.0)

    @property
    def navigates(self) -> bool:
        return self.navigation_share >= NAVIGATION_THRESHOLD

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data.pop("zone_list")
        data["zones_detail"] = [zone.to_dict() for zone in self.zone_list]
        data["navigation_share"] = self.navigation_share
        data["navigates"] = self.navigates
        data["stable"] = self.stable
        return data


def agent_row(name: str, result: LyapunovAnalysis) -> AgentRow:
    """The comparison row of one analysis."""
    statistics = result.statistics
    counted = int(statistics["counted"])
    decreasing = int((result.counted & (result.lyapunov_increment < 0)).sum())
    feasible_outcomes = statistics["outcomes_all_feasible"]
    headings = getattr(result, "headings", None)
    if headings is not None:
        feasible_outcomes = headings.outcomes()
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
        zone_list=list(zones),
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


# -- the comparison ------------------------------------------------------------------------


@dataclass(frozen=True)
class Comparison:
    """Rows, one per agent, and the conclusion in words."""

    rows: list[AgentRow]
    scenario_name: str
    area: tuple[float, float, float, float]
    parameters: dict[str, Any]

    @property
    def conclusion(self) -> str:
        return conclusion(self.rows, self.area)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "scenario": self.scenario_name,
            "parameters": self.parameters,
            "navigation_threshold": NAVIGATION_THRESHOLD,
            "agents": [row.to_dict() for row in self.rows],
            "conclusion": self.conclusion,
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
    analyses: Sequence[LyapunovAnalysis], names: Sequence[str] | None = None
) -> Comparison:
    """Compare analyses made on the same scenario, grid and horizon."""
    if not analyses:
        raise LyapunavError("compare needs at least one agent or analysis")
    names = list(names) if names is not None else [f"agent {i + 1}" for i in range(len(analyses))]
    checked_names(names, len(analyses), "names")
    reference = analyses[0]
    for name, result in zip(names[1:], analyses[1:], strict=True):
        _check_comparable(reference, names[0], result, name)
    keys = ("grid_step", "horizon", "theta0", "value", "max_reward")
    parameters = {key: reference.parameters[key] for key in keys}
    if reference.parameters.get("headings") is not None:
        parameters["headings"] = reference.parameters["headings"]
    return Comparison(
        rows=[agent_row(n, r) for n, r in zip(names, analyses, strict=True)],
        scenario_name=reference.scenario.name,
        area=reference.scenario.area,
        parameters=parameters,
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
                f"{b_name}: parameter '{key}' is {b.parameters[key]!r} but {a_name} has "
                f"{a.parameters[key]!r}: compare analyses made with the same parameters"
            )
    if a.scenario.to_dict() != b.scenario.to_dict():
        raise LyapunavError(
            f"{b_name}: scenario '{b.scenario.name}' differs from {a_name}'s "
            f"'{a.scenario.name}': compare agents on the same map"
        )


def load_or_analyze(
    item: Any, scenario: Scenario | None = None, **analyze_options
) -> tuple[str, LyapunovAnalysis]:
    """(name, analysis) of an analysis, an analysis folder, an agent folder, a built-in policy
    name (``steer-to-target``) or a policy object; policies are analyzed on ``scenario``."""

    if isinstance(item, LyapunovAnalysis):
        return item.policy.get("name") or "analysis", item
    if not isinstance(item, str | Path):
        return type(item).__name__, analyze(item, scenario, **analyze_options)
    path = Path(item)
    folder = path.parent if path.suffix else path
    if path.name == JSON_NAME or (path / JSON_NAME).is_file():
        return _display_name(folder), load_analysis(folder)
    name = str(item) if not path.exists() else _display_name(folder)
    return name, analyze(load_policy(item, scenario), scenario, **analyze_options)


def _display_name(folder: Path) -> str:
    """seed-3/last -> 'seed-3/last': the last two parts name an agent of a training run."""
    parts = folder.resolve().parts
    return "/".join(parts[-2:]) if len(parts) >= 2 else folder.name


def compare(
    items: Sequence[Any],
    names: Sequence[str] | None = None,
    scenario: Scenario | None = None,
    **analyze_options,
):
    """Compare agents or analyses (objects or folders); agents are analyzed first.

    ``scenario`` and ``analyze_options`` go to :func:`lyapunav.analyze` (grid_step, horizon,
    theta0, value, ...). Returns the :class:`Comparison` and the analyses, in the order given.
    """
    if names is not None:
        checked_names(names, len(items), "names")
    loaded = [load_or_analyze(item, scenario, **analyze_options) for item in items]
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


# -- formatting ------------------------------------------------------------------------------


def _number(value: float | None, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}"


def _percent(share: float | None) -> str:
    return "-" if share is None else f"{100 * share:.1f}%"


def _point(point) -> str:
    return "-" if point is None else f"({point[0]:g}, {point[1]:g})"


TABLE_COLUMNS = [
    ("verdict", lambda r: r.verdict),
    ("counted starts", lambda r: f"{r.counted:,}"),
    ("Delta L < 0", lambda r: _percent(r.decreasing_share)),
    ("violating starts", lambda r: f"{r.violations:,}"),
    ("violating area", lambda r: f"{r.violating_area_m2:.2f} m²"),
    ("violation zones", lambda r: str(r.zones)),
    ("worst Delta L", lambda r: _number(r.worst_increment)),
    ("worst at (x, y)", lambda r: _point(r.worst_at)),
    ("max L", lambda r: _number(r.max_lyapunov)),
    ("min Delta L", lambda r: _number(r.min_increment)),
    ("goal", lambda r: _percent(r.outcomes["goal"])),
    ("exit", lambda r: _percent(r.outcomes["exit"])),
    ("collision", lambda r: _percent(r.outcomes["collision"])),
    ("none (still running)", lambda r: _percent(r.outcomes["none"])),
    ("mean steps to goal", lambda r: _number(r.mean_steps_to_goal, 1)),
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
        text += f" (worst Delta L {_number(row.counterexample_worst)})"
    return text


#: Rows beyond the grid: (label, cell, whether the row has the section).
BEYOND_COLUMNS = [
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


# -- the conclusion in words ------------------------------------------------------------------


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


def _stability_sentence(row: AgentRow, area) -> str:
    if row.verdict == "no counted starts":
        return f"{row.name} has no counted starts, so its stability cannot be judged."
    headings = f" at each of {row.headings} start headings" if row.headings else ""
    if row.stable:
        return (
            f"{row.name} is stable: the Lyapunov function decreases within n = {row.horizon} "
            f"steps from every one of its {row.counted:,} counted starts{headings} "
            f"(max L = {_number(row.max_lyapunov)}, min Delta L = {_number(row.min_increment)})."
        )
    zones = sorted(row.zone_list, key=lambda zone: -zone.cells)[:ZONES_IN_WORDS]
    places = "; ".join(
        f"{zone.area_m2:.2f} m² around ({zone.centroid[0]:.1f}, {zone.centroid[1]:.1f}) in "
        f"{where_in_area(zone.centroid, area)}"
        for zone in zones
    )
    share = 1 - (row.decreasing_share or 0.0)
    return (
        f"{row.name} is not stable: Delta L >= 0 from {row.violations:,} of its "
        f"{row.counted:,} counted starts ({_percent(share)}, {row.violating_area_m2:.2f} m² in "
        f"{row.zones} zone{'s' if row.zones != 1 else ''}); the worst, Delta L = "
        f"{_number(row.worst_increment)} at {_point(row.worst_at)}. The zones that need more "
        f"training (the largest): {places}{_more(row.zones - ZONES_IN_WORDS)}."
    )


def _more(count: int) -> str:
    return f"; and {count} smaller zone{'s' if count != 1 else ''}" if count > 0 else ""


def _navigation_sentence(row: AgentRow) -> str:
    verdict = "meets" if row.navigates else "does not meet"
    return (
        f"{row.name} reaches the goal from {_percent(row.outcomes['goal'])} of the feasible "
        f"starts, exits from {_percent(row.outcomes['exit'])}, collides from "
        f"{_percent(row.outcomes['collision'])} and is still running after n = {row.horizon} "
        f"steps from {_percent(row.outcomes['none'])}: it {verdict} the navigation objectives "
        f"(goal or exit without collision from at least {_percent(NAVIGATION_THRESHOLD)})."
    )


def _overall(rows: Sequence[AgentRow]) -> str:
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
                f"{_number(row.counterexample_worst)})."
            )
        else:
            sentences.append(
                f"The counterexample search found no start where {row.name} breaks Eq. 19 "
                f"among {row.counterexamples_searched:,} searched."
            )
    return sentences


def conclusion(rows: Sequence[AgentRow], area: tuple[float, float, float, float]) -> str:
    """The comparison in words, in the spirit of Sec. 3.3; ``area`` names where zones lie."""
    sentences = []
    for row in rows:
        sentences.append(_stability_sentence(row, area))
        sentences += _beyond_sentences(row)
        sentences.append(_navigation_sentence(row))
    sentences.append(_overall(rows))
    return " ".join(sentences)
