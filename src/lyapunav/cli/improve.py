"""``lyapunav improve``: alternate analysis and focused retraining until an agent is stable."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from lyapunav.cli.common import ConventionsOption, Display, QuietOption
from lyapunav.guided.improve import checked_judging, improve
from lyapunav.guided.tracking import TrackingSpec
from lyapunav.training.presets import parse_override
from lyapunav.training.xla import use_fast_cpu_settings

console = Console(stderr=True)


def improve_command(
    agent: Annotated[Path, typer.Argument(help="The agent to improve (folder or agent.json).")],
    rounds: Annotated[int, typer.Option("--rounds", "-r", help="Rounds at most.")] = 3,
    steps: Annotated[
        int, typer.Option("--steps", help="Agent steps of retraining per seed and round.")
    ] = 50_000,
    focus_share: Annotated[
        float,
        typer.Option("--focus-share", help="Share of episodes started in the violation zones."),
    ] = 0.5,
    seeds: Annotated[int, typer.Option("--seeds", help="Agents retrained per round.")] = 2,
    seed: Annotated[int, typer.Option("--seed", help="Seeds of round r: seed + r * seeds...")] = 0,
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Result folder (must not exist or be empty).")
    ] = Path("improved"),
    grid_step: Annotated[float, typer.Option(help="Grid of the judging analysis, m.")] = 0.1,
    horizon: Annotated[int, typer.Option(help="n of Eq. 19 in the judging analysis.")] = 200,
    conventions: ConventionsOption = "strict",
    anchor_weight: Annotated[
        float,
        typer.Option(
            "--anchor-weight",
            help="Weight of the trust region around the best-stable agent (0: none).",
        ),
    ] = 100.0,
    anchored_share: Annotated[
        float,
        typer.Option("--anchored-share", help="Share of the seeds in the trust region."),
    ] = 0.5,
    track_every: Annotated[
        int,
        typer.Option("--track-every", help="Track the stability every K episodes (0: off)."),
    ] = 5,
    track_grid_step: Annotated[
        float | None,
        typer.Option(
            "--track-grid-step",
            help="Grid step of the tracking analysis (m); default: the judging grid's.",
        ),
    ] = None,
    settings: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override a preset field of the retraining: --set k=v."),
    ] = None,
    quiet: QuietOption = False,
) -> None:
    """Analyze AGENT, retrain it where it is not stable or collides, keep the best; repeat.

    Stops when the agent is stable and reaches the goal or exits from at least 90% of the
    feasible starts, or after --rounds rounds. The best agent is OUT/best.
    """

    use_fast_cpu_settings()

    overrides = dict(parse_override(text) for text in settings or [])
    # --grid-step and --horizon first, so that a bad one is not blamed on the tracking options
    # that default to them
    grid_step, horizon = checked_judging(grid_step, horizon)
    with Display(quiet) as display:
        result = improve(
            agent,
            out=out,
            rounds=rounds,
            steps=steps,
            focus_share=focus_share,
            seeds=seeds,
            seed=seed,
            grid_step=grid_step,
            horizon=horizon,
            conventions=conventions,
            overrides=overrides,
            anchor_weight=anchor_weight,
            anchored_share=anchored_share,
            tracking=TrackingSpec(
                track_every, grid_step if track_grid_step is None else track_grid_step, horizon
            ),
            progress=display,
            log=display.log,
        )
    Console().print(_table(result))
    best = result.best
    verdict = "stable" if best.analysis.stable else "not stable"
    navigation = "meets" if best.navigates else "does not meet"
    Console().print(
        f"best: {best.name} ({verdict}; {navigation} the navigation objectives), "
        f"saved to {result.agent_dir} ({result.elapsed_s:.0f} s)",
        soft_wrap=True,
    )


def _table(result) -> Table:
    table = Table(title=f"improve {result.folder}")
    for column in ("agent", "verdict", "violating", "area m²", "goal", "exit", "collision"):
        table.add_column(column, overflow="fold")
    judged = [row for entry in result.rounds for row in entry["candidates"]]
    for row in [result.best.to_dict(), *judged]:
        table.add_row(
            row["name"],
            row["verdict"],
            f"{row['violating']} / {row['counted']}",
            f"{row['violating_area_m2']:.2f}",
            *(f"{100 * (row[name] or 0):.1f}%" for name in ("goal_share", "exit_share")),
            f"{100 * (row['collision_share'] or 0):.1f}%",
        )
    return table


def register(root: typer.Typer) -> None:
    root.command("improve")(improve_command)
