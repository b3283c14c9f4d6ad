"""The report of a study: ``report.html`` (one self-contained, offline file) and ``report.md``.

A *study* is a folder with a manifest, ``study.json``, naming the scenario, the agents and, for
each, its saved analysis, trajectories and training curve. :func:`write_report` builds both
reports from those saved results without recomputing any analysis: the figures are drawn again
from the saved grids, the interactive 3-D surfaces of L and Delta L are embedded with plotly.js
inlined (no CDN, no network), and static figures are embedded as PNG data.

The HTML comes from the Jinja2 template ``templates/report.html.j2`` with autoescaping, so that
agent and scenario names, which users choose, are text in the page and never markup or script;
``report.md`` escapes them too (:mod:`lyapunav.markdown`). The manifest and the saved
results are
read by :mod:`lyapunav.report.study` (re-exported here), which keeps every path inside the study
folder.

Layout of a study folder::

    study.json                   the manifest (format lyapunav-study)
    agents/NAME/analysis.json, analysis.npz            each agent's analysis
    agents/NAME/trajectories.npz, progress.csv         its trajectories (Figures 9, 14), training
    comparison.json, .md         the comparison (lyapunav.analysis.compare)
    figures/                     the report's figures, replaced whole by each report:
        scenario.png                 the map (Figure 6)
        training_curves.png          returns against episodes, per agent (when trained)
        stability_curves.png         the stability tracked during training (when tracked)
        comparison_sign_maps.png     Delta L sign maps of the agents, side by side
        comparison_outcome_maps.png  navigation outcome maps of the agents, side by side
        comparison_profiles.png      the horizon profiles of the agents (when analyzed with one)
        agents/NAME/*.png            each agent's figures
    report.html, report.md
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jinja2
import matplotlib.pyplot as plt
import numpy as np
import plotly.graph_objects as go
import plotly.io as pio
from markupsafe import Markup
from plotly.offline import get_plotlyjs

from lyapunav import markdown
from lyapunav.analysis.compare import Comparison, compare_analyses
from lyapunav.analysis.result import LyapunovAnalysis, load_analysis
from lyapunav.files import atomic_write, replaced_folder
from lyapunav.plots import save_figure, scenario_figure
from lyapunav.plots.analysis import write_analysis_figures
from lyapunav.plots.beyond import holding_share_figure
from lyapunav.plots.comparison import comparison_figure
from lyapunav.plots.grids import interest_range
from lyapunav.report.study import (
    STUDY_FORMAT,
    STUDY_NAME,
    STUDY_VERSION,
    ReportError,
    StudyAgent,
    folder_names,
    load_trajectories,
    made_by,
    read_progress,
    read_study,
    save_study,
    save_trajectories,
    slug,
    write_study,
)
from lyapunav.rollout import OUTCOMES, Trajectories

#: The report's figure folder in a study, replaced whole by each report.
FIGURES = "figures"
#: Violating starts listed per agent in the report's table, worst first.
VIOLATIONS_LISTED = 25


EPISODE_COLUMNS = ("episode",)
RETURN_COLUMNS = ("episode_return", "return")
AVERAGE_COLUMNS = ("average_return", "moving_average_return", "average")


def _column(progress: dict[str, np.ndarray], names: tuple[str, ...]) -> np.ndarray | None:
    return next((progress[name] for name in names if name in progress), None)


def training_curves_figure(curves: dict[str, dict[str, np.ndarray]]):
    """Returns of the training episodes and their moving average, one colour per agent."""

    figure, axes = plt.subplots(figsize=(8, 4.5))
    for index, (name, progress) in enumerate(curves.items()):
        episode = _column(progress, EPISODE_COLUMNS)
        returns = _column(progress, RETURN_COLUMNS)
        average = _column(progress, AVERAGE_COLUMNS)
        if episode is None:
            continue
        colour = f"C{index}"
        if returns is not None:
            axes.plot(episode, returns, color=colour, alpha=0.25, linewidth=0.8)
        if average is not None:
            axes.plot(episode, average, color=colour, linewidth=1.8, label=f"{name} (average)")
    axes.set_xlabel("episode")
    # Eq. 13 grows as 5 / dist^2 near the target: a few near passes reach 1e5 and more, so the
    # axis is linear up to 100 and logarithmic beyond, to keep the ordinary episodes readable.
    axes.set_yscale("symlog", linthresh=100.0)
    axes.set_ylabel("episode return (symlog)")
    axes.set_title("Training: episode returns (light) and their moving average (50 episodes)")
    axes.grid(alpha=0.3)
    if axes.get_legend_handles_labels()[0]:
        axes.legend(fontsize=8)
    return figure


def tracked(progress: dict[str, np.ndarray]) -> np.ndarray | None:
    """The rows of a progress.csv where the stability was tracked, or None."""
    share = progress.get("violating_share")
    if share is None or not np.isfinite(share).any():
        return None
    return np.isfinite(share)


def stability_curves_figure(curves: dict[str, dict[str, np.ndarray]]):
    """The stability tracked during training against the episodes: the violating share of the
    counted starts and the goal-or-exit share of the feasible starts, on the tracking grid."""

    figure, (violating, navigating) = plt.subplots(1, 2, figsize=(10, 4), sharex=True)
    for index, (name, progress) in enumerate(curves.items()):
        rows = tracked(progress)
        if rows is None:
            continue
        episode = progress["episode"][rows]
        colour = f"C{index}"
        share = progress["violating_share"][rows]
        violating.plot(episode, share, "o-", color=colour, label=name)
        navigation = progress["goal_share"][rows] + progress["exit_share"][rows]
        navigating.plot(episode, navigation, "o-", color=colour, label=name)
        # best-stable: the fewest violating, then the most goal-or-exit, then the earliest
        best = np.lexsort((episode, -navigation, share))[0]
        for axes, values in ((violating, share), (navigating, navigation)):
            axes.plot(episode[best], values[best], "*", color=colour, markersize=14, mec="k")
    violating.set_ylabel("violating share of the counted starts")
    navigating.set_ylabel("goal or exit share of the feasible starts")
    navigating.axhline(0.9, color="0.5", linestyle="--", linewidth=1)
    for axes in (violating, navigating):
        axes.set_xlabel("episode")
        axes.set_ylim(-0.02, 1.02)
        axes.grid(alpha=0.3)
    violating.set_title("Eq. 19 broken (tracking grid; star: best-stable)")
    navigating.set_title("navigation objectives (dashed: 90%)")
    if violating.get_legend_handles_labels()[0]:
        violating.legend(fontsize=8)
    figure.tight_layout()
    return figure


# -- interactive surfaces -------------------------------------------------------------------


def _surface_html(result: LyapunovAnalysis, quantity: str, div_id: str) -> str:
    """A plotly 3-D surface of L or Delta L over the counted starts, clipped to their range."""

    if quantity == "lyapunov":
        values, title, floor = result.lyapunov, "L = MaxReward - value(s0)", None
    else:
        values = result.lyapunov_increment
        title, floor = "Delta_n L = value(s0) - value(s_n)", -result.max_reward
    low, high = interest_range(values, result.counted, floor)
    shown = np.where(result.counted, np.clip(values, low, high), np.nan)
    figure = go.Figure(
        go.Surface(
            x=result.x,
            y=result.y,
            z=shown,
            colorscale="Viridis",
            cmin=low,
            cmax=high,
            colorbar={"title": {"text": "L" if quantity == "lyapunov" else "Delta L"}},
        )
    )
    figure.update_layout(
        title=f"{title} (counted starts; clipped to [{low:.4g}, {high:.4g}])",
        scene={"xaxis_title": "x [m]", "yaxis_title": "y [m]", "zaxis_title": quantity},
        height=520,
        margin={"l": 0, "r": 0, "t": 50, "b": 0},
    )
    return pio.to_html(
        figure, include_plotlyjs=False, full_html=False, div_id=div_id, config={"responsive": True}
    )


# -- tables ----------------------------------------------------------------------------------


def violating_starts(result: LyapunovAnalysis, count: int = VIOLATIONS_LISTED) -> list[dict]:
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


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}" if math.isfinite(value) else "-"
    return str(value)


def _table(header: list[Any], rows: list[list[Any]]) -> dict[str, list]:
    """A table for the template: the header and the rows of formatted cells."""
    return {"header": [str(name) for name in header], "rows": [[_cell(v) for v in r] for r in rows]}


def _md_table(header: list[Any], rows: list[list[Any]]) -> str:
    return markdown.table(header, [[_cell(value) for value in row] for row in rows])


# -- the report ------------------------------------------------------------------------------


@dataclass
class _Agent:
    """An agent of the study with its loaded results and, once drawn, its figures."""

    entry: StudyAgent
    analysis: LyapunovAnalysis
    trajectories: Trajectories | None
    progress: dict[str, np.ndarray] | None
    figures: dict[str, Path] = field(default_factory=dict)


def _load_agents(folder: Path) -> tuple[list[_Agent], dict[str, Any]]:
    entries, parameters = read_study(folder)
    agents = []
    for entry in entries:
        analysis = load_analysis(folder / entry.analysis)
        trajectories = (
            load_trajectories(folder / entry.trajectories, analysis.scenario)
            if entry.trajectories
            else None
        )
        progress = read_progress(folder / entry.progress) if entry.progress else None
        agents.append(_Agent(entry, analysis, trajectories, progress))
    return agents, parameters


def write_figures(folder: Path, agents: list[_Agent]) -> dict[str, Path]:
    """Draw every figure of the report from the saved results into ``folder``, the study's
    figures first (returned, name -> path), each agent's under ``agents/NAME`` (kept in
    ``agent.figures``, stem -> path)."""

    scenario = agents[0].analysis.scenario
    figures = {"scenario": save_figure(scenario_figure(scenario), folder / "scenario.png")}
    curves = {agent.entry.name: agent.progress for agent in agents if agent.progress}
    if curves:
        figures["training"] = save_figure(
            training_curves_figure(curves), folder / "training_curves.png"
        )
    stability = {
        name: progress for name, progress in curves.items() if tracked(progress) is not None
    }
    if stability:
        figures["stability"] = save_figure(
            stability_curves_figure(stability), folder / "stability_curves.png"
        )
    analyses = [agent.analysis for agent in agents]
    names = [agent.entry.name for agent in agents]
    for kind in ("sign", "outcome"):
        path = folder / f"comparison_{kind}_maps.png"
        figures[f"comparison_{kind}"] = save_figure(comparison_figure(analyses, names, kind), path)
    if any(result.profile is not None for result in analyses):
        path = folder / "comparison_profiles.png"
        figures["comparison_profiles"] = save_figure(holding_share_figure(analyses, names), path)
    for agent, stem in zip(agents, folder_names(names), strict=True):
        drawn = write_analysis_figures(agent.analysis, folder / "agents" / stem, agent.trajectories)
        agent.figures = {path.stem: path for path in drawn}
    return figures


def write_report(folder: str | Path) -> tuple[Path, Path]:
    """Build ``report.html`` and ``report.md`` of a study folder from its saved results.

    The figures are drawn into a new folder that then replaces ``figures/`` whole, so that no
    figure of an earlier report stays; ``comparison.json``, ``comparison.md`` and the two reports
    are replaced file by file, atomically.
    """
    folder = Path(folder)
    agents, parameters = _load_agents(folder)
    comparison = compare_analyses(
        [agent.analysis for agent in agents], [agent.entry.name for agent in agents]
    )
    problem = f"exists and is not the report's figure folder ({FIGURES}/)"
    with replaced_folder(folder / FIGURES, lambda _: True, ReportError, problem) as drawn:
        figures = write_figures(drawn, agents)
        page = _html_page(agents, comparison, figures, parameters)
        link = lambda path: f"{FIGURES}/{path.relative_to(drawn).as_posix()}"  # noqa: E731
        text = _markdown(link, agents, comparison, figures, parameters)
    comparison.save(folder)
    return atomic_write(folder / "report.html", page), atomic_write(folder / "report.md", text)


def _image(path: Path, alt: str) -> dict[str, str]:
    """An image for the template: its alt text and the PNG inlined as a data URI."""
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return {"alt": alt, "src": f"data:image/png;base64,{data}"}


def _parameters_rows(parameters: dict[str, Any], comparison: Comparison) -> list[list[Any]]:
    merged = {**comparison.parameters, **parameters}
    return [
        [key, json.dumps(value) if isinstance(value, dict | list) else value]
        for key, value in merged.items()
    ]


#: The HTML templates; autoescaping makes every value text unless marked safe.
_TEMPLATES = jinja2.Environment(
    loader=jinja2.PackageLoader("lyapunav.report", "templates"),
    autoescape=True,
    undefined=jinja2.StrictUndefined,
    trim_blocks=True,
    lstrip_blocks=True,
    keep_trailing_newline=True,
)

_STUDY_FIGURES = {
    "scenario": "the map",
    "training": "training curves",
    "stability": "stability during training",
    "comparison_sign": "Delta L sign maps",
    "comparison_outcome": "outcome maps",
    "comparison_profiles": "horizon profiles",
}


def _html_page(agents, comparison, figures, parameters) -> str:

    scenario = agents[0].analysis.scenario
    nav = [("scenario", "Scenario"), ("training", "Training"), ("comparison", "Comparison")]
    nav += [(f"agent-{i}", agent.entry.name) for i, agent in enumerate(agents)]
    return _TEMPLATES.get_template("report.html.j2").render(
        scenario=scenario.name,
        plotlyjs=Markup(get_plotlyjs()),
        nav=[*nav, ("parameters", "Parameters")],
        scenario_table=_table(["", ""], [[k, v] for k, v in scenario.summary().items()]),
        figures={key: _image(path, _STUDY_FIGURES[key]) for key, path in figures.items()},
        comparison_table=_table(
            ["quantity", *[row.name for row in comparison.rows]],
            [[label, *cells] for label, cells in comparison.table()],
        ),
        conclusion=comparison.conclusion,
        agents=[_html_agent(index, agent) for index, agent in enumerate(agents)],
        parameters=_table(["parameter", "value"], _parameters_rows(parameters, comparison)),
    )


def _html_agent(index: int, agent: _Agent) -> dict[str, Any]:
    """What the template shows of one agent."""
    name, result = agent.entry.name, agent.analysis
    alts = {
        "trajectories": f"trajectories of {name}",
        "increment_regions": f"Delta L sign map of {name}",
        "outcomes": f"outcome map of {name}",
        "violations": f"violating starts of {name}",
    }
    figures = {
        stem: _image(path, alts.get(stem, f"{stem} of {name}"))
        for stem, path in agent.figures.items()
    }
    listed = violating_starts(result)
    sections = [
        {
            "anchor": section.anchor,
            "title": section.title,
            "text": section.text,
            "table": None if section.table is None else _table(*section.table),
            "figures": [figures[stem] for stem in section.figures if stem in figures],
        }
        for section in beyond_sections(result)
    ]
    return {
        "index": index,
        "name": name,
        "stable": result.stable,
        "verdict": result.verdict,
        "figures": figures,
        "surfaces": [
            Markup(_surface_html(result, "lyapunov", f"surface-lyapunov-{index}")),
            Markup(_surface_html(result, "increment", f"surface-increment-{index}")),
        ],
        "violations": _table(list(listed[0]), [list(row.values()) for row in listed])
        if listed
        else None,
        "sections": sections,
    }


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


def _markdown(link, agents, comparison, figures, parameters) -> str:
    """report.md: the tables and the conclusion, and links to the figures (``link`` gives the
    path of a figure relative to the study folder); the user's names are escaped."""
    scenario = agents[0].analysis.scenario

    def image(key: str, alt: str) -> str:
        return f"![{alt}]({link(figures[key])})" if key in figures else ""

    lines = [
        f"# Lyapunov stability report: scenario '{markdown.escape(scenario.name)}'",
        "",
        "## Scenario",
        "",
        _md_table(["", ""], [[k, v] for k, v in scenario.summary().items()]),
        "",
        image("scenario", "the map"),
        "",
        "## Training",
        "",
        image("training", "training curves")
        or "No training curves: the agents were not trained in this study.",
        "",
        image("stability", "stability during training"),
        "",
        "## Comparison",
        "",
        comparison.to_markdown(),
        image("comparison_sign", "Delta L sign maps"),
        image("comparison_outcome", "outcome maps"),
        "",
    ]
    if "comparison_profiles" in figures:
        lines += [image("comparison_profiles", "horizon profiles"), ""]
    for agent in agents:
        lines += _markdown_agent(link, agent)
    lines += [
        "## Parameters",
        "",
        _md_table(["parameter", "value"], _parameters_rows(parameters, comparison)),
        "",
    ]
    return "\n".join(lines)


