"""``lyapunav reproduce``: the paper's whole experiment, from training to the report."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from lyapunav.cli.common import ConventionsOption, DeviceOption, Display, QuietOption
from lyapunav.cli.compare import summary_table
from lyapunav.report.study import compare_agents, load_agents
from lyapunav.reproduce import DEFAULT_PRESETS, JUDGED_KINDS, reproduce
from lyapunav.reproduce.study import FULL_IMPROVE_MINUTES
from lyapunav.training.xla import select_device, use_fast_cpu_settings

console = Console(stderr=True)


def _numbers(text: str, option: str) -> list[int]:
    try:
        seeds = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        seeds = []
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise typer.BadParameter(
            f"{text!r} is not a list of distinct whole numbers A,B", param_hint=option
        )
    return seeds


def _names(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


def reproduce_command(
    quick: Annotated[
        bool,
        typer.Option("--quick", help="One seed per preset, capped training, one round of improve."),
    ] = False,
    presets: Annotated[
        str, typer.Option(help="The presets trained, A,B (shipped names or TOML files).")
    ] = ",".join(DEFAULT_PRESETS),
    seeds: Annotated[
        str | None,
        typer.Option(help="The seeds of every preset, A,B (default 0, or 0,1 without --quick)."),
    ] = None,
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Study folder (must not exist or be empty).")
    ] = Path("reproduction"),
    agents: Annotated[
        str,
        typer.Option(help="The agents of each seed to judge: best-stable, last (as MATLAB), best."),
    ] = ",".join(JUDGED_KINDS),
    improve_rounds: Annotated[
        int | None,
        typer.Option(
            help="Rounds of improve for the best agent (0: none; default 1 with --quick)."
        ),
    ] = None,
    improve_minutes: Annotated[
        float | None,
        typer.Option(help=f"Budget of improve (default {FULL_IMPROVE_MINUTES:g} without --quick)."),
    ] = None,
    grid_step: Annotated[float, typer.Option(help="Grid of the analysis, m.")] = 0.1,
    horizon: Annotated[int, typer.Option(help="n of Eq. 19.")] = 200,
    conventions: ConventionsOption = "strict",
    device: DeviceOption = None,
    quiet: QuietOption = False,
) -> None:
    """Train agents of the paper's actor and of the default preset, judge them, improve the best,
    compare them all and write the report."""
    chosen_seeds = None if seeds is None else _numbers(seeds, "--seeds")

    select_device(device)  # before JAX's first computation
    use_fast_cpu_settings()

    with Display(quiet) as display:
        result = reproduce(
            out,
            presets=_names(presets),
            seeds=chosen_seeds,
            quick=quick,
            grid_step=grid_step,
            horizon=horizon,
            conventions=conventions,
            kinds=_names(agents),
            improve_rounds=improve_rounds,
            improve_minutes=improve_minutes,
            progress=display,
            log=display.log,
        )
    study_agents, _ = load_agents(result.folder)
    comparison = compare_agents(study_agents)
    output = Console()
    output.print(summary_table(comparison))
    output.print("\n".join(comparison.summary))
    timings = ", ".join(f"{key[:-2]} {value:.0f} s" for key, value in result.timings.items())
    output.print(f"wrote {result.report_html} and {result.report_md} ({timings})", soft_wrap=True)


def register(root: typer.Typer) -> None:
    root.command("reproduce")(reproduce_command)
