"""``lyapunav scenario``: draw and check scenario files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from lyapunav.plots import FIGURE_FORMATS, save_figure, scenario_figure
from lyapunav.scenario import Scenario

app = typer.Typer(help="Draw and validate scenario files (maps).", no_args_is_help=True)
console = Console()


def _summary_table(scenario: Scenario) -> Table:
    table = Table(title=f"Scenario '{scenario.name}'", show_header=False)
    table.add_column(style="bold")
    table.add_column()
    for key, value in scenario.summary().items():
        table.add_row(key, str(value))
    return table


@app.command("show")
def show(
    file: Annotated[
        Path | None, typer.Argument(help="Scenario TOML file or 'paper' (the default).")
    ] = None,
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Figure file (.png, .svg or .pdf).")
    ] = Path("map.png"),
) -> None:
    """Draw the map as in Figure 6: obstacles as crosses, the target as a circle, the exit."""

    scenario = Scenario.resolve(file)
    if out.suffix.lower() not in FIGURE_FORMATS:
        raise typer.BadParameter(
            f"must end in one of {', '.join(FIGURE_FORMATS)}", param_hint="--out"
        )
    console.print(_summary_table(scenario))
    save_figure(scenario_figure(scenario), out)
    console.print(f"wrote {out}", soft_wrap=True)


@app.command("check")
def check(file: Annotated[Path, typer.Argument(help="Scenario TOML file to validate.")]) -> None:
    """Validate a scenario file and print its summary."""
    scenario = Scenario.from_toml(file)
    console.print(_summary_table(scenario))
    console.print(f"[green]ok[/green]: {file} is a valid scenario", soft_wrap=True)


def register(root: typer.Typer) -> None:
    root.add_typer(app, name="scenario")