_MARKDOWN_FIGURES = (
    "trajectories",
    "lyapunov_surface_clipped",
    "increment_surface_clipped",
    "increment_regions",
    "outcomes",
    "violations",
)


def _markdown_agent(link, agent: _Agent) -> list[str]:
    name, result = markdown.escape(agent.entry.name), agent.analysis

    def images(stems: Sequence[str]) -> list[str]:
        return [
            f"![{stem} of {name}]({link(agent.figures[stem])})"
            for stem in stems
            if stem in agent.figures
        ]

    lines = [f"## {name}: {result.verdict}", "", *images(_MARKDOWN_FIGURES), ""]
    listed = violating_starts(result)
    if listed:
        lines += [
            "Violating starts (worst first):",
            "",
            _md_table(list(listed[0]), [list(row.values()) for row in listed]),
            "",
        ]
    else:
        lines += ["No violating start: every counted start satisfies Eq. 19.", ""]
    for section in beyond_sections(result):
        lines += [f"### {section.title}", ""]
        for text in section.text:
            lines += [text, ""]
        if section.table is not None:
            lines += [_md_table(*section.table), ""]
        lines += [*images(section.figures), ""]
    return lines


__all__ = [
    "FIGURES",
    "STUDY_FORMAT",
    "STUDY_NAME",
    "STUDY_VERSION",
    "ReportError",
    "StudyAgent",
    "beyond_sections",
    "folder_names",
    "load_trajectories",
    "made_by",
    "read_progress",
    "read_study",
    "save_study",
    "save_trajectories",
    "slug",
    "stability_curves_figure",
    "tracked",
    "training_curves_figure",
    "violating_starts",
    "write_figures",
    "write_report",
    "write_study",
]
