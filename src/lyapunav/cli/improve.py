"""``lyapunav improve``: alternate analysis and focused retraining until an agent is stable."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from lyapunav.analysis.headings import parse_headings
from lyapunav.cli.common import ConventionsOption, DeviceOption, Display, QuietOption
from lyapunav.guided.focus import DEFAULT_SHARE
from lyapunav.guided.improve import (
    DEFAULT_GOAL_SHARE,
    DEFAULT_ROUNDS,
    DEFAULT_STEPS,
    FALSIFY_BUDGET,
    TRACK_EVERY,
    checked_judging,
    improve,
)
from lyapunav.guided.schedule import DEFAULT_PATIENCE
from lyapunav.guided.tracking import TrackingSpec
from lyapunav.training.presets import parse_override
from lyapunav.training.xla import select_device, use_fast_cpu_settings

console = Console(stderr=True)


def improve_command(
    agent: Annotated[Path, typer.Argument(help="The agent to improve (folder or agent.json).")],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Result folder (must not exist or be empty).")
    ] = Path("improved"),
    rounds: Annotated[
        int | None,
        typer.Option(
            "--rounds",
            "-r",
            help=f"Rounds at most (default {DEFAULT_ROUNDS}; with --minutes, the budget alone).",
        ),
    ] = None,
    minutes: Annotated[
        float | None,
        typer.Option("--minutes", help="Wall-time budget: no round starts that would end later."),
    ] = None,
    patience: Annotated[
        int | None,
        typer.Option(
            "--patience",
            help=f"Stop after this many rounds without improvement (default {DEFAULT_PATIENCE}; "
            "with --minutes, none: the budget decides).",
        ),
    ] = None,
    steps: Annotated[
        int,
        typer.Option(
            "--steps",
            help="Agent steps of retraining per seed and round (a polish round's: the warm "
            "start and 5,000).",
        ),
    ] = DEFAULT_STEPS,
    focus_share: Annotated[
        float,
        typer.Option("--focus-share", help="Share of episodes started in the violation zones."),
    ] = DEFAULT_SHARE,
    seeds: Annotated[
        int | None,
        typer.Option("--seeds", help="Agents retrained per round (default: scheduled)."),
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="First seed of the retraining.")] = 0,
    grid_step: Annotated[float, typer.Option(help="Grid of the judging analysis, m.")] = 0.1,
    horizon: Annotated[int, typer.Option(help="n of Eq. 19 in the judging analysis.")] = 200,
    headings: Annotated[
        str | None,
        typer.Option(
            "--headings",
            help="Judge at K start headings (or a list, rad), with a counterexample search "
            "over (x, y, theta) before stopping.",
        ),
    ] = None,
    counterexamples: Annotated[
        int | None,
        typer.Option(
            "--counterexamples",
            help="Rollouts of the counterexample search a done agent must pass "
            f"(default: {FALSIFY_BUDGET:,} with --headings, else none).",
        ),
    ] = None,
    goal_share: Annotated[
        float,
        typer.Option("--goal-share", help="Goal-or-exit share of the starts to be done."),
    ] = DEFAULT_GOAL_SHARE,
    conventions: ConventionsOption = "strict",
    anchor_weight: Annotated[
        float | None,
        typer.Option(
            "--anchor-weight",
            help="Weight of the trust region around the best-stable agent (0: none; "
            "default: scheduled).",
        ),
    ] = None,
    anchored_share: Annotated[
        float | None,
        typer.Option(
            "--anchored-share", help="Share of the seeds in the trust region (default: scheduled)."
        ),
    ] = None,
    track_every: Annotated[
        int | None,
        typer.Option(
            "--track-every",
            help=f"Track the stability every K episodes (0: off; default {TRACK_EVERY}, with "
            f"--headings K {TRACK_EVERY} K / 2; a tenth of it in the polish rounds).",
        ),
    ] = None,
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
    device: DeviceOption = None,
    quiet: QuietOption = False,
) -> None:
    """Analyze AGENT, retrain it where it is not stable or does not navigate, keep the best; repeat.

    The rounds are scheduled from what each measured (agents per round, the trust region, when
    to stop); --seeds, --anchor-weight and --anchored-share fix them instead. Stops when the agent
    is stable and reaches the goal or exits from --goal-share of the feasible starts (and passes
    the counterexample search), after --patience rounds without improvement, within --minutes, or
    after --rounds rounds. The best agent is OUT/best.
    """

    select_device(device)  # before JAX's first computation
    use_fast_cpu_settings()

    overrides = dict(parse_override(text) for text in settings or [])
    # --grid-step and --horizon first, so that a bad one is not blamed on the tracking options
    # that default to them
    grid_step, horizon = checked_judging(grid_step, horizon)
    sweep = None if headings is None else parse_headings(headings)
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
            patience=patience,
            minutes=minutes,
            goal_share=goal_share,
            headings=sweep,
            counterexamples=counterexamples,
            tracking=_tracking(track_every, track_grid_step, grid_step, horizon),
            progress=display,
            log=display.log,
        )
    Console().print(_table(result))
    best = result.best
    verdict = "stable" if best.analysis.stable else "not stable"
    navigation = "meets" if best.navigates else "does not meet"
    Console().print(
        f"best: {best.name} ({verdict}; {navigation} the navigation objectives), "
        f"saved to {result.agent_dir} ({result.elapsed_s:.0f} s; stopped: {result.stop})",
        soft_wrap=True,
    )


def _tracking(
    every: int | None, step: float | None, grid_step: float, horizon: int
) -> TrackingSpec | None:
    """The tracking options given (None: improve's default, on the judging grid)."""
    if every is None and step is None:
        return None
    every = TRACK_EVERY if every is None else every
    return TrackingSpec(every, grid_step if step is None else step, horizon)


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
