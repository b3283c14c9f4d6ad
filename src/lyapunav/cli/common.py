"""What the commands share: the AGENT argument and --scenario option, the one-line error of a bad
option, loading the policy and scenario they name, and the progress display of training.

It defines no ``register``: it adds no command of its own.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn

from lyapunav.errors import AnalysisError
from lyapunav.policies import CompiledPolicy, load_policy
from lyapunav.scenario import Scenario
from lyapunav.training.presets import SHIPPED

#: The help of the --preset options: the shipped presets by name, or a file.
PRESET_HELP = ", ".join(f"'{name}'" for name in SHIPPED) + " or a preset TOML file."

#: The console of progress displays and messages: stderr, so that stdout carries only results.
console = Console(stderr=True)

AgentArgument = Annotated[
    str,
    typer.Argument(
        help="Agent folder, agent.json or agent.safetensors; or 'steer-to-target', the "
        "reference policy that steers straight at the target."
    ),
]
ScenarioOption = Annotated[
    Path | None,
    typer.Option(
        "--scenario",
        "-s",
        help="Scenario TOML file or 'paper' (default: the agent's training scenario).",
    ),
]

ConventionsOption = Annotated[
    str,
    typer.Option(
        "--conventions",
        help="strict (a terminated rollout stays where it ended; infeasible starts apart) or "
        "paper (Figure 4 literally: all n steps whatever happens; infeasible starts counted).",
    ),
]

DeviceOption = Annotated[
    str | None,
    typer.Option(
        "--device",
        help="cpu or gpu (default: what JAX finds, a GPU first; gpu needs pip install "
        "'lyapunav\\[cuda]').",  # escaped: rich would read [cuda] as markup
    ),
]

QuietOption = Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")]


def option_error(option: str, problem: str) -> AnalysisError:
    """A bad option value: one line, exit status 2 (like every user error)."""
    return AnalysisError(f"{option}: {problem}")


def policy_and_scenario(
    agent: str, scenario: Path | None
) -> tuple[CompiledPolicy, Scenario | None]:
    """The policy of AGENT and the scenario of --scenario (None: the agent's own, resolved later
    by the API)."""
    chosen = Scenario.resolve(scenario) if scenario is not None else None
    return load_policy(agent, chosen), chosen


def _format_seconds(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    minutes, secs = divmod(int(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}"


class Display:
    """The rich progress display (MATLAB's "Verbose"): one row per agent and a total line."""

    def __init__(self, quiet: bool) -> None:
        self.progress = Progress(
            TextColumn("{task.fields[label]}"),
            BarColumn(bar_width=24),
            TextColumn("{task.fields[info]}"),
            console=console,
            disable=quiet,
        )
        self.quiet = quiet
        self.total: int | None = None
        self.tasks: dict[int | str, int] = {}
        self.run: tuple[frozenset[int], int] | None = None

    def log(self, message: str) -> None:
        """A line of a long job's story (a round judged, a stage done), unless quiet."""
        if not self.quiet:
            console.print(message)

    def __enter__(self) -> Display:
        self.progress.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.progress.__exit__(*exc)

    def _task(self, key: int | str, label: str, total: int) -> int:
        if key not in self.tasks:
            self.tasks[key] = self.progress.add_task("", total=total, label=label, info="")
        return self.tasks[key]

    def __call__(self, report: Any) -> None:
        run = (frozenset(agent.seed for agent in report.agents), report.max_episodes)
        if run != self.run:  # another run (a stage of reproduce, a round of improve): new rows
            for task in self.tasks.values():
                self.progress.remove_task(task)
            self.tasks, self.run = {}, run
        total = self._task("all", "all     ", report.max_episodes)
        for agent in report.agents:
            status = "" if agent.training else f"  [green]{agent.stop_reason}[/green]"
            self.progress.update(
                self._task(agent.seed, f"seed {agent.seed:>3}", report.max_episodes),
                completed=agent.episodes,
                info=(
                    f"episode {agent.episodes:>6}/{report.max_episodes}  "
                    f"avg return {agent.average_return:>10.4g}  sigma {agent.sigma:.4f}{status}"
                ),
            )
        steps = sum(agent.total_steps for agent in report.agents)
        self.progress.update(
            total,
            completed=min(agent.episodes for agent in report.agents),
            info=(
                f"{report.steps_per_second:,.0f} steps/s  {steps:,} steps  "
                f"elapsed {_format_seconds(report.elapsed)}  ETA {_format_seconds(report.eta)}"
            ),
        )


__all__ = [
    "AgentArgument",
    "ConventionsOption",
    "Display",
    "QuietOption",
    "ScenarioOption",
    "console",
    "option_error",
    "policy_and_scenario",
]
