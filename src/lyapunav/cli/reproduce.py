"""``lyapunav reproduce``: the paper's whole experiment, from training to the report."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from lyapunav.cli.common import PRESET_HELP, ConventionsOption, DeviceOption, Display, QuietOption
from lyapunav.cli.compare import comparison_table
from lyapunav.report.study import compare_agents, load_agents
from lyapunav.reproduce import reproduce
from lyapunav.training.xla import select_device, use_fast_cpu_settings

console = Console(stderr=True)


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        seeds = []
    if not seeds or len(set(seeds)) != len(seeds):
        raise typer.BadParameter(
            f"{text!r} is not a list of distinct seeds A,B", param_hint="--seeds"
        )
    return seeds


def reproduce_command(
    quick: Annotated[
        bool, typer.Option("--quick", help="Cap training so that the run takes minutes.")
    ] = False,
    preset: Annotated[str, typer.Option(help=PRESET_HELP)] = "tuned",
    seeds: Annotated[str, typer.Option(help="The seeds of the agents, A,B.")] = "0,1",
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Study folder (must not exist or be empty).")
    ] = Path("reproduction"),
    agent: Annotated[
        str,
        typer.Option(help="Agent of each seed to judge: last (as MATLAB), best or best-stable."),
    ] = "last",
    grid_step: Annotated[float, typer.Option(help="Grid of the analysis, m.")] = 0.1,
    horizon: Annotated[int, typer.Option(help="n of Eq. 19.")] = 200,
    conventions: ConventionsOption = "strict",
    device: DeviceOption = None,
    quiet: QuietOption = False,
) -> None:
    """Train two agents on the paper's map, simulate, analyze, compare and write the report."""
    chosen_seeds = _seeds(seeds)

    select_device(device)  # before JAX's first computation
    use_fast_cpu_settings()

    with Display(quiet) as display:
        result = reproduce(
            out,
            preset=preset,
            seeds=chosen_seeds,
            quick=quick,
            grid_step=grid_step,
            horizon=horizon,
            conventions=conventions,
            agent=agent,
            progress=display,
            log=display.log,
        )
    agents, _ = load_agents(result.folder)
    comparison = compare_agents(agents)
    output = Console()
    output.print(comparison_table(comparison))
    output.print(comparison.conclusion)
    timings = ", ".join(f"{key[:-2]} {value:.0f} s" for key, value in result.timings.items())
    output.print(f"wrote {result.report_html} and {result.report_md} ({timings})", soft_wrap=True)


def register(root: typer.Typer) -> None:
    root.command("reproduce")(reproduce_command)
