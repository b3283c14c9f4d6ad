"""``lyapunav sweep``: train and judge a grid or random search of configurations, on Ray."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich import box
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
    """The report's table of the trials, narrower: the varied keys by their last word, without
    the best agent's name and the counted starts (in the report), and the status where every
    trial finished."""
    varied = sorted(document["sweep"]["space"])
    header, cells = sweep_table(rows(document), varied)
    dropped = {header.index("best agent"), header.index("counted")}
    if all(entry["status"] == "finished" for entry in document["trials"]):
        dropped.add(header.index("status"))
    header = [
        name.rsplit(".", 1)[-1].replace("_", " ") if name in varied else name for name in header
    ]
    table = Table(
        title="Sweep: each trial's best agent (best first)", box=box.SIMPLE_HEAD, pad_edge=False
    )
    for index, name in enumerate(header):
        if index not in dropped:
            widest = max((len(row[index]) for row in cells), default=1)
            table.add_column(name, overflow="fold", min_width=min(widest, 24))
    for row in cells:
        table.add_row(*(cell for index, cell in enumerate(row) if index not in dropped))
    return table


def register(root: typer.Typer) -> None:
    root.command("sweep")(sweep_command)
