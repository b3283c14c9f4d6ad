"""A sweep's report: the table of its trials, and its best trials compared.

``lyapunav sweep`` makes its result folder a study (:mod:`lyapunav.report`): ``study.json``
names, for each of the ``compare`` best finished trials (in the sweep's order, best first), its
best agent and, with ``[improve]``, the improved one, with the analyses and training progress
that the trials saved (nothing is copied or recomputed). The report shows the table of every
trial before the training curves, then the comparison of those agents (``comparison.json``,
``.md``), their curves and each agent's section::

    <out>/study.json, comparison.json, comparison.md, figures/, report.html, report.md
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lyapunav.report.build import write_report
from lyapunav.report.study import StudyAgent, StudySection, write_study

#: The report's anchor and title of the sweep's table.
SECTION = ("sweep", "Sweep")


def share_text(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}%"


def _count(value: int | None) -> str:
    return "-" if value is None else str(value)


def sweep_table(rows: list[dict[str, Any]], varied: list[str]) -> tuple[list[str], list[list]]:
    """The table of the trials (:func:`lyapunav.sweeps.sweep.rows`, best first) as text cells:
    the trial, its preset and one column per key of the sweep's space, its status, its best
    agent's verdict, violating and counted starts and goal share, the improved agent's
    figures, the trial's time."""
    header = ["trial", "preset", *varied, "status", "best agent", "verdict", "violating",
              "counted", "goal", "improved", "time (s)"]  # fmt: skip
    cells = []
    for row in rows:
        improved = "-"
        if row["improved_verdict"] is not None:
            improved = (
                f"{row['improved_verdict']}, {row['improved_violating']} violating, "
                f"{share_text(row['improved_goal_share'])} goal"
            )
        cells.append(
            [
                row["trial"],
                row["preset"],
                *(str(row["overrides"][key]) for key in varied),
                row["status"],
                row["agent"] or "-",
                row["verdict"] or "-",
                _count(row["violating"]),
                _count(row["counted"]),
                share_text(row["goal_share"]),
                improved,
                "-" if row["wall_s"] is None else f"{row['wall_s']:.0f}",
            ]
        )
    return header, cells


def write_sweep_report(
    out: Path, document: dict[str, Any], rows: list[dict[str, Any]], compare: int
) -> Path | None:
    """study.json and the report of a sweep folder; None (and no report) when no trial has
    finished."""
    by_name = {entry["trial"]["name"]: entry for entry in document["trials"]}
    chosen = [row["trial"] for row in rows if row["status"] == "finished"][:compare]
    if not chosen:
        return None
    agents = []
    for name in chosen:
        result = by_name[name]["result"]
        agents.append(_study_agent(out, name, result["best"]))
        if result.get("improved") is not None:
            improved = {**result["improved"], "name": f"{name}/improved"}
            agents.append(_study_agent(out, name, improved, result["best"]["name"]))
    spec = document["sweep"]
    varied = sorted(spec["space"])
    header, cells = sweep_table(rows, varied)
    write_study(
        out,
        agents,
        {"command": "sweep", "sweep": spec["name"], "seeds": spec["seeds"], "steps": spec["steps"]},
        [
            StudySection(
                *SECTION,
                _summary(document, rows, chosen),
                tuple(header),
                tuple(tuple(row) for row in cells),
            )
        ],  # fmt: skip
    )
    html, _ = write_report(out)
    return html


def _study_agent(
    out: Path, trial: str, row: dict[str, Any], improved_from: str | None = None
) -> StudyAgent:
    """An agent of the study from its row in trial.json (its paths relative to the trial);
    ``improved_from``: the name of the agent its ``improve`` started from."""
    base = Path("trials") / trial
    progress = row.get("progress")
    if progress is not None and not (out / base / progress).is_file():
        progress = None
    return StudyAgent(
        name=row["name"],
        analysis=(base / row["analysis"]).as_posix(),
        progress=None if progress is None else (base / progress).as_posix(),
        improved_from=improved_from,
    )


def _summary(document: dict[str, Any], rows: list[dict[str, Any]], chosen: list[str]) -> tuple:
    """The sweep section's paragraphs: what was swept, how the trials ended, what is compared."""
    spec = document["sweep"]
    statuses = [entry["status"] for entry in document["trials"]]
    space = ", ".join(f"{key} in {values}" for key, values in sorted(spec["space"].items()))
    analysis = spec["analysis"]
    steps = "the preset's budget" if spec["steps"] is None else f"{spec['steps']:,}"
    wall = document.get("wall_s")
    return (
        f"Sweep '{spec['name']}': a {spec['search']} search over the presets "
        f"{', '.join(spec['presets'])}" + (f" and {space}" if space else "") + f", "
        f"{len(statuses)} trials ({statuses.count('finished')} finished, "
        f"{statuses.count('failed')} failed, {statuses.count('pending')} pending)"
        + ("" if wall is None else f"; this run took {wall:.0f} s")
        + ".",
        f"Each trial trained the seeds {spec['seeds']} as one population ({steps} environment "
        f"steps per agent) and judged each seed's best-stable agent on the "
        f"{analysis['grid_step']:g} m grid (n = {analysis['horizon']}, "
        f"{analysis['conventions']} conventions); the table lists each trial's best, best "
        "first (meeting the navigation objectives first, then the fewest violating starts, "
        "then the most goal-or-exit starts).",
        f"The comparison below is of the best {len(chosen)} finished trials' best agents"
        + (" and their improved agents." if spec.get("improve") else "."),
    )
