"""``lyapunav train``: train DDPG agents (Tables 1-4) for a population of seeds, or resume."""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from lyapunav.cli.common import PRESET_HELP, DeviceOption, Display, QuietOption, console
from lyapunav.errors import PresetError, located
from lyapunav.guided import runs
from lyapunav.guided.tracking import TrackingSpec, best_stable
from lyapunav.training.launch import RESUMABLE_FIELDS
from lyapunav.training.presets import DEFAULT_PRESET, Preset, PresetWarning, parse_override
from lyapunav.training.run import TrainingInterrupted
from lyapunav.training.xla import select_device, use_fast_cpu_settings


def _summary(result) -> Table:
    table = Table(title=f"Training run {result.run_dir}")
    columns = ("seed", "episodes", "steps", "average return", "best average", "best-stable")
    for column in (*columns, "stopped by"):
        table.add_column(column)
    for agent in result.agents:
        best = agent.best_average_return
        table.add_row(
            str(agent.seed),
            str(agent.episodes),
            f"{agent.total_steps:,}",
            f"{agent.average_return:.4g}",
            f"{best:.4g}" if math.isfinite(best) else "-",
            _stability(best_stable(agent)),
            agent.stop_reason,
        )
    return table


def _stability(metrics) -> str:
    """The best-stable agent in words: its episode, violating and goal-or-exit shares."""
    if metrics is None:
        return "-"
    violating = metrics.violating_share
    navigating = metrics.share(metrics.navigating)
    return (
        f"episode {metrics.episode}: violating {_percent(violating)}, "
        f"goal or exit {_percent(navigating)}"
    )


def _percent(value) -> str:
    return "-" if value is None else f"{100 * value:.1f}%"


#: The options that set a preset's training limits, and their preset keys.
_LIMIT_OPTIONS = {
    "--max-episodes": "training.max_episodes",
    "--max-steps-per-episode": "training.max_steps_per_episode",
    "--steps": "training.max_total_steps",
    "--stop-value": "training.stop_training_value",
}
#: Counts that must be at least 1: 0 would train nothing (the preset's max_total_steps = 0 means
#: no step limit, which leaving --steps out of a preset without a limit gives).
_COUNT_OPTIONS = ("--max-episodes", "--max-steps-per-episode", "--steps")


