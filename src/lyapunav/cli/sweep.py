"""``lyapunav sweep``: train and judge a grid or random search of configurations, on Ray."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from lyapunav.cli.common import QuietOption
from lyapunav.sweeps.report import sweep_table
from lyapunav.sweeps.sweep import SWEEP_FILE, rows, run_sweep
from lyapunav.training.xla import use_fast_cpu_settings

console = Console()


def sweep_command(
    sweep_file: Annotated[
        Path, typer.Argument(help="The sweep file (TOML).", metavar="SWEEP_FILE")
    ],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Result folder (must not exist or be empty).")
    ],
    resume: Annotated[
        bool, typer.Option("--resume", help="Keep OUT's finished trials; run the others again.")
    ] = False,
    address: Annotated[
        str | None, typer.Option(help="The Ray cluster to join (default: a local Ray).")
    ] = None,
    serial: Annotated[
        bool, typer.Option("--serial", help="The trials one after another, without Ray.")
    ] = False,
    quiet: QuietOption = False,
) -> None:
    """Train each configuration of SWEEP_FILE (its seeds as one population), judge each seed's
    best-stable agent (and improve the best, with an improve table); one Ray trial per
    configuration.
    Writes OUT/sweep.json, OUT/trials/ and the report (OUT/report.html, .md: the trials'
    table and the best trials compared); prints the trials, best first."""
    use_fast_cpu_settings()  # before JAX's first computation (Ray's workers inherit it)
    document = run_sweep(
        sweep_file,
        out,
        resume=resume,
        address=address,
        serial=serial,
        log=None if quiet else console.print,
    )
    console.print(_table(document))
    console.print(f"wrote {out / SWEEP_FILE}", soft_wrap=True)


def _table(document: dict[str, Any]) -> Table:
    header, cells = sweep_table(rows(document), sorted(document["sweep"]["space"]))
    table = Table(title="Sweep: each trial's best agent (best first)")
    for column in header:
        table.add_column(column)
    for row in cells:
        table.add_row(*row)
    return table


def register(root: typer.Typer) -> None:
    root.command("sweep")(sweep_command)
