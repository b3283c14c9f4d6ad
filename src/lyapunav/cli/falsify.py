"""``lyapunav falsify``: search the continuous start space for counterexamples to Eq. 19."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from lyapunav.analysis.falsify import check_search, checked_budget, falsify
from lyapunav.analysis.lyapunov import analyze
from lyapunav.cli.common import AgentArgument, ScenarioOption, option_error, policy_and_scenario
from lyapunav.errors import LyapunavError
from lyapunav.files import atomic_write, to_json
from lyapunav.plots import save_figure
from lyapunav.plots.trajectories import trajectories_figure
from lyapunav.policies import resolve_scenario
from lyapunav.trajectories import checked_horizon

console = Console()


def counterexample_table(result, count: int = 10) -> Table:
    table = Table(
        title=f"Counterexamples to Eq. 19 (worst {min(count, len(result.counterexamples))})"
    )
    for column in ("#", "x", "y", "theta", "L", "Delta L", "outcome", "end step"):
        table.add_column(column, justify="right")
    for rank, example in enumerate(result.counterexamples[:count], start=1):
        x, y, theta = example.start
        table.add_row(
            str(rank),
            f"{x:.4f}",
            f"{y:.4f}",
            f"{theta:.4f}",
            f"{example.lyapunov:.6g}",
            f"{example.lyapunov_increment:.6g}",
            example.outcome,
            str(example.end_step),
        )
    return table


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
    seed: Annotated[int, typer.Option(help="Seed of the random search.")] = 0,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Folder for falsify.json and figures.")
    ] = None,
) -> None:
    """Search (x, y, theta) for starts with L > 0 and Delta_n L >= 0 that a grid can miss."""

    if out is not None and out.exists() and not out.is_dir():
        raise option_error("--out", f"{out} exists and is not a folder")
    try:
        checked_budget(budget)
    except LyapunavError as exc:
        raise option_error("--budget", str(exc)) from None
    if not 0 <= grid_step < math.inf:
        raise option_error("--grid-step", f"must be >= 0 m (0: no grid), got {grid_step:g}")
    policy, chosen = policy_and_scenario(agent, scenario)
    check_search(resolve_scenario(policy, chosen), checked_horizon(horizon, "--horizon"), budget)
    grid = None
    if grid_step > 0:
        grid = analyze(
            policy, chosen, grid_step=grid_step, horizon=horizon, theta0=theta0 or 0.0, value=value
        )
    result = falsify(
        policy,
        chosen,
        horizon=horizon,
        budget=budget,
        theta=theta0,
        analysis=grid,
        seed=seed,
        value=value,
    )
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
