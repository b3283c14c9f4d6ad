"""``lyapunav falsify``: search the continuous start space for counterexamples to Eq. 19."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from lyapunav.analysis.analyze import analyze
from lyapunav.analysis.falsify import falsify
from lyapunav.analysis.options import search_heading
from lyapunav.cli.analyze import analysis_options, counterexample_table
from lyapunav.cli.common import (
    AgentArgument,
    ConventionsOption,
    DeviceOption,
    ScenarioOption,
    option_error,
    policy_and_scenario,
)
from lyapunav.files import atomic_write, to_json
from lyapunav.plots import save_figure
from lyapunav.plots.trajectories import trajectories_figure
from lyapunav.training.xla import select_device

console = Console()


def falsify_command(
    agent: AgentArgument,
    budget: Annotated[
        int, typer.Option(help="Closed-loop rollouts to spend on the search.")
    ] = 20000,
    scenario: ScenarioOption = None,
    horizon: Annotated[int, typer.Option(help="n of Eq. 19.")] = 200,
    theta0: Annotated[
        float | None,
        typer.Option(help="Fix the start heading (rad); default: search headings too."),
    ] = None,
    grid_step: Annotated[
        float,
        typer.Option(
            help="Seed the search from the worst cells of a grid of this step (m); 0: no grid."
        ),
    ] = 0.5,
    value: Annotated[
        str, typer.Option(help="reward (Sec. 2.3) or critic (Q(s, pi(s)), Figure 4).")
    ] = "reward",
    conventions: ConventionsOption = "strict",
    seed: Annotated[int, typer.Option(help="Seed of the random search.")] = 0,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Folder for falsify.json and figures.")
    ] = None,
    device: DeviceOption = None,
) -> None:
    """Search (x, y, theta) for starts with L > 0 and Delta_n L >= 0 that a grid can miss."""
    select_device(device)

    if out is not None and out.exists() and not out.is_dir():
        raise option_error("--out", f"{out} exists and is not a folder")
    if not 0 <= grid_step < math.inf:
        raise option_error("--grid-step", f"must be >= 0 m (0: no grid), got {grid_step:g}")
    grid = {"grid_step": grid_step} if grid_step > 0 else {}
    options = analysis_options(
        {"counterexamples": "--budget"},
        horizon=horizon,
        **search_heading(theta0),
        value=value,
        conventions=conventions,
        seed=seed,
        counterexamples=budget,
        **grid,
    )
    policy, chosen = policy_and_scenario(agent, scenario)
    if grid:  # the search seeded from the worst cells of the grid, as ``analyze`` runs it
        result = analyze(policy, chosen, options=options).counterexamples
    else:
        result = falsify(policy, chosen, options=options)
    if result.found:
        console.print(counterexample_table(result))
    console.print(result.statement(), soft_wrap=False)
    if out is None:
        return
    atomic_write(out / "falsify.json", to_json(result.to_dict()))
    if result.trajectories is not None:
        figure = trajectories_figure(result.trajectories, "Counterexamples to Eq. 19")
        save_figure(figure, out / "counterexamples.png")
    console.print(f"wrote {out}/falsify.json", soft_wrap=True)


def register(root: typer.Typer) -> None:
    root.command("falsify")(falsify_command)
