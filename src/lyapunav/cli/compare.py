"""``lyapunav compare`` and ``lyapunav report``: agents side by side, and the study's report."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich import box
from rich.console import Console
from rich.table import Table

from lyapunav.analysis.compare import Comparison, checked_names, compare
from lyapunav.analysis.options import AnalysisOptions
from lyapunav.analysis.result import LyapunovAnalysis
from lyapunav.cli.common import ConventionsOption
from lyapunav.errors import LyapunavError
from lyapunav.files import check_output_folder, replaced_folder
from lyapunav.plots import save_figure
from lyapunav.plots.comparison import comparison_figure
from lyapunav.report.build import write_report
from lyapunav.report.study import made_by, save_study
from lyapunav.scenario import Scenario

console = Console()


def comparison_table(comparison: Comparison) -> Table:
    """The comparison as a rich table: one column per agent, under the conventions it names."""
    conventions = comparison.parameters.get("conventions", "strict")
    title = f"Comparison on scenario '{comparison.scenario_name}' ({conventions} conventions)"
    table = Table(title=title)
    table.add_column("quantity", style="bold")
    for row in comparison.rows:
        table.add_column(row.name, justify="right")
    for label, cells in comparison.table():
        if label.startswith("verdict"):  # and the verdict under the other conventions
            cells = [_coloured_verdict(cell) for cell in cells]
        table.add_row(label, *cells)
    return table


def summary_table(comparison: Comparison) -> Table:
    """The summary for a terminal: one row per agent, its name whole (the verdicts under each
    convention judged, violating starts, goal, exit and collision shares); report.html has
    the areas and the steps to the goal too."""
    rows = comparison.rows
    counted = sorted({row.counted for row in rows})
    title = f"Summary on scenario '{comparison.scenario_name}'"
    if len(counted) == 1:
        title += f" ({counted[0]:,} counted starts)"
    table = Table(title=title, box=box.SIMPLE_HEAD, pad_edge=False, collapse_padding=True)
    table.add_column("agent", no_wrap=True)
    conventions = rows[0].conventions
    others = sorted({row.cross_check.conventions for row in rows if row.cross_check})
    for name in (conventions, *others):
        table.add_column(name, justify="right")
    for name in ("violating", "goal", "exit", "collision"):
        table.add_column(name, justify="right")
    for row in rows:
        verdicts = [row.verdict] + [
            row.cross_check.verdict if row.cross_check and row.cross_check.conventions == name
            else "-" for name in others
        ]  # fmt: skip
        shares = [f"{100 * row.outcomes[key]:.1f}%" for key in ("goal", "exit", "collision")]
        table.add_row(row.name, *map(_coloured_verdict, verdicts), f"{row.violations:,}", *shares)
    return table


def _coloured_verdict(cell: str) -> str:
    if cell == "-":
        return cell
    return f"[{'green' if cell.startswith('stable') else 'red'}]{cell}[/]"


def training_progress(items: list[str], names: list[str]) -> dict[str, Path]:
    """The progress.csv of the training run of each agent given as a run's agent folder
    (``<run>/seed-<k>/<kind>``), for the report's training and stability curves."""
    found = {}
    for item, name in zip(items, names, strict=True):
        folder = Path(item)
        folder = folder.parent if folder.name == "agent.json" else folder
        csv = folder.parent / "progress.csv"
        if (folder / "agent.json").exists() and csv.exists():
            found[name] = csv
    return found


#: Why ``--out`` is refused: it is not missing, empty, or an earlier comparison (replaced whole).
OUT_PROBLEM = (
    "--out is not empty and holds no earlier result of 'lyapunav compare' (its study.json) to "
    "replace; give a new or empty folder"
)


def _earlier_comparison(folder: Path) -> bool:
    return made_by(folder, "compare")


def _write_comparison(
    folder: Path,
    comparison: Comparison,
    analyses: list[LyapunovAnalysis],
    progress: dict[str, Path],
    report: bool,
) -> None:
    """The study of a comparison: each analysis, comparison.json/.md, the figures, the report."""
    names = [row.name for row in comparison.rows]
    study = dict(zip(names, analyses, strict=True))
    save_study(folder, study, {"command": "compare"}, progress=progress)
    comparison.save(folder)
    for kind in ("sign", "outcome"):
        figure = comparison_figure(analyses, names, kind)
        save_figure(figure, folder / f"comparison_{kind}_maps.png")
    if report:
        write_report(folder)


def compare_command(
    items: Annotated[
        list[str],
        typer.Argument(
            help="Agents (folders or agent.json), analysis folders (with analysis.json), or "
            "'steer-to-target'; agents are analyzed first."
        ),
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            help="Folder for comparison.json/.md, figures, study: new, empty or an earlier "
            "comparison (replaced whole).",
        ),
    ] = None,
    name: Annotated[
        list[str] | None, typer.Option("--name", help="A name per agent, in order.")
    ] = None,
    scenario: Annotated[
        Path | None, typer.Option("--scenario", "-s", help="Scenario for the agents analyzed.")
    ] = None,
    grid_step: Annotated[float, typer.Option(help="Grid spacing for the agents, m.")] = 0.1,
    horizon: Annotated[int, typer.Option(help="n of Eq. 19 for the agents analyzed.")] = 200,
    theta0: Annotated[float, typer.Option(help="Start heading, rad.")] = 0.0,
    value: Annotated[str, typer.Option(help="reward or critic.")] = "reward",
    conventions: ConventionsOption = "strict",
    report: Annotated[
        bool, typer.Option("--report/--no-report", help="Also write report.html and report.md.")
    ] = False,
) -> None:
    """Compare agents on stability (Eq. 19) and on the navigation objectives (Sec. 3.3), under
    one set of conventions (agents are analyzed under --conventions; a mix is refused)."""

    if name is not None:
        checked_names(name, len(items), "--name")
    options = AnalysisOptions(
        grid_step=grid_step,
        horizon=horizon,
        theta0=theta0,
        value=value,
        conventions=conventions,
    )
    if out is not None:
        check_output_folder(out, _earlier_comparison, LyapunavError, OUT_PROBLEM)
    chosen = Scenario.resolve(scenario) if scenario is not None else None
    comparison, analyses = compare(items, name, chosen, options=options)
    console.print(comparison_table(comparison))
    console.print(comparison.conclusion, soft_wrap=False)
    if out is None:
        return
    progress = training_progress(items, [row.name for row in comparison.rows])
    with replaced_folder(out, _earlier_comparison, LyapunavError, OUT_PROBLEM) as folder:
        _write_comparison(folder, comparison, analyses, progress, report)
    console.print(f"wrote {out}/comparison.json, comparison.md and figures", soft_wrap=True)


def report_command(
    folder: Annotated[Path, typer.Argument(help="A study folder (with study.json).")],
) -> None:
    """Rebuild report.html and report.md of a study from its saved results (no recomputing);
    the report's figures (FOLDER/figures) are replaced whole."""
    html_path, md_path = write_report(folder)
    console.print(f"wrote {html_path} and {md_path}", soft_wrap=True)


def register(root: typer.Typer) -> None:
    root.command("compare")(compare_command)
    root.command("report")(report_command)
