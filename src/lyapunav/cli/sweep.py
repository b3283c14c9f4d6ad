"""``lyapunav sweep``: train and judge a grid or random search of configurations, on Ray."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from lyapunav.cli.common import QuietOption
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
    Writes OUT/sweep.json and OUT/trials/; prints the trials, best first."""
    use_fast_cpu_settings()  # before JAX's first computation (Ray's workers inherit it)
    document = run_sweep(
        sweep_file,
        out,
        resume=resume,
        address=address,
        serial=serial,
        log=None if quiet else console.print,
    )
    console.print(_table(rows(document)))
    console.print(f"wrote {out / SWEEP_FILE}", soft_wrap=True)


def _share(value: Any) -> str:
    return "-" if value is None else f"{100 * value:.1f}%"


def _table(table_rows: list[dict[str, Any]]) -> Table:
    table = Table(title="Sweep: each trial's best agent (best first)")
    for column in ("trial", "preset", "overrides", "status", "verdict", "violating", "goal",
                   "improved", "wall"):  # fmt: skip
        table.add_column(column)
    for row in table_rows:
        overrides = ", ".join(f"{key}={value}" for key, value in row["overrides"].items())
        violating = "-" if row["violating"] is None else f"{row['violating']}/{row['counted']}"
        improved = "-"
        if row["improved_verdict"] is not None:
            improved = (
                f"{row['improved_verdict']}, {row['improved_violating']} violating, "
                f"{_share(row['improved_goal_share'])} goal"
            )
        wall = "-" if row["wall_s"] is None else f"{row['wall_s']:.0f} s"
        table.add_row(row["trial"], row["preset"], overrides or "-", row["status"],
                      row["verdict"] or "-", violating, _share(row["goal_share"]), improved,
                      wall)  # fmt: skip
    return table


def register(root: typer.Typer) -> None:
    root.command("sweep")(sweep_command)