def _overrides(settings: list[str], limits: dict[str, float | None], resuming: bool) -> dict:
    """The preset overrides of --set and of the limit options, each checked under its name."""

    not_resumable = f"cannot change when resuming (only {', '.join(RESUMABLE_FIELDS)})"
    overrides = {}
    for text in settings:
        key, value = parse_override(text)
        if resuming and key not in RESUMABLE_FIELDS:
            raise PresetError(located("--set", key, not_resumable))
        overrides[key] = value
    for option, value in limits.items():
        if value is None:
            continue
        if option in _COUNT_OPTIONS and value < 1:
            problem = f"must be at least 1 (got {value}); leave it out for the preset's limit"
            raise PresetError(located(option, None, problem))
        if resuming and _LIMIT_OPTIONS[option] not in RESUMABLE_FIELDS:
            problem = "cannot change when resuming (--max-episodes and --steps can)"
            raise PresetError(located(option, None, problem))
        overrides[_LIMIT_OPTIONS[option]] = value
    return overrides


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings during training (a preset that will most likely not train, a repaired log, a run
    started afresh) as one line."""
    console.print(f"[yellow]warning:[/yellow] {message}", soft_wrap=True)


#: Options whose value a resumed run takes from its run.json: giving one with --resume is refused.
KEPT_WHEN_RESUMING = (
    "scenario",
    "seeds",
    "seed",
    "focus",
    "focus_share",
    "track_every",
    "track_grid_step",
    "track_horizon",
    "chunk_steps",
    "checkpoint_every",
)


def _given_with_resume(context: typer.Context) -> None:
    """Refuse the options a resumed run cannot change, rather than ignore them."""
    for name in KEPT_WHEN_RESUMING:
        source = context.get_parameter_source(name)
        if source is not None and source.name == "COMMANDLINE":
            flag = "--" + name.replace("_", "-")
            raise PresetError(f"{flag}: not with --resume (a resumed run keeps its run.json's)")


def train(
    context: typer.Context,
    preset: Annotated[
        str | None,
        typer.Option(
            "--preset",
            "-p",
            help=PRESET_HELP,
            show_default=f"{DEFAULT_PRESET}; with --from, the agent's own",
        ),
    ] = None,
    scenario: Annotated[
        str, typer.Option("--scenario", help="'paper' or a scenario TOML file.")
    ] = "paper",
    seeds: Annotated[int, typer.Option("--seeds", help="Number of agents trained at once.")] = 1,
    seed: Annotated[int, typer.Option("--seed", help="First seed; agents get seed, seed+1...")] = 0,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Run folder (must not exist or be empty).")
    ] = None,
    resume: Annotated[
        Path | None, typer.Option("--resume", help="Continue the run in this folder.")
    ] = None,
    from_agent: Annotated[
        Path | None,
        typer.Option(
            "--from",
            help="Continue training this agent (its scenario; its preset unless --preset).",
        ),
    ] = None,
    focus: Annotated[
        Path | None,
        typer.Option(
            "--focus",
            help="With --from: an analysis folder; episodes start, for --focus-share of them, "
            "in its violation zones and collision starts.",
        ),
    ] = None,
    focus_share: Annotated[
        float, typer.Option("--focus-share", help="Share of episodes started from --focus.")
    ] = 0.5,
    track_every: Annotated[
        int,
        typer.Option("--track-every", help="Analyze the stability every K episodes (0: never)."),
    ] = 50,
    track_grid_step: Annotated[
        float, typer.Option("--track-grid-step", help="Grid step of that analysis (m).")
    ] = 0.5,
    track_horizon: Annotated[
        int, typer.Option("--track-horizon", help="Horizon n of that analysis (steps).")
    ] = 200,
    max_episodes: Annotated[
        int | None, typer.Option("--max-episodes", help="Episode limit (Table 4: 20,000).")
    ] = None,
    max_steps_per_episode: Annotated[
        int | None,
        typer.Option("--max-steps-per-episode", help="Truncation (Table 4: 1,000)."),
    ] = None,
    steps: Annotated[
        int | None,
        typer.Option("--steps", help="Limit of environment steps per agent (at least 1)."),
    ] = None,
    stop_value: Annotated[
        float | None, typer.Option("--stop-value", help="Stop training value (Table 4: 200).")
    ] = None,
    settings: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override any preset field: --set actor.learn_rate=1e-3."),
    ] = None,
    chunk_steps: Annotated[
        int, typer.Option("--chunk-steps", help="Agent steps per compiled chunk.")
    ] = 1000,
    checkpoint_every: Annotated[
        int, typer.Option("--checkpoint-every", help="Checkpoint every N episodes (0: at the end).")
    ] = 100,
    tensorboard: Annotated[
        bool, typer.Option("--tensorboard/--no-tensorboard", help="Write TensorBoard events.")
    ] = True,
    device: DeviceOption = None,
    quiet: QuietOption = False,
) -> None:
    """Train DDPG agents as in the paper (Tables 1-4), one per seed, in one compiled program.

    Writes, per seed, progress.csv (with the stability tracked every --track-every episodes),
    TensorBoard events and the 'last', 'best' and 'best-stable' agents under OUT/seed-<k>/;
    Ctrl-C or SIGTERM (a scheduler's notice before preemption) finishes the running chunk, writes
    a checkpoint that --resume OUT continues and exits with status 130 or 143. --from AGENT
    --focus ANALYSIS retrains an agent where an analysis found it unstable or colliding.
    """

    select_device(device)  # before JAX's first computation
    use_fast_cpu_settings()

    limits = {
        "--max-episodes": max_episodes,
        "--max-steps-per-episode": max_steps_per_episode,
        "--steps": steps,
        "--stop-value": stop_value,
    }
    if resume is not None and preset is not None:
        raise PresetError("--preset: not with --resume (a resumed run keeps its preset)")
    if resume is not None:
        _given_with_resume(context)
    overrides = _overrides(settings or [], limits, resuming=resume is not None)
    tracking = TrackingSpec(track_every, track_grid_step, track_horizon)
    if focus is not None and from_agent is None:
        raise PresetError("--focus: needs --from AGENT (the agent to retrain)")
    if from_agent is not None and resume is not None:
        raise PresetError("--from: not with --resume (a resumed run continues its own agents)")
    resolved = None  # the preset, resolved once here; the API warns about it, once
    if resume is None and (from_agent is None or preset is not None):
        resolved = Preset.resolve(preset).with_overrides(overrides)
    display = Display(quiet)
    try:
        with display, warnings.catch_warnings():
            warnings.simplefilter("always", PresetWarning)
            warnings.showwarning = _show_warning
            if resume is not None:
                if out is not None:
                    raise PresetError("--out: not with --resume (the run stays in its folder)")
                result = runs.resume(
                    resume, overrides=overrides, tensorboard=tensorboard, progress=display
                )
            else:
                common = {
                    "seeds": seeds,
                    "seed": seed,
                    "chunk_steps": chunk_steps,
                    "checkpoint_every": checkpoint_every,
                    "tracking": tracking,
                    "tensorboard": tensorboard,
                    "progress": display,
                }
                if from_agent is not None:
                    result = runs.train_from(
                        from_agent,
                        out=out or Path("runs") / f"{from_agent.name}-retrained-seed{seed}",
                        focus=focus,
                        focus_share=focus_share,
                        preset=resolved,
                        overrides=None if resolved is not None else overrides,
                        **common,
                    )
                else:
                    result = runs.train(
                        resolved,
                        scenario,
                        out=out or Path("runs") / f"{resolved.name}-seed{seed}",
                        **common,
                    )
    except TrainingInterrupted as interrupted:
        console.print(
            f"lyapunav: interrupted ({interrupted.signal.name}); checkpoint written; continue "
            f"with: lyapunav train --resume {interrupted.run_dir}",
            soft_wrap=True,
        )
        raise typer.Exit(interrupted.exit_status) from None
    Console().print(_summary(result))
    Console().print(f"agents: {result.run_dir}/seed-<k>/last, best and best-stable", soft_wrap=True)


def register(root: typer.Typer) -> None:
    root.command("train")(train)
